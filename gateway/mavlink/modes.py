"""Flight modes and how each autopilot identity numbers them on MAVLink (pure).

PX4 (``px4_custom_mode.hpp``): ``custom_mode = main << 16 | sub << 24``; main 3 POSCTL, 4 AUTO,
6 OFFBOARD; AUTO sub 2 TAKEOFF, 3 LOITER (Hold), 4 MISSION, 5 RTL, 6 LAND.
ArduPilot Copter: ``custom_mode`` is the mode number: 3 AUTO, 4 GUIDED, 5 LOITER, 6 RTL, 9 LAND.
"""

from __future__ import annotations

from enum import StrEnum

from gateway.mavlink.transport import mavlink as M


class Identity(StrEnum):
    """Which autopilot the vehicle presents itself as."""

    PX4 = "px4"
    ARDUPILOT = "ardupilot"


class Mode(StrEnum):
    """Internal flight modes. PX4 identity: HOLD, POSITION, TAKEOFF, LAND, RTL, OFFBOARD, MISSION;
    ArduPilot identity: GUIDED, LOITER, LAND, RTL, MISSION (shown as AUTO)."""

    HOLD = "Hold"
    POSITION = "Position"
    TAKEOFF = "Takeoff"
    LAND = "Land"
    RTL = "RTL"
    OFFBOARD = "Offboard"
    MISSION = "Mission"
    GUIDED = "GUIDED"
    LOITER = "LOITER"


# PX4 custom modes are not in the MAVLink dialects: numbers of px4_custom_mode.hpp
PX4_MAIN_POSCTL = 3
PX4_MAIN_AUTO = 4
PX4_MAIN_OFFBOARD = 6
PX4_SUB_TAKEOFF, PX4_SUB_LOITER, PX4_SUB_MISSION, PX4_SUB_RTL, PX4_SUB_LAND = 2, 3, 4, 5, 6

_PX4 = {
    Mode.POSITION: (PX4_MAIN_POSCTL, 0),
    Mode.HOLD: (PX4_MAIN_AUTO, PX4_SUB_LOITER),
    Mode.TAKEOFF: (PX4_MAIN_AUTO, PX4_SUB_TAKEOFF),
    Mode.MISSION: (PX4_MAIN_AUTO, PX4_SUB_MISSION),
    Mode.RTL: (PX4_MAIN_AUTO, PX4_SUB_RTL),
    Mode.LAND: (PX4_MAIN_AUTO, PX4_SUB_LAND),
    Mode.OFFBOARD: (PX4_MAIN_OFFBOARD, 0),
}
_PX4_BACK = {v: k for k, v in _PX4.items()}

_ARDUPILOT = {  # the ardupilotmega dialect's COPTER_MODE numbers
    Mode.MISSION: M.COPTER_MODE_AUTO,
    Mode.GUIDED: M.COPTER_MODE_GUIDED,
    Mode.LOITER: M.COPTER_MODE_LOITER,
    Mode.RTL: M.COPTER_MODE_RTL,
    Mode.LAND: M.COPTER_MODE_LAND,
}
_ARDUPILOT_BACK = {v: k for k, v in _ARDUPILOT.items()}

INITIAL_MODE = {Identity.PX4: Mode.HOLD, Identity.ARDUPILOT: Mode.LOITER}
HOLD_MODE = {Identity.PX4: Mode.HOLD, Identity.ARDUPILOT: Mode.LOITER}


def modes_of(identity: Identity) -> tuple[Mode, ...]:
    """The modes an identity offers."""
    return tuple(_PX4) if identity == Identity.PX4 else tuple(_ARDUPILOT)


def custom_mode(identity: Identity, mode: Mode) -> int:
    """HEARTBEAT / SET_MODE ``custom_mode`` of ``mode``."""
    if identity == Identity.PX4:
        main, sub = _PX4[mode]
        return (main << 16) | (sub << 24)
    return _ARDUPILOT[mode]


def mode_from_custom(identity: Identity, value: int) -> Mode | None:
    """Inverse of :func:`custom_mode`; None for a mode we do not fly."""
    value = int(value)
    if identity == Identity.PX4:
        return mode_from_px4(value >> 16 & 0xFF, value >> 24 & 0xFF)
    return _ARDUPILOT_BACK.get(value)


def mode_from_px4(main: int, sub: int) -> Mode | None:
    """PX4 (main, sub) mode numbers -> mode (sub ignored outside AUTO, AUTO with sub 0 = Hold)."""
    main, sub = int(main), int(sub)
    if main != PX4_MAIN_AUTO:
        sub = 0
    elif sub == 0:
        sub = PX4_SUB_LOITER
    return _PX4_BACK.get((main, sub))


def mode_from_ardupilot(number: int) -> Mode | None:
    """ArduPilot Copter mode number -> mode."""
    return _ARDUPILOT_BACK.get(int(number))


def mode_name(identity: Identity, mode: Mode) -> str:
    """Human name as the autopilot prints it (PX4 ``Hold``, ArduPilot ``GUIDED``; AUTO for missions)."""
    if identity == Identity.ARDUPILOT:
        return {Mode.MISSION: "AUTO"}.get(mode, mode.value.upper())
    return mode.value
