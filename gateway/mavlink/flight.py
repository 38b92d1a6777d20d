"""Flight manager: modes, arming, takeoff / land / RTL, offboard rules, geofence, missions (pure, no I/O).

It turns commands (already converted to ENU by ``vehicle.py`` through ``frames.py``) into the
controller's ``Reference`` each control tick::

    ref = manager.reference(t_s, x, health)   # Reference(p_enu, v_enu, a_enu, yaw_rad) or None (motors off)

Rules follow the autopilots the vehicle imitates (see ``docs`` in ``mavlink-clients.md``):

- PX4 identity: setpoints are accepted in every mode but acted on only in Offboard; Offboard is
  refused unless a setpoint arrived within ``COM_OF_LOSS_T``; in Offboard, ``COM_OF_LOSS_T`` without a
  setpoint switches to Hold (PX4's loss action without RC). Takeoff climbs to ``MIS_TAKEOFF_ALT`` (or a
  given altitude) above home and then holds (mode Hold). NAV_TAKEOFF while disarmed selects Takeoff and
  the climb starts on arming (QGroundControl's order). Land descends at ``land_speed`` and disarms
  ``COM_DISARM_LAND`` after touchdown; RTL climbs to ``RTL_RETURN_ALT``, returns above home and lands.
- ArduPilot identity: setpoints only in GUIDED, where a position target is held indefinitely and a
  velocity target times out after ``guided_velocity_timeout_s`` (GUID_TIMEOUT) into a stop; takeoff
  needs GUIDED (or LOITER), armed, landed; LAND and RTL are not armable.
- Pre-arm checks: plant alive, state fresh, landed, inside the geofence, an armable mode.
- Geofence: a cylinder about home (radius, max height). Setpoints or targets outside it are rejected;
  a breach by the vehicle triggers the configured action once (warn, hold, RTL or land).

Home is the position at arming (as PX4 sets it); ground height is the height at arming. The state and
the control tick are ``FlightLoop`` (``flight_loop.py``); fence, landing / RTL and the mission plan are
``fence.py``, ``landing.py``, ``mission_plan.py``; results and settings ``flight_types.py``.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from gateway.mavlink.flight_loop import IN_AIR_HEIGHT_M, LAND_LEAD_M, FlightLoop
from gateway.mavlink.flight_types import (
    ACCEPTED,
    DENIED,
    FAILED,
    FENCE_HOLD,
    FENCE_LAND,
    FENCE_NONE,
    FENCE_RTL,
    FENCE_WARN,
    IN_PROGRESS,
    MISSION_KINDS,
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
    finite,
)
from gateway.mavlink.modes import Identity, Mode, modes_of
from gateway.mavlink.shaper import SetpointShaper
from qdelay_sitl.model.rotations import yaw_enu_of_state

__all__ = [  # the flight logic's vocabulary, importable from here as before the split
    "ACCEPTED", "DENIED", "FAILED", "IN_PROGRESS", "TEMPORARILY_REJECTED", "UNSUPPORTED",
    "SEV_CRITICAL", "SEV_ERROR", "SEV_INFO", "SEV_NOTICE", "SEV_WARNING",
    "FENCE_HOLD", "FENCE_LAND", "FENCE_NONE", "FENCE_RTL", "FENCE_WARN", "IN_AIR_HEIGHT_M", "LAND_LEAD_M",
    "FlightManager", "FlightSettings", "Health", "LandedState", "MissionItem", "Outcome", "Setpoint",
]


class FlightManager(FlightLoop):
    """Pure flight logic for one vehicle: the commands (arm, modes, takeoff, land, RTL, reposition,
    setpoints, missions) on top of the state and tick of ``FlightLoop``. What a mode does when entered
    is the table ``_ON_ENTER``. All positions ENU [m], times [s] (sim/gateway clock)."""

    ARMABLE = {
        Identity.PX4: {Mode.HOLD, Mode.POSITION, Mode.TAKEOFF, Mode.OFFBOARD, Mode.MISSION},
        Identity.ARDUPILOT: {Mode.GUIDED, Mode.LOITER, Mode.MISSION},
    }

    # ------------------------------------------------------------------ commands
    def _arm_denied(self, x: np.ndarray, health: Health, force: bool) -> Outcome | None:
        """Why arming is refused (health always; mode, motion and mission unless ``force``), or None."""
        if not health.plant_alive:
            return Outcome(DENIED, "Arming denied: plant not responding")
        if not health.state_fresh:
            return Outcome(DENIED, "Arming denied: vehicle state stale")
        if force:
            return None
        if self.mode not in self.ARMABLE[self.identity]:
            return Outcome(DENIED, f"Arming denied: mode {self.mode_text} not armable")
        if float(np.linalg.norm(x[3:6])) > 0.5:
            return Outcome(DENIED, "Arming denied: vehicle moving")
        if self.mode == Mode.MISSION and not self.mission:
            return Outcome(DENIED, "Arming denied: no mission")
        return None

    def arm(self, t_s: float, x: np.ndarray, health: Health, force: bool = False) -> Outcome:
        """Arm after pre-arm checks (``force`` skips the mode, landed and fence checks, never health)."""
        self._observe(x)
        if self.armed:
            return Outcome(ACCEPTED)
        denied = self._arm_denied(x, health, force)
        if denied is not None:
            return denied
        self.armed = True
        self._armed_t = t_s
        self._took_off = False
        self.home_enu = np.array(x[0:3], dtype=float)
        self.home_yaw_rad = yaw_enu_of_state(x)
        self.home_set = True
        self.ground_z_m = float(x[2])
        self.landed_state = LandedState.ON_GROUND
        self._touchdown.reset(contact=False)
        self._landed_t = None
        self._fence.breached = False
        self._health_lost = False
        self._shaper = SetpointShaper(self.settings.limits, x[0:3], self.home_yaw_rad)
        self._last_t = t_s
        self._event(SEV_INFO, "Armed")
        if self.mode == Mode.TAKEOFF:
            self._start_takeoff(self._pending_takeoff_alt)
        elif self.mode == Mode.MISSION:
            self._start_mission(t_s)
        elif self.mode == Mode.OFFBOARD and self._last_sp is not None:
            self._apply_setpoint(t_s, self._last_sp)
        return Outcome(ACCEPTED)

    def set_mode(self, t_s: float, x: np.ndarray | None, mode: Mode | None) -> Outcome:
        """Switch flight mode (DO_SET_MODE, SET_MODE)."""
        self._observe(x)
        if mode is None or mode not in modes_of(self.identity):
            return Outcome(DENIED, "Mode change denied: unknown mode")
        if mode == self.mode:
            return Outcome(ACCEPTED)
        if mode == Mode.OFFBOARD and t_s - self._last_sp_t > self.settings.offboard_loss_timeout_s:
            return Outcome(DENIED, "Offboard denied: no setpoint stream")
        if mode == Mode.MISSION and not self.mission:
            return Outcome(DENIED, "Mission denied: no mission")
        if mode == Mode.RTL and self.armed and not self.in_air:
            return Outcome(DENIED, "RTL denied: landed")
        self._switch(mode)
        if self.armed:
            _ON_ENTER[mode](self, t_s)
        return Outcome(ACCEPTED)

    def takeoff(self, t_s: float, x: np.ndarray, health: Health, height_m: float | None) -> Outcome:
        """Take off to ``height_m`` above home (None: ``takeoff_alt_m``)."""
        self._observe(x)
        if height_m is not None and (not math.isfinite(height_m) or height_m <= 0.0):
            return Outcome(DENIED, "Takeoff denied: bad altitude")
        h = self.settings.takeoff_alt_m if height_m is None else float(height_m)
        if 0.0 < self.settings.fence_alt_max_m < h:
            return Outcome(DENIED, "Takeoff denied: above geofence")
        if not health.ok:
            return Outcome(DENIED, "Takeoff denied: vehicle not healthy")
        if self.identity == Identity.ARDUPILOT:
            if not self.armed:
                return Outcome(FAILED, "Takeoff failed: not armed")
            if self.mode not in (Mode.GUIDED, Mode.LOITER):
                return Outcome(FAILED, f"Takeoff failed: mode {self.mode_text}")
            if self.in_air:
                return Outcome(FAILED, "Takeoff failed: already flying")
            self._start_takeoff(h)
            return Outcome(ACCEPTED)
        # PX4: select Takeoff; the climb starts now if armed, else on arming
        if self.mode != Mode.TAKEOFF:
            self._switch(Mode.TAKEOFF)
        self._pending_takeoff_alt = h
        if self.armed:
            self._start_takeoff(h)
        return Outcome(ACCEPTED)

    def rtl(self, t_s: float, x: np.ndarray | None) -> Outcome:
        """NAV_RETURN_TO_LAUNCH."""
        return self.set_mode(t_s, x, Mode.RTL) if self.mode != Mode.RTL else Outcome(ACCEPTED)

    def reposition(self, t_s: float, x: np.ndarray, p_enu, yaw_rad: float | None, change_mode: bool) -> Outcome:
        """DO_REPOSITION (QGC "go to"): fly to ``p_enu`` and hold there."""
        self._observe(x)
        if p_enu is None or not finite(p_enu, yaw_rad):
            return Outcome(DENIED, "Reposition denied: bad target")
        if not self.armed or not self.in_air:
            return Outcome(DENIED, "Reposition denied: not flying")
        if not self.inside_fence(p_enu):
            self.rejected_setpoints += 1
            return Outcome(DENIED, "Reposition denied: outside geofence")
        if self.identity == Identity.ARDUPILOT:
            if self.mode != Mode.GUIDED:
                if not change_mode:
                    return Outcome(DENIED, "Reposition denied: not in GUIDED")
                self._switch(Mode.GUIDED)
        elif self.mode != Mode.HOLD:
            self._switch(Mode.HOLD)
        self._shaper.go_to(p_enu, yaw_rad)
        return Outcome(ACCEPTED)

    def _setpoint_rejected(self, sp: Setpoint) -> Outcome | None:
        """Why a setpoint is refused (counted in ``rejected_setpoints``), or None."""
        if not finite(sp.p_enu, sp.v_enu, sp.a_enu, sp.yaw_rad, sp.yaw_rate_rad_s):
            out = Outcome(DENIED, "Setpoint rejected: not finite")
        elif sp.p_enu is None and sp.v_enu is None and sp.a_enu is not None:
            out = Outcome(UNSUPPORTED, "Setpoint rejected: acceleration only")
        elif sp.p_enu is not None and not self.inside_fence(sp.p_enu):
            out = Outcome(DENIED, "Setpoint rejected: outside geofence")
        else:
            return None
        self.rejected_setpoints += 1
        return out

    def setpoint(self, t_s: float, x: np.ndarray | None, sp: Setpoint) -> Outcome:
        """An offboard / guided setpoint (absolute ENU). NaN or out-of-fence ones are rejected."""
        self._observe(x)
        rejected = self._setpoint_rejected(sp)
        if rejected is not None:
            return rejected
        if self.identity == Identity.ARDUPILOT and self.mode != Mode.GUIDED:
            return Outcome(DENIED, "")  # ArduPilot ignores setpoints outside GUIDED, silently
        self._last_sp_t = t_s
        self._last_sp = sp
        if self.armed and self.mode in (Mode.OFFBOARD, Mode.GUIDED):
            self._apply_setpoint(t_s, sp)
        return Outcome(ACCEPTED)

    def set_mission(self, items: list[MissionItem]) -> Outcome:
        """Replace the mission (refused while flying it)."""
        if self.armed and self.mode == Mode.MISSION:
            return Outcome(DENIED, "Mission upload denied: mission running")
        for it in items:
            if it.kind not in MISSION_KINDS:
                return Outcome(UNSUPPORTED, f"Mission item {it.kind} unsupported")
            if it.p_enu is not None and (not finite(it.p_enu) or not self.inside_fence(it.p_enu)):
                return Outcome(DENIED, "Mission denied: item outside geofence")
        self._plan.replace(items)
        return Outcome(ACCEPTED)


def _enter_hold(fm: FlightManager, t_s: float) -> None:
    fm._shaper.hold_here()


def _enter_offboard(fm: FlightManager, t_s: float) -> None:
    if fm._last_sp is not None:
        fm._apply_setpoint(t_s, fm._last_sp)


# what an armed vehicle does on entering a mode (set_mode) and each tick in it (reference)
_ON_ENTER: dict[Mode, Callable[[FlightManager, float], None]] = {
    Mode.HOLD: _enter_hold,
    Mode.POSITION: _enter_hold,
    Mode.LOITER: _enter_hold,
    Mode.GUIDED: _enter_hold,
    Mode.TAKEOFF: lambda fm, t_s: fm._start_takeoff(None),
    Mode.LAND: lambda fm, t_s: fm._start_land(),
    Mode.RTL: lambda fm, t_s: fm._rtl.start(),
    Mode.OFFBOARD: _enter_offboard,
    Mode.MISSION: FlightManager._start_mission,
}
