"""The flight logic of one vehicle (pure, no I/O): commands, the control tick, one object per flight mode.

- ``manager.py``: ``FlightManager``, the commands (arm, modes, takeoff, land, RTL, reposition, setpoints,
  missions) on a ``FlightState`` (given, or its own);
- ``state.py``: ``FlightState``, a dataclass with the small objects it owns, and the mode actions the
  commands and the tick share;
- ``target.py``: ``Target``, what the reference aims at (set by setpoints, commands, modes), data in the state;
- ``tick.py``: the control tick, ``reference(state, t_s, x, health)`` -> the controller's ``Reference``,
  which the vehicle calls on the state it made;
- ``shaper.py``: ``shape(target, t_s, dt_s)``, the setpoint shaper the tick calls once (and its limits);
- ``modes/``: one small object per flight mode (``enter`` / ``tick``, as PX4's flight tasks);
- ``fence.py``, ``landing.py`` (touchdown detector, RTL phases), ``mission_plan.py``: what the state owns;
- ``types.py``: results, settings, setpoints, the MAV_RESULT / MAV_SEVERITY / fence-action numbers.

What the MAVLink vehicle and its protocols use is importable from here.
"""

from gateway.mavlink.flight.manager import FlightManager
from gateway.mavlink.flight.tick import IN_AIR_HEIGHT_M, LAND_LEAD_M
from gateway.mavlink.flight.types import (
    ACCEPTED,
    DENIED,
    FAILED,
    FENCE_HOLD,
    FENCE_LAND,
    FENCE_NONE,
    FENCE_RTL,
    FENCE_WARN,
    IN_PROGRESS,
    SEV_CRITICAL,
    SEV_ERROR,
    SEV_INFO,
    SEV_NOTICE,
    SEV_WARNING,
    TEMPORARILY_REJECTED,
    UNSUPPORTED,
    FlightSettings,
    Health,
    LandedState,
    MissionItem,
    Outcome,
    Setpoint,
)

__all__ = [
    "ACCEPTED", "DENIED", "FAILED", "IN_PROGRESS", "TEMPORARILY_REJECTED", "UNSUPPORTED",
    "SEV_CRITICAL", "SEV_ERROR", "SEV_INFO", "SEV_NOTICE", "SEV_WARNING",
    "FENCE_HOLD", "FENCE_LAND", "FENCE_NONE", "FENCE_RTL", "FENCE_WARN", "IN_AIR_HEIGHT_M", "LAND_LEAD_M",
    "FlightManager", "FlightSettings", "Health", "LandedState", "MissionItem", "Outcome", "Setpoint",
]
