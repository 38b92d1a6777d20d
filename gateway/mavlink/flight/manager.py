"""Flight manager: modes, arming, takeoff / land / RTL, offboard rules, geofence, missions (pure, no I/O).

It turns commands (already converted to ENU by ``vehicle.py`` through ``frames.py``) into changes of the
``FlightState`` it is given; the control tick that turns that state into the controller's ``Reference`` is
not the manager's but ``tick.py``'s, which the vehicle calls on the same state::

    ref = tick.reference(state, t_s, x, health)   # Reference(p_enu, v_enu, a_enu, yaw_rad) or None (motors off)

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

Home is the position at arming (as PX4 sets it); ground height is the height at arming. The manager works
on one ``FlightState`` (``state.py``: a dataclass, the small objects it owns and the mode actions), its own
or the one its vehicle made and ticks; the control tick is ``tick.reference`` over that state (what each
mode does: ``modes/``); fence, landing / RTL and the mission plan are ``fence.py``, ``landing.py``,
``mission_plan.py``; results and settings ``types.py``.
"""

from __future__ import annotations

import math

import numpy as np

from gateway.mavlink.flight.modes import MODE_OF
from gateway.mavlink.flight.shaper import ShaperLimits
from gateway.mavlink.flight.state import (
    FlightState,
    apply_setpoint,
    disarm,
    land,
    start_mission,
    start_takeoff,
)
from gateway.mavlink.flight.target import Target
from gateway.mavlink.flight.types import (
    ACCEPTED,
    DENIED,
    FAILED,
    MISSION_KINDS,
    SEV_INFO,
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
from qdelay_sitl.model.rotations import yaw_enu_of_state


class FlightManager:
    """Pure flight logic for one vehicle: the commands (arm, modes, takeoff, land, RTL, reposition,
    setpoints, missions) on a ``FlightState`` (``state``: given, or a fresh one of ``identity`` and
    ``settings``); the control tick over the same state is ``tick.reference``, not a method here. What a
    mode does when entered is its object's ``enter`` (``modes/``). All positions ENU [m], times [s]
    (sim/gateway clock)."""

    ARMABLE = {
        Identity.PX4: {Mode.HOLD, Mode.POSITION, Mode.TAKEOFF, Mode.OFFBOARD, Mode.MISSION},
        Identity.ARDUPILOT: {Mode.GUIDED, Mode.LOITER, Mode.MISSION},
    }

    def __init__(self, identity: Identity | str = Identity.PX4, settings: FlightSettings | None = None,
                 state: FlightState | None = None) -> None:
        self.state = FlightState.initial(identity, settings) if state is None else state

    # ------------------------------------------------------------------ what the vehicle reads
    identity = property(lambda self: self.state.identity)
    settings = property(lambda self: self.state.settings)
    mode = property(lambda self: self.state.mode)
    armed = property(lambda self: self.state.armed)
    landed_state = property(lambda self: self.state.landed_state)
    home_enu = property(lambda self: self.state.home_enu)
    home_set = property(lambda self: self.state.home_set)
    ground_z_m = property(lambda self: self.state.ground_z_m)
    events = property(lambda self: self.state.events)
    rejected_setpoints = property(lambda self: self.state.rejected_setpoints)
    in_air = property(lambda self: self.state.in_air)
    mode_text = property(lambda self: self.state.mode_text)

    @property
    def last_x(self) -> np.ndarray | None:
        """The last finite state (13,) the manager saw (None before any): what it flies on when the
        state stops coming."""
        return self.state.last_x

    @property
    def mission(self) -> list[MissionItem]:
        """The mission's items (ENU)."""
        return self.state.plan.items

    @property
    def mission_seq(self) -> int:
        """The mission item being flown (0-based)."""
        return self.state.plan.seq

    @property
    def mission_reached(self) -> list[int]:
        """The mission items reached, in order."""
        return self.state.plan.reached

    def drain_events(self) -> list[tuple[int, str]]:
        """Events (MAV_SEVERITY, text <= 50 chars) since the last call, oldest first."""
        out, self.state.events = self.state.events, []
        return out

    def inside_fence(self, p_enu) -> bool:
        """True when ``p_enu`` is inside the geofence cylinder about home (or the fence is off)."""
        return self.state.inside_fence(p_enu)

    # ------------------------------------------------------------------ commands
    def _arm_denied(self, x: np.ndarray, health: Health, force: bool) -> Outcome | None:
        """Why arming is refused (health always; mode, motion and mission unless ``force``), or None."""
        if not health.plant_alive:
            return Outcome(DENIED, "Arming denied: plant not responding")
        if not health.state_fresh:
            return Outcome(DENIED, "Arming denied: vehicle state stale")
        if force:
            return None
        if self.state.mode not in self.ARMABLE[self.state.identity]:
            return Outcome(DENIED, f"Arming denied: mode {self.state.mode_text} not armable")
        if float(np.linalg.norm(x[3:6])) > 0.5:
            return Outcome(DENIED, "Arming denied: vehicle moving")
        if self.state.mode == Mode.MISSION and not self.mission:
            return Outcome(DENIED, "Arming denied: no mission")
        return None

    def arm(self, t_s: float, x: np.ndarray, health: Health, force: bool = False) -> Outcome:
        """Arm after pre-arm checks (``force`` skips the mode, landed and fence checks, never health)."""
        s = self.state
        s.observe(x)
        if s.armed:
            return Outcome(ACCEPTED)
        denied = self._arm_denied(x, health, force)
        if denied is not None:
            return denied
        s.armed = True
        s.armed_t = t_s
        s.took_off = False
        s.home_enu = np.array(x[0:3], dtype=float)
        s.home_yaw_rad = yaw_enu_of_state(x)
        s.home_set = True
        s.ground_z_m = float(x[2])
        s.landed_state = LandedState.ON_GROUND
        s.touchdown.reset(contact=False)
        s.landed_t = None
        s.fence.breached = False
        s.health_lost = False
        s.target = Target(s.settings.limits, x[0:3], s.home_yaw_rad)
        s.last_t = t_s
        s.event(SEV_INFO, "Armed")
        if s.mode == Mode.TAKEOFF:
            start_takeoff(self.state, s.pending_takeoff_alt)
        elif s.mode == Mode.MISSION:
            start_mission(self.state, t_s)
        elif s.mode == Mode.OFFBOARD and s.last_sp is not None:
            apply_setpoint(self.state, t_s, s.last_sp)
        return Outcome(ACCEPTED)

    def set_mode(self, t_s: float, x: np.ndarray | None, mode: Mode | None) -> Outcome:
        """Switch flight mode (DO_SET_MODE, SET_MODE)."""
        self.state.observe(x)
        if mode is None or mode not in modes_of(self.state.identity):
            return Outcome(DENIED, "Mode change denied: unknown mode")
        if mode == self.state.mode:
            return Outcome(ACCEPTED)
        if mode == Mode.OFFBOARD and t_s - self.state.last_sp_t > self.state.settings.offboard_loss_timeout_s:
            return Outcome(DENIED, "Offboard denied: no setpoint stream")
        if mode == Mode.MISSION and not self.mission:
            return Outcome(DENIED, "Mission denied: no mission")
        if mode == Mode.RTL and self.state.armed and not self.state.in_air:
            return Outcome(DENIED, "RTL denied: landed")
        self.state.switch(mode)
        if self.state.armed:
            MODE_OF[mode].enter(self.state, t_s)
        return Outcome(ACCEPTED)

    def takeoff(self, t_s: float, x: np.ndarray, health: Health, height_m: float | None) -> Outcome:
        """Take off to ``height_m`` above home (None: ``takeoff_alt_m``)."""
        self.state.observe(x)
        if height_m is not None and (not math.isfinite(height_m) or height_m <= 0.0):
            return Outcome(DENIED, "Takeoff denied: bad altitude")
        h = self.state.settings.takeoff_alt_m if height_m is None else float(height_m)
        if 0.0 < self.state.settings.fence_alt_max_m < h:
            return Outcome(DENIED, "Takeoff denied: above geofence")
        if not health.ok:
            return Outcome(DENIED, "Takeoff denied: vehicle not healthy")
        if self.state.identity == Identity.ARDUPILOT:
            if not self.state.armed:
                return Outcome(FAILED, "Takeoff failed: not armed")
            if self.state.mode not in (Mode.GUIDED, Mode.LOITER):
                return Outcome(FAILED, f"Takeoff failed: mode {self.state.mode_text}")
            if self.state.in_air:
                return Outcome(FAILED, "Takeoff failed: already flying")
            start_takeoff(self.state, h)
            return Outcome(ACCEPTED)
        # PX4: select Takeoff; the climb starts now if armed, else on arming
        if self.state.mode != Mode.TAKEOFF:
            self.state.switch(Mode.TAKEOFF)
        self.state.pending_takeoff_alt = h
        if self.state.armed:
            start_takeoff(self.state, h)
        return Outcome(ACCEPTED)

    def rtl(self, t_s: float, x: np.ndarray | None) -> Outcome:
        """NAV_RETURN_TO_LAUNCH."""
        return self.set_mode(t_s, x, Mode.RTL) if self.state.mode != Mode.RTL else Outcome(ACCEPTED)

    def reposition(self, t_s: float, x: np.ndarray, p_enu, yaw_rad: float | None, change_mode: bool) -> Outcome:
        """DO_REPOSITION (QGC "go to"): fly to ``p_enu`` and hold there."""
        self.state.observe(x)
        if p_enu is None or not finite(p_enu, yaw_rad):
            return Outcome(DENIED, "Reposition denied: bad target")
        if not self.state.armed or not self.state.in_air:
            return Outcome(DENIED, "Reposition denied: not flying")
        if not self.state.inside_fence(p_enu):
            self.state.rejected_setpoints += 1
            return Outcome(DENIED, "Reposition denied: outside geofence")
        if self.state.identity == Identity.ARDUPILOT:
            if self.state.mode != Mode.GUIDED:
                if not change_mode:
                    return Outcome(DENIED, "Reposition denied: not in GUIDED")
                self.state.switch(Mode.GUIDED)
        elif self.state.mode != Mode.HOLD:
            self.state.switch(Mode.HOLD)
        self.state.target.go_to(p_enu, yaw_rad)
        return Outcome(ACCEPTED)

    def _setpoint_rejected(self, sp: Setpoint) -> Outcome | None:
        """Why a setpoint is refused (counted in ``rejected_setpoints``), or None."""
        if not finite(sp.p_enu, sp.v_enu, sp.a_enu, sp.yaw_rad, sp.yaw_rate_rad_s):
            out = Outcome(DENIED, "Setpoint rejected: not finite")
        elif sp.p_enu is None and sp.v_enu is None and sp.a_enu is not None:
            out = Outcome(UNSUPPORTED, "Setpoint rejected: acceleration only")
        elif sp.p_enu is not None and not self.state.inside_fence(sp.p_enu):
            out = Outcome(DENIED, "Setpoint rejected: outside geofence")
        else:
            return None
        self.state.rejected_setpoints += 1
        return out

    def setpoint(self, t_s: float, x: np.ndarray | None, sp: Setpoint) -> Outcome:
        """An offboard / guided setpoint (absolute ENU). NaN or out-of-fence ones are rejected."""
        self.state.observe(x)
        rejected = self._setpoint_rejected(sp)
        if rejected is not None:
            return rejected
        if self.state.identity == Identity.ARDUPILOT and self.state.mode != Mode.GUIDED:
            return Outcome(DENIED, "")  # ArduPilot ignores setpoints outside GUIDED, silently
        self.state.last_sp_t = t_s
        self.state.last_sp = sp
        if self.state.armed and self.state.mode in (Mode.OFFBOARD, Mode.GUIDED):
            apply_setpoint(self.state, t_s, sp)
        return Outcome(ACCEPTED)

    def set_mission(self, items: list[MissionItem]) -> Outcome:
        """Replace the mission (refused while flying it)."""
        if self.state.armed and self.state.mode == Mode.MISSION:
            return Outcome(DENIED, "Mission upload denied: mission running")
        for it in items:
            if it.kind not in MISSION_KINDS:
                return Outcome(UNSUPPORTED, f"Mission item {it.kind} unsupported")
            if it.p_enu is not None and (not finite(it.p_enu) or not self.state.inside_fence(it.p_enu)):
                return Outcome(DENIED, "Mission denied: item outside geofence")
        self.state.plan.replace(items)
        return Outcome(ACCEPTED)

    def disarm(self, t_s: float, force: bool = False, reason: str = "Disarmed") -> Outcome:
        """Disarm; refused in the air unless ``force`` (motors stop, the vehicle falls)."""
        return disarm(self.state, t_s, force, reason)

    def land(self, t_s: float, x: np.ndarray | None) -> Outcome:
        """NAV_LAND: land where we are."""
        return land(self.state, t_s, x)

    def set_home(self, p_enu) -> None:
        """DO_SET_HOME at ``p_enu`` (ENU [m]; the caller checked it)."""
        self.state.set_home(p_enu)

    def setpoint_refused(self) -> None:
        """A setpoint the decoder refused before it reached the manager: counted in ``rejected_setpoints``."""
        self.state.rejected_setpoints += 1

    def set_limits(self, limits: ShaperLimits) -> None:
        """New shaping limits, effective from the next tick."""
        self.state.settings.limits = limits
        self.state.target.limits = limits

    def set_mission_current(self, seq: int) -> None:
        """MISSION_SET_CURRENT: the item to fly next (0 <= ``seq`` < items; the caller checks)."""
        self.state.plan.seq = seq
