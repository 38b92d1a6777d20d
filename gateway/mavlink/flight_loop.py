"""The flight manager's state and its control tick (pure): what happens each tick in the mode flown.

``FlightLoop`` holds one vehicle's flight state and its collaborators (the setpoint shaper, the
geofence, the mission plan, the touchdown detector, the RTL phases) and turns them into the controller's
``Reference`` each tick (:meth:`FlightLoop.reference`); the mode's per-tick rule is looked up in
``_ON_TICK``. The commands that change the state from MAVLink are ``FlightManager`` (``flight.py``).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from gateway.mavlink.fence import Geofence
from gateway.mavlink.flight_types import (
    ACCEPTED,
    DENIED,
    FENCE_HOLD,
    FENCE_LAND,
    FENCE_RTL,
    SEV_CRITICAL,
    SEV_INFO,
    SEV_WARNING,
    FlightSettings,
    Health,
    LandedState,
    MissionItem,
    Outcome,
    Setpoint,
    finite,
)
from gateway.mavlink.landing import ReturnToLaunch, TouchdownDetector
from gateway.mavlink.mission_plan import MissionPlan
from gateway.mavlink.modes import HOLD_MODE, INITIAL_MODE, Identity, Mode, mode_name
from gateway.mavlink.shaper import SetpointShaper, ShaperLimits
from qdelay_sitl.control.api import Reference
from qdelay_sitl.model.rotations import yaw_enu_of_state

IN_AIR_HEIGHT_M = 0.3  # above ground height at arming: in air
LAND_LEAD_M = 0.15  # landing reference at most this far below the vehicle [m]


class FlightLoop:
    """One vehicle's flight state and control tick (see the module docstring). ENU [m], times [s]."""

    def __init__(self, identity: Identity | str = Identity.PX4, settings: FlightSettings | None = None) -> None:
        self.identity = Identity(identity)
        self.settings = settings or FlightSettings()
        self.mode: Mode = INITIAL_MODE[self.identity]
        self.armed = False
        self.landed_state = LandedState.ON_GROUND
        self.home_enu = np.zeros(3)
        self.home_yaw_rad = 0.0
        self.home_set = False
        self.ground_z_m = 0.0
        self.events: list[tuple[int, str]] = []
        self.rejected_setpoints = 0
        self._shaper = SetpointShaper(self.settings.limits, np.zeros(3), 0.0)
        self._fence = Geofence(self.settings)
        self._plan = MissionPlan()
        self._touchdown = TouchdownDetector()
        self._rtl = ReturnToLaunch()
        self._last_t: float | None = None
        self._last_x: np.ndarray | None = None
        self._last_sp_t = -math.inf
        self._last_sp: Setpoint | None = None
        self._armed_t = 0.0
        self._took_off = False
        self._takeoff_target: np.ndarray | None = None
        self._pending_takeoff_alt: float | None = None
        self._landed_t: float | None = None
        self._health_lost = False
        self._velocity_mode_t = -math.inf
        self._last_ref: Reference | None = None

    # ------------------------------------------------------------------ helpers
    def _event(self, severity: int, text: str) -> None:
        self.events.append((severity, text[:50]))

    def drain_events(self) -> list[tuple[int, str]]:
        """Events (MAV_SEVERITY, text <= 50 chars) since the last call, oldest first."""
        out, self.events = self.events, []
        return out

    @property
    def last_x(self) -> np.ndarray | None:
        """The last finite state (13,) the manager saw (None before any): what it flies on when the
        state stops coming."""
        return self._last_x

    @property
    def in_air(self) -> bool:
        return self.landed_state in (LandedState.IN_AIR, LandedState.LANDING, LandedState.TAKEOFF)

    @property
    def mode_text(self) -> str:
        return mode_name(self.identity, self.mode)

    @property
    def mission(self) -> list[MissionItem]:
        """The mission's items (ENU)."""
        return self._plan.items

    @property
    def mission_seq(self) -> int:
        """The mission item being flown (0-based)."""
        return self._plan.seq

    @property
    def mission_reached(self) -> list[int]:
        """The mission items reached, in order."""
        return self._plan.reached

    def set_mission_current(self, seq: int) -> None:
        """MISSION_SET_CURRENT: the item to fly next (0 <= ``seq`` < items; the caller checks)."""
        self._plan.seq = seq

    def inside_fence(self, p_enu) -> bool:
        """True when ``p_enu`` is inside the geofence cylinder about home (or the fence is off)."""
        return self._fence.inside(self.home_enu, p_enu)

    def _observe(self, x: np.ndarray | None) -> None:
        if x is not None and not self.home_set and finite(x):
            self.home_enu = np.array(x[0:3], dtype=float)
            self.home_yaw_rad = yaw_enu_of_state(x)
            self.ground_z_m = float(x[2])
            self.home_set = True
        if x is not None:
            self._last_x = np.asarray(x, dtype=float)

    def set_limits(self, limits: ShaperLimits) -> None:
        """New shaping limits, effective from the next tick."""
        self.settings.limits = limits
        self._shaper.limits = limits

    def _switch(self, mode: Mode) -> None:
        """Enter ``mode`` and say so (STATUSTEXT ``Mode <name>``)."""
        self.mode = mode
        self._event(SEV_INFO, f"Mode {self.mode_text}")

    def disarm(self, t_s: float, force: bool = False, reason: str = "Disarmed") -> Outcome:
        """Disarm; refused in the air unless ``force`` (motors stop, the vehicle falls)."""
        if not self.armed:
            return Outcome(ACCEPTED)
        if self.in_air and not force:
            return Outcome(DENIED, "Disarm denied: in air (land first)")
        self.armed = False
        self.landed_state = LandedState.ON_GROUND if not force or not self.in_air else self.landed_state
        self._event(SEV_INFO, reason)
        if self.identity == Identity.PX4 and self.mode in (Mode.LAND, Mode.RTL, Mode.TAKEOFF):
            self.mode = Mode.HOLD
        self._pending_takeoff_alt = None
        return Outcome(ACCEPTED)

    def land(self, t_s: float, x: np.ndarray | None) -> Outcome:
        """NAV_LAND: land where we are."""
        self._observe(x)
        if self.mode != Mode.LAND:
            self._switch(Mode.LAND)
        if self.armed:
            self._start_land()
        return Outcome(ACCEPTED)

    # ------------------------------------------------------------------ mode actions
    def _start_takeoff(self, height_m: float | None) -> None:
        h = self.settings.takeoff_alt_m if height_m is None else height_m
        x = self._last_x
        xy = self.home_enu[0:2] if x is None else x[0:2]
        self._takeoff_target = np.array([xy[0], xy[1], self.home_enu[2] + h])
        self._shaper.go_to(self._takeoff_target)
        self._event(SEV_INFO, f"Takeoff to {h:.1f} m")

    def _start_land(self, xy=None) -> None:
        self._shaper.land(self._shaper.hold_point() if xy is None else xy, self.settings.land_speed_m_s)
        self._touchdown.reset()
        if self.in_air:
            self.landed_state = LandedState.LANDING

    def _start_mission(self, t_s: float) -> None:
        self._plan.restart()
        self._goto_mission_item()

    def _goto_mission_item(self) -> None:
        it = self._plan.current()
        if it is None:
            return
        sh = self._shaper
        if it.kind == "takeoff":
            z = it.p_enu[2] if it.p_enu is not None else self.home_enu[2] + self.settings.takeoff_alt_m
            x = self._last_x if self._last_x is not None else self.home_enu
            sh.go_to([x[0], x[1], z], it.yaw_rad)
        elif it.kind == "waypoint":
            sh.go_to(it.p_enu, it.yaw_rad)
        elif it.kind == "land":
            if it.p_enu is not None:
                sh.go_to([it.p_enu[0], it.p_enu[1], sh.p[2]])
                self._rtl.approach_landing()
            else:
                self._start_land()
        elif it.kind == "rtl":
            self._rtl.start()

    def _apply_setpoint(self, t_s: float, sp: Setpoint) -> None:
        sh = self._shaper
        if sp.p_enu is not None and sp.v_enu is not None:
            sh.pass_through(t_s, sp.p_enu, sp.v_enu, sp.a_enu, sp.yaw_rad, sp.yaw_rate_rad_s)
        elif sp.p_enu is not None:
            sh.go_to(sp.p_enu, sp.yaw_rad)
            if sp.yaw_rad is None and sp.yaw_rate_rad_s is not None:
                sh.set_yaw(None, sp.yaw_rate_rad_s)
        elif sp.v_enu is not None:
            sh.fly_velocity(sp.v_enu, sp.yaw_rad, sp.yaw_rate_rad_s)
            self._velocity_mode_t = t_s
        else:
            sh.set_yaw(sp.yaw_rad, sp.yaw_rate_rad_s)

    # ------------------------------------------------------------------ the control tick
    def reference(self, t_s: float, x: np.ndarray, health: Health | None = None) -> Reference | None:
        """The controller's reference at ``t_s`` for state ``x`` (13,), or None when disarmed."""
        health = health or Health(True, True)
        self._observe(x)
        dt = 0.0 if self._last_t is None else t_s - self._last_t
        self._last_t = t_s
        if not self.armed:
            self._last_ref = None
            return None
        if not self._health_check(t_s, health):
            return None
        self._update_landed(t_s, x)
        if not self.armed:
            return None
        if self._landed_t is not None:
            # landed, waiting for COM_DISARM_LAND: motors idle (off) so that nothing pushes on the
            # ground and the adaptive gains cannot wind up; a new climb target resumes control
            if not self._wants_up():
                self._last_ref = None
                return None
            self._landed_t = None
            self.landed_state = LandedState.TAKEOFF
        self._mode_logic(t_s, x)
        if not self.armed:
            return None
        self._check_fence(t_s, x)
        self._last_ref = self._shaped_reference(t_s, dt, x)
        return self._last_ref

    def _health_check(self, t_s: float, health: Health) -> bool:
        """The state-lost failsafe: land in the air, disarm on the ground (False: disarmed, no reference)."""
        if health.ok:
            self._health_lost = False
            return True
        if not self._health_lost:
            self._health_lost = True
            self._event(SEV_CRITICAL, "Failsafe: vehicle state lost")
            if self.in_air and self.mode != Mode.LAND:
                self.land(t_s, None)
        if not self.in_air:
            self.disarm(t_s, reason="Disarmed: state lost on ground")
            return False
        return True

    def _shaped_reference(self, t_s: float, dt: float, x: np.ndarray) -> Reference:
        """The shaper advanced by ``dt`` [s]; while landing, the reference is kept at most
        ``LAND_LEAD_M`` below the vehicle, so that on the ground it pushes only a little (no
        adaptive-gain wind-up)."""
        sh = self._shaper
        sh.set_descent_speed(self.settings.land_speed_m_s)
        z_prev = float(sh.p[2])
        p, v, a, yaw = sh.step(t_s, dt)
        if sh.descending and p[2] < x[2] - LAND_LEAD_M:
            # the vehicle stopped (touchdown): the reference waits LAND_LEAD_M below it, and never rises
            # (a vehicle climbing away must not drag its landing reference up)
            sh.pin_height(min(z_prev, float(x[2]) - LAND_LEAD_M))
            p[2] = sh.p[2]
            v[2] = 0.0
            a[2] = 0.0
        return Reference(p_enu=p, v_enu=v, a_enu=a, yaw_rad=yaw)

    def _update_landed(self, t_s: float, x: np.ndarray) -> None:
        height = float(x[2]) - self.ground_z_m
        ls = self.landed_state
        if ls == LandedState.ON_GROUND:
            if self._wants_up():
                self.landed_state = LandedState.TAKEOFF
            s = self.settings
            if (
                not self._took_off
                and s.disarm_preflight_s > 0.0
                and t_s - self._armed_t > s.disarm_preflight_s
                and self.landed_state == LandedState.ON_GROUND
            ):
                self.disarm(t_s, reason="Disarmed: no takeoff")
        elif ls == LandedState.TAKEOFF:
            if height > IN_AIR_HEIGHT_M:
                self.landed_state = LandedState.IN_AIR
                self._took_off = True
            elif not self._wants_up() and height < 0.1:
                self.landed_state = LandedState.ON_GROUND
        elif ls in (LandedState.IN_AIR, LandedState.LANDING):
            sh = self._shaper
            descending = sh.landing and sh.p[2] < x[2] - 0.05
            landed, contact = self._touchdown.touchdown(t_s, x, height, descending)
            if landed:
                self.landed_state = LandedState.ON_GROUND
                self._landed_t = t_s
                self.ground_z_m = min(self.ground_z_m, float(x[2])) if contact else float(x[2])
                sh.reset([x[0], x[1], x[2]], sh.yaw)
                self._event(SEV_INFO, "Landing detected")
        if self._landed_t is not None and self.landed_state == LandedState.ON_GROUND:
            if t_s - self._landed_t >= self.settings.disarm_after_land_s:
                self._landed_t = None
                self.disarm(t_s, reason="Disarmed after landing")

    def _wants_up(self) -> bool:
        """True when the reference aims above the in-air height (a takeoff is under way)."""
        return self._shaper.aim_z() > self.ground_z_m + IN_AIR_HEIGHT_M

    def _mode_logic(self, t_s: float, x: np.ndarray) -> None:
        mode = self.mode
        if mode == Mode.MISSION and self._rtl.flying_in_mission:
            self._rtl_tick(t_s, x)
        else:
            tick = _ON_TICK.get(mode)
            if tick is not None:
                tick(self, t_s, x)
        if self.mode == Mode.MISSION and self._rtl.landing and not self.armed:
            self._rtl.end()

    def _takeoff_tick(self, t_s: float, x: np.ndarray) -> None:
        if self._takeoff_target is None:
            return
        if self._shaper.arrived(0.05) and abs(x[2] - self._takeoff_target[2]) < self.settings.acceptance_radius_m:
            self._event(SEV_INFO, "Takeoff complete")
            self._takeoff_target = None
            if self.identity == Identity.PX4:
                self._switch(Mode.HOLD)

    def _offboard_tick(self, t_s: float, x: np.ndarray) -> None:
        if t_s - self._last_sp_t > self.settings.offboard_loss_timeout_s:
            self.mode = HOLD_MODE[self.identity]
            self._shaper.hold_here()
            self._event(SEV_WARNING, "Offboard lost: holding")

    def _guided_tick(self, t_s: float, x: np.ndarray) -> None:
        sh = self._shaper
        if sh.kind == sh.VELOCITY and t_s - self._velocity_mode_t > self.settings.guided_velocity_timeout_s:
            sh.hold_here()

    def _rtl_tick(self, t_s: float, x: np.ndarray) -> None:
        on_ground = self.landed_state == LandedState.ON_GROUND
        land_at = self._rtl.step(self._shaper, self.home_enu, self.settings, on_ground)
        if land_at is not None:
            self._start_land(land_at)

    def _mission_tick(self, t_s: float, x: np.ndarray) -> None:
        it = self._plan.current()
        if it is None or it.kind in ("land", "rtl"):
            return  # past the end, or it ends in a landing; the land detector disarms
        sh = self._shaper
        acc = self.settings.acceptance_radius_m
        reached = sh.arrived(acc) and float(np.linalg.norm(x[0:3] - sh.p_target)) <= acc
        if not reached or not self._plan.held(t_s, it.hold_s):
            return
        if self._plan.advance():
            self._goto_mission_item()
        else:
            self._event(SEV_INFO, "Mission finished")
            self.mode = HOLD_MODE[self.identity]
            sh.hold_here()

    def _check_fence(self, t_s: float, x: np.ndarray) -> None:
        if not self._fence.new_breach(self.home_enu, x[0:3], self.in_air):
            return
        action = int(self.settings.fence_action)
        self._event(SEV_CRITICAL, "Geofence breached")
        if action == FENCE_HOLD:
            self.mode = HOLD_MODE[self.identity]
            self._shaper.go_to(self._fence.clamp(self.home_enu, self._shaper.stopping_point()))
        elif action == FENCE_RTL:
            self.mode = Mode.RTL
            self._rtl.start()
        elif action == FENCE_LAND:
            self.mode = Mode.LAND
            self._start_land()


# what an armed vehicle does each tick in a mode (reference)
_ON_TICK: dict[Mode, Callable[[FlightLoop, float, np.ndarray], None]] = {
    Mode.TAKEOFF: FlightLoop._takeoff_tick,
    Mode.OFFBOARD: FlightLoop._offboard_tick,
    Mode.GUIDED: FlightLoop._guided_tick,
    Mode.RTL: FlightLoop._rtl_tick,
    Mode.MISSION: FlightLoop._mission_tick,
}
