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

Home is the position at arming (as PX4 sets it); ground height is the height at arming.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from gateway.mavlink.modes import HOLD_MODE, INITIAL_MODE, Identity, Mode, mode_name, modes_of
from gateway.mavlink.shaper import SetpointShaper, ShaperLimits
from qdelay_sitl.control.api import Reference
from qdelay_sitl.model.rotations import yaw_enu_of_state

# MAV_RESULT
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED, IN_PROGRESS = 0, 1, 2, 3, 4, 5
# MAV_SEVERITY
SEV_CRITICAL, SEV_ERROR, SEV_WARNING, SEV_NOTICE, SEV_INFO = 2, 3, 4, 5, 6

FENCE_NONE, FENCE_WARN, FENCE_HOLD, FENCE_RTL, FENCE_LAND = 0, 1, 2, 3, 5  # PX4 GF_ACTION numbers

IN_AIR_HEIGHT_M = 0.3  # above ground height at arming: in air
LAND_DETECT_SPEED_M_S = 0.15
LAND_DETECT_TIME_S = 0.8
LAND_CONTACT_HEIGHT_M = 0.1  # within this of the take-off ground height: touchdown [m]
LAND_CONTACT_TIME_S = 0.2
LAND_LEAD_M = 0.15  # landing reference at most this far below the vehicle [m]


class LandedState(IntEnum):
    """MAV_LANDED_STATE."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


@dataclass
class FlightSettings:
    """Live-tunable flight settings (the parameter store writes them). SI units.

    Attributes:
        takeoff_alt_m: MIS_TAKEOFF_ALT, default takeoff height above home [m].
        offboard_loss_timeout_s: COM_OF_LOSS_T [s].
        land_speed_m_s: descent speed in Land [m/s].
        rtl_alt_m: RTL_RETURN_ALT, return height above home [m].
        disarm_after_land_s: COM_DISARM_LAND [s].
        disarm_preflight_s: COM_DISARM_PRFLT, disarm when armed on ground without taking off [s] (0: off).
        fence_radius_m / fence_alt_max_m: geofence cylinder about home [m] (0 disables a limit).
        fence_action: GF_ACTION number (0 none, 1 warn, 2 hold, 3 RTL, 5 land).
        guided_velocity_timeout_s: ArduPilot GUIDED velocity-target timeout [s].
        acceptance_radius_m: NAV_ACC_RAD, waypoint / takeoff reached radius [m].
        limits: shaping limits.
    """

    takeoff_alt_m: float = 2.5
    offboard_loss_timeout_s: float = 1.0
    land_speed_m_s: float = 0.7
    rtl_alt_m: float = 10.0
    disarm_after_land_s: float = 2.0
    disarm_preflight_s: float = 10.0
    fence_radius_m: float = 200.0
    fence_alt_max_m: float = 100.0
    fence_action: int = FENCE_RTL
    guided_velocity_timeout_s: float = 3.0
    acceptance_radius_m: float = 0.5
    limits: ShaperLimits = field(default_factory=ShaperLimits)


@dataclass(frozen=True)
class Health:
    """What pre-arm checks need from the backend: the plant answers and its state is recent."""

    plant_alive: bool
    state_fresh: bool

    @property
    def ok(self) -> bool:
        return self.plant_alive and self.state_fresh


@dataclass(frozen=True)
class Outcome:
    """Result of a command: a MAV_RESULT and a reason (sent as STATUSTEXT when not empty)."""

    result: int
    text: str = ""

    @property
    def accepted(self) -> bool:
        return self.result == ACCEPTED


@dataclass(frozen=True)
class Setpoint:
    """An absolute ENU setpoint; None = field ignored (type_mask). SI units."""

    p_enu: np.ndarray | None = None
    v_enu: np.ndarray | None = None
    a_enu: np.ndarray | None = None
    yaw_rad: float | None = None
    yaw_rate_rad_s: float | None = None


@dataclass(frozen=True)
class MissionItem:
    """One mission step in ENU: ``kind`` in takeoff, waypoint, land, rtl; ``p_enu`` None = here."""

    kind: str
    p_enu: np.ndarray | None = None
    hold_s: float = 0.0
    yaw_rad: float | None = None


def _finite(*vals) -> bool:
    for v in vals:
        if v is None:
            continue
        if not np.all(np.isfinite(np.asarray(v, dtype=float))):
            return False
    return True


class FlightManager:
    """Pure flight logic for one vehicle. All positions ENU [m], times [s] (sim/gateway clock)."""

    ARMABLE = {
        Identity.PX4: {Mode.HOLD, Mode.POSITION, Mode.TAKEOFF, Mode.OFFBOARD, Mode.MISSION},
        Identity.ARDUPILOT: {Mode.GUIDED, Mode.LOITER, Mode.MISSION},
    }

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
        self.mission: list[MissionItem] = []
        self.mission_seq = 0
        self.mission_reached: list[int] = []
        self.rejected_setpoints = 0
        self._shaper = SetpointShaper(self.settings.limits, np.zeros(3), 0.0)
        self._last_t: float | None = None
        self._last_x: np.ndarray | None = None
        self._last_sp_t = -math.inf
        self._last_sp: Setpoint | None = None
        self._armed_t = 0.0
        self._took_off = False
        self._takeoff_target: np.ndarray | None = None
        self._pending_takeoff_alt: float | None = None
        self._rtl_phase = ""
        self._land_since: float | None = None
        self._contact_since: float | None = None
        self._landed_t: float | None = None
        self._fence_breached = False
        self._health_lost = False
        self._hold_until: float | None = None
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

    def _hold_mode(self) -> Mode:
        if self.identity == Identity.ARDUPILOT and self.mode == Mode.GUIDED:
            return Mode.GUIDED
        return HOLD_MODE[self.identity]

    def inside_fence(self, p_enu) -> bool:
        """True when ``p_enu`` is inside the geofence cylinder about home (or the fence is off)."""
        s = self.settings
        d = np.asarray(p_enu, dtype=float) - self.home_enu
        if s.fence_radius_m > 0.0 and math.hypot(d[0], d[1]) > s.fence_radius_m:
            return False
        return not (s.fence_alt_max_m > 0.0 and d[2] > s.fence_alt_max_m)

    def _observe(self, x: np.ndarray | None) -> None:
        if x is not None and not self.home_set and _finite(x):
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

    # ------------------------------------------------------------------ commands
    def arm(self, t_s: float, x: np.ndarray, health: Health, force: bool = False) -> Outcome:
        """Arm after pre-arm checks (``force`` skips the mode, landed and fence checks, never health)."""
        self._observe(x)
        if self.armed:
            return Outcome(ACCEPTED)
        if not health.plant_alive:
            return Outcome(DENIED, "Arming denied: plant not responding")
        if not health.state_fresh:
            return Outcome(DENIED, "Arming denied: vehicle state stale")
        if not force:
            if self.mode not in self.ARMABLE[self.identity]:
                return Outcome(DENIED, f"Arming denied: mode {self.mode_text} not armable")
            if float(np.linalg.norm(x[3:6])) > 0.5:
                return Outcome(DENIED, "Arming denied: vehicle moving")
            if self.mode == Mode.MISSION and not self.mission:
                return Outcome(DENIED, "Arming denied: no mission")
        self.armed = True
        self._armed_t = t_s
        self._took_off = False
        self.home_enu = np.array(x[0:3], dtype=float)
        self.home_yaw_rad = yaw_enu_of_state(x)
        self.home_set = True
        self.ground_z_m = float(x[2])
        self.landed_state = LandedState.ON_GROUND
        self._land_since = self._landed_t = None
        self._fence_breached = False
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
        if mode in (Mode.RTL, Mode.LAND) and self.armed and not self.in_air and mode == Mode.RTL:
            return Outcome(DENIED, "RTL denied: landed")
        self.mode = mode
        self._event(SEV_INFO, f"Mode {self.mode_text}")
        if not self.armed:
            return Outcome(ACCEPTED)
        if mode in (Mode.HOLD, Mode.POSITION, Mode.LOITER, Mode.GUIDED):
            self._shaper.hold_here()
        elif mode == Mode.TAKEOFF:
            self._start_takeoff(None)
        elif mode == Mode.LAND:
            self._start_land()
        elif mode == Mode.RTL:
            self._rtl_phase = "climb"
        elif mode == Mode.OFFBOARD and self._last_sp is not None:
            self._apply_setpoint(t_s, self._last_sp)
        elif mode == Mode.MISSION:
            self._start_mission(t_s)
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
            self.mode = Mode.TAKEOFF
            self._event(SEV_INFO, "Mode Takeoff")
        self._pending_takeoff_alt = h
        if self.armed:
            self._start_takeoff(h)
        return Outcome(ACCEPTED)

    def land(self, t_s: float, x: np.ndarray | None) -> Outcome:
        """NAV_LAND: land where we are."""
        self._observe(x)
        mode = Mode.LAND
        if self.mode != mode:
            self.mode = mode
            self._event(SEV_INFO, f"Mode {self.mode_text}")
        if self.armed:
            self._start_land()
        return Outcome(ACCEPTED)

    def rtl(self, t_s: float, x: np.ndarray | None) -> Outcome:
        """NAV_RETURN_TO_LAUNCH."""
        return self.set_mode(t_s, x, Mode.RTL) if self.mode != Mode.RTL else Outcome(ACCEPTED)

    def reposition(self, t_s: float, x: np.ndarray, p_enu, yaw_rad: float | None, change_mode: bool) -> Outcome:
        """DO_REPOSITION (QGC "go to"): fly to ``p_enu`` and hold there."""
        self._observe(x)
        if p_enu is None or not _finite(p_enu, yaw_rad):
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
                self.mode = Mode.GUIDED
                self._event(SEV_INFO, "Mode GUIDED")
        elif self.mode != Mode.HOLD:
            self.mode = Mode.HOLD
            self._event(SEV_INFO, "Mode Hold")
        self._shaper.go_to(p_enu, yaw_rad)
        return Outcome(ACCEPTED)

    def setpoint(self, t_s: float, x: np.ndarray | None, sp: Setpoint) -> Outcome:
        """An offboard / guided setpoint (absolute ENU). NaN or out-of-fence ones are rejected."""
        self._observe(x)
        if not _finite(sp.p_enu, sp.v_enu, sp.a_enu, sp.yaw_rad, sp.yaw_rate_rad_s):
            self.rejected_setpoints += 1
            return Outcome(DENIED, "Setpoint rejected: not finite")
        if sp.p_enu is None and sp.v_enu is None and sp.a_enu is not None:
            self.rejected_setpoints += 1
            return Outcome(UNSUPPORTED, "Setpoint rejected: acceleration only")
        if sp.p_enu is not None and not self.inside_fence(sp.p_enu):
            self.rejected_setpoints += 1
            return Outcome(DENIED, "Setpoint rejected: outside geofence")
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
            if it.kind not in ("takeoff", "waypoint", "land", "rtl"):
                return Outcome(UNSUPPORTED, f"Mission item {it.kind} unsupported")
            if it.p_enu is not None and (not _finite(it.p_enu) or not self.inside_fence(it.p_enu)):
                return Outcome(DENIED, "Mission denied: item outside geofence")
        self.mission = list(items)
        self.mission_seq = 0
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
        sh = self._shaper
        if xy is None:
            xy = sh.p_target if sh.kind == sh.POSITION else sh.stopping_point()
        sh.fly_velocity([0.0, 0.0, -self.settings.land_speed_m_s], xy_hold=xy)
        self._shaper.v_down_override = self.settings.land_speed_m_s
        self._land_since = self._contact_since = None
        if self.in_air:
            self.landed_state = LandedState.LANDING

    def _start_mission(self, t_s: float) -> None:
        self.mission_seq = 0
        self._hold_until = None
        self._goto_mission_item()

    def _goto_mission_item(self) -> None:
        if self.mission_seq >= len(self.mission):
            return
        it = self.mission[self.mission_seq]
        if it.kind == "takeoff":
            z = it.p_enu[2] if it.p_enu is not None else self.home_enu[2] + self.settings.takeoff_alt_m
            x = self._last_x if self._last_x is not None else self.home_enu
            self._shaper.go_to([x[0], x[1], z], it.yaw_rad)
        elif it.kind == "waypoint":
            self._shaper.go_to(it.p_enu, it.yaw_rad)
        elif it.kind == "land":
            if it.p_enu is not None:
                self._shaper.go_to([it.p_enu[0], it.p_enu[1], self._shaper.p[2]])
                self._rtl_phase = "mission_land_approach"
            else:
                self._start_land()
        elif it.kind == "rtl":
            self._rtl_phase = "climb"

    def _apply_setpoint(self, t_s: float, sp: Setpoint) -> None:
        sh = self._shaper
        if sp.p_enu is not None and sp.v_enu is not None:
            sh.pass_through(t_s, sp.p_enu, sp.v_enu, sp.a_enu, sp.yaw_rad, sp.yaw_rate_rad_s)
        elif sp.p_enu is not None:
            sh.go_to(sp.p_enu, sp.yaw_rad)
            if sp.yaw_rad is None and sp.yaw_rate_rad_s is not None:
                sh.yaw_rate_target = sp.yaw_rate_rad_s
        elif sp.v_enu is not None:
            sh.fly_velocity(sp.v_enu, sp.yaw_rad, sp.yaw_rate_rad_s)
            self._velocity_mode_t = t_s
        else:
            sh._set_yaw(sp.yaw_rad, sp.yaw_rate_rad_s)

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
        if not health.ok:
            if not self._health_lost:
                self._health_lost = True
                self._event(SEV_CRITICAL, "Failsafe: vehicle state lost")
                if self.in_air and self.mode != Mode.LAND:
                    self.land(t_s, None)
            if not self.in_air:
                self.disarm(t_s, reason="Disarmed: state lost on ground")
                return None
        else:
            self._health_lost = False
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
        sh = self._shaper
        if sh.v_down_override is not None and sh.kind == sh.VELOCITY:
            # landing: descend, but keep the reference at most LAND_LEAD_M below the vehicle, so that
            # on the ground it pushes only a little (no adaptive-gain wind-up)
            sh.v_target[2] = -self.settings.land_speed_m_s
        z_prev = float(sh.p[2])
        p, v, a, yaw = sh.step(t_s, dt)
        if sh.v_down_override is not None and sh.kind == sh.VELOCITY and p[2] < x[2] - LAND_LEAD_M:
            # the vehicle stopped (touchdown): the reference waits LAND_LEAD_M below it, and never rises
            # (a vehicle climbing away must not drag its landing reference up)
            p[2] = sh.p[2] = min(z_prev, float(x[2]) - LAND_LEAD_M)
            v[2] = sh.v[2] = 0.0
            a[2] = sh.a[2] = 0.0
        self._last_ref = Reference(p_enu=p, v_enu=v, a_enu=a, yaw_rad=yaw)
        return self._last_ref

    def _update_landed(self, t_s: float, x: np.ndarray) -> None:
        height = float(x[2]) - self.ground_z_m
        speed = float(np.linalg.norm(x[3:6]))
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
            # landed when told to descend with the reference below the vehicle, and either back at the
            # height of the ground it took off from for LAND_CONTACT_TIME_S (touchdown on flat ground:
            # decided fast, because the adaptive gains wind up while the ground blocks the descent), or
            # not moving for LAND_DETECT_TIME_S (ground at another height)
            descending = self._shaper.v_down_override is not None and self._shaper.p[2] < x[2] - 0.05
            still = abs(float(x[5])) < LAND_DETECT_SPEED_M_S and speed < 2 * LAND_DETECT_SPEED_M_S
            contact = descending and height < LAND_CONTACT_HEIGHT_M
            self._contact_since = None if not contact else (t_s if self._contact_since is None else self._contact_since)
            moving = not (descending and still)
            self._land_since = None if moving else (t_s if self._land_since is None else self._land_since)
            if (self._contact_since is not None and t_s - self._contact_since >= LAND_CONTACT_TIME_S) or (
                self._land_since is not None and t_s - self._land_since >= LAND_DETECT_TIME_S
            ):
                self.landed_state = LandedState.ON_GROUND
                self._landed_t = t_s
                self._land_since = self._contact_since = None
                self.ground_z_m = min(self.ground_z_m, float(x[2])) if contact else float(x[2])
                self._shaper.reset([x[0], x[1], x[2]], self._shaper.yaw)
                self._event(SEV_INFO, "Landing detected")
        if self._landed_t is not None and self.landed_state == LandedState.ON_GROUND:
            if t_s - self._landed_t >= self.settings.disarm_after_land_s:
                self._landed_t = None
                self.disarm(t_s, reason="Disarmed after landing")

    def _wants_up(self) -> bool:
        """True when the reference aims above the in-air height (a takeoff is under way)."""
        sh = self._shaper
        if sh.kind == sh.POSITION:
            z = sh.p_target[2]
        elif sh.kind == sh.VELOCITY:
            z = sh.p[2] + sh.v_target[2]
        else:
            z = sh._pt[0][2]
        return z > self.ground_z_m + IN_AIR_HEIGHT_M

    def _mode_logic(self, t_s: float, x: np.ndarray) -> None:
        s = self.settings
        sh = self._shaper
        mode = self.mode
        if mode == Mode.TAKEOFF and self._takeoff_target is not None:
            if sh.arrived(0.05) and abs(x[2] - self._takeoff_target[2]) < s.acceptance_radius_m:
                self._event(SEV_INFO, "Takeoff complete")
                self._takeoff_target = None
                if self.identity == Identity.PX4:
                    self.mode = Mode.HOLD
                    self._event(SEV_INFO, "Mode Hold")
        elif mode == Mode.OFFBOARD:
            if t_s - self._last_sp_t > s.offboard_loss_timeout_s:
                self.mode = HOLD_MODE[self.identity]
                sh.hold_here()
                self._event(SEV_WARNING, "Offboard lost: holding")
        elif mode == Mode.GUIDED:
            if sh.kind == sh.VELOCITY and t_s - self._velocity_mode_t > s.guided_velocity_timeout_s:
                sh.hold_here()
        elif mode == Mode.RTL or (mode == Mode.MISSION and self._rtl_phase and self._rtl_phase != "land"):
            self._rtl_logic(x)
        elif mode == Mode.MISSION:
            self._mission_logic(t_s, x)
        if self.mode == Mode.MISSION and self._rtl_phase == "land" and not self.armed:
            self._rtl_phase = ""

    def _rtl_logic(self, x: np.ndarray) -> None:
        s = self.settings
        sh = self._shaper
        if self._rtl_phase == "mission_land_approach":
            if sh.arrived(s.acceptance_radius_m):
                self._rtl_phase = "land"
                self._start_land(sh.p_target)
            return
        if self.landed_state == LandedState.ON_GROUND and self._rtl_phase in ("", "climb"):
            return
        alt = max(self.home_enu[2] + s.rtl_alt_m, float(sh.p[2]))
        if self._rtl_phase in ("", "climb"):
            self._rtl_phase = "climbing"
            sh.go_to([sh.p[0], sh.p[1], alt])
        elif self._rtl_phase == "climbing" and sh.arrived(s.acceptance_radius_m, 0.5):
            self._rtl_phase = "return"
            sh.go_to([self.home_enu[0], self.home_enu[1], sh.p_target[2]])
        elif self._rtl_phase == "return" and sh.arrived(s.acceptance_radius_m, 0.5):
            self._rtl_phase = "land"
            self._start_land(self.home_enu)

    def _mission_logic(self, t_s: float, x: np.ndarray) -> None:
        if self.mission_seq >= len(self.mission):
            return
        it = self.mission[self.mission_seq]
        if it.kind in ("land", "rtl"):
            return  # ends in a landing; the land detector disarms
        sh = self._shaper
        reached = sh.arrived(self.settings.acceptance_radius_m) and (
            float(np.linalg.norm(x[0:3] - sh.p_target)) <= self.settings.acceptance_radius_m
        )
        if not reached:
            return
        if self._hold_until is None:
            self._hold_until = t_s + it.hold_s
        if t_s < self._hold_until:
            return
        self._hold_until = None
        self.mission_reached.append(self.mission_seq)
        self.mission_seq += 1
        if self.mission_seq < len(self.mission):
            self._goto_mission_item()
        else:
            self._event(SEV_INFO, "Mission finished")
            self.mode = HOLD_MODE[self.identity]
            sh.hold_here()

    def _check_fence(self, t_s: float, x: np.ndarray) -> None:
        s = self.settings
        if not self.in_air or self.inside_fence(x[0:3]):
            if self.inside_fence(x[0:3]):
                self._fence_breached = False
            return
        if self._fence_breached:
            return
        self._fence_breached = True
        action = int(s.fence_action)
        self._event(SEV_CRITICAL, "Geofence breached")
        if action == FENCE_HOLD:
            self.mode = HOLD_MODE[self.identity]
            self._shaper.go_to(self._fence_clamp(self._shaper.stopping_point()))
        elif action == FENCE_RTL:
            self.mode = Mode.RTL
            self._rtl_phase = "climb"
        elif action == FENCE_LAND:
            self.mode = Mode.LAND
            self._start_land()

    def _fence_clamp(self, p: np.ndarray) -> np.ndarray:
        s = self.settings
        d = p - self.home_enu
        r = math.hypot(d[0], d[1])
        lim = max(0.0, s.fence_radius_m - 1.0)
        if r > lim:
            d[0] *= lim / r
            d[1] *= lim / r
        d[2] = min(d[2], s.fence_alt_max_m - 1.0)
        return self.home_enu + d
