"""One vehicle's flight state (pure): a dataclass of what the flight manager knows, the small objects it
owns (the setpoint target, geofence, mission plan, touchdown detector, RTL phases), and the mode actions both
the commands (``manager.py``) and the control tick (``tick.py``) take: start a takeoff, a landing, a
mission or its next item, apply a setpoint, land, disarm. ENU [m], times [s]."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from gateway.mavlink.flight.fence import Geofence
from gateway.mavlink.flight.landing import ReturnToLaunch, TouchdownDetector
from gateway.mavlink.flight.mission_plan import MissionPlan
from gateway.mavlink.flight.target import Target
from gateway.mavlink.flight.types import (
    ACCEPTED,
    DENIED,
    SEV_INFO,
    FlightSettings,
    LandedState,
    Outcome,
    Setpoint,
    finite,
)
from gateway.mavlink.modes import INITIAL_MODE, Identity, Mode, mode_name
from qdelay_sitl.control.api import Reference
from qdelay_sitl.model.rotations import yaw_enu_of_state


@dataclass
class FlightState:
    """What one vehicle's flight manager knows. Home is the position at arming (as PX4 sets it), or the
    first finite state seen, or set by DO_SET_HOME; ground height is the height at arming."""

    identity: Identity
    settings: FlightSettings
    mode: Mode
    target: Target  # what the reference aims at: set by setpoints, commands and modes, shaped by the tick
    fence: Geofence
    plan: MissionPlan = field(default_factory=MissionPlan)
    touchdown: TouchdownDetector = field(default_factory=TouchdownDetector)
    rtl: ReturnToLaunch = field(default_factory=ReturnToLaunch)
    armed: bool = False
    landed_state: LandedState = LandedState.ON_GROUND
    home_enu: np.ndarray = field(default_factory=lambda: np.zeros(3))
    home_yaw_rad: float = 0.0
    home_set: bool = False
    ground_z_m: float = 0.0
    events: list[tuple[int, str]] = field(default_factory=list)
    rejected_setpoints: int = 0
    last_t: float | None = None  # the last control tick's time
    last_x: np.ndarray | None = None  # the last state seen
    last_sp_t: float = -math.inf  # the last accepted setpoint and its time
    last_sp: Setpoint | None = None
    armed_t: float = 0.0
    took_off: bool = False
    takeoff_target: np.ndarray | None = None
    pending_takeoff_alt: float | None = None  # PX4: NAV_TAKEOFF while disarmed, climbed on arming
    landed_t: float | None = None  # touchdown time, until COM_DISARM_LAND disarms
    health_lost: bool = False
    velocity_mode_t: float = -math.inf  # the last velocity setpoint's time (GUIDED timeout)
    last_ref: Reference | None = None

    @classmethod
    def initial(cls, identity: Identity | str = Identity.PX4, settings: FlightSettings | None = None) -> FlightState:
        """Disarmed on the ground in the identity's initial mode, home unknown."""
        identity = Identity(identity)
        settings = settings or FlightSettings()
        return cls(identity, settings, INITIAL_MODE[identity], Target(settings.limits, np.zeros(3), 0.0),
                   Geofence(settings))

    @property
    def in_air(self) -> bool:
        return self.landed_state in (LandedState.IN_AIR, LandedState.LANDING, LandedState.TAKEOFF)

    @property
    def mode_text(self) -> str:
        return mode_name(self.identity, self.mode)

    def event(self, severity: int, text: str) -> None:
        self.events.append((severity, text[:50]))

    def switch(self, mode: Mode) -> None:
        """Enter ``mode`` and say so (STATUSTEXT ``Mode <name>``)."""
        self.mode = mode
        self.event(SEV_INFO, f"Mode {self.mode_text}")

    def observe(self, x: np.ndarray | None) -> None:
        """A state seen: the last one kept; the first finite one sets home if nothing has."""
        if x is not None and not self.home_set and finite(x):
            self.home_enu = np.array(x[0:3], dtype=float)
            self.home_yaw_rad = yaw_enu_of_state(x)
            self.ground_z_m = float(x[2])
            self.home_set = True
        if x is not None:
            self.last_x = np.asarray(x, dtype=float)

    def set_home(self, p_enu) -> None:
        """DO_SET_HOME: home at ``p_enu`` (the geofence and RTL measure from it)."""
        self.home_enu = np.array(p_enu, dtype=float)
        self.home_set = True

    def inside_fence(self, p_enu) -> bool:
        """True when ``p_enu`` is inside the geofence cylinder about home (or the fence is off)."""
        return self.fence.inside(self.home_enu, p_enu)


# ---------------------------------------------------------------------- mode actions
def start_takeoff(s: FlightState, height_m: float | None) -> None:
    h = s.settings.takeoff_alt_m if height_m is None else height_m
    x = s.last_x
    xy = s.home_enu[0:2] if x is None else x[0:2]
    s.takeoff_target = np.array([xy[0], xy[1], s.home_enu[2] + h])
    s.target.go_to(s.takeoff_target)
    s.event(SEV_INFO, f"Takeoff to {h:.1f} m")


def start_land(s: FlightState, xy=None) -> None:
    s.target.land(s.target.hold_point() if xy is None else xy, s.settings.land_speed_m_s)
    s.touchdown.reset()
    if s.in_air:
        s.landed_state = LandedState.LANDING


def start_mission(s: FlightState, t_s: float) -> None:
    s.plan.restart()
    goto_mission_item(s)


def goto_mission_item(s: FlightState) -> None:
    it = s.plan.current()
    if it is None:
        return
    tg = s.target
    if it.kind == "takeoff":
        z = it.p_enu[2] if it.p_enu is not None else s.home_enu[2] + s.settings.takeoff_alt_m
        x = s.last_x if s.last_x is not None else s.home_enu
        tg.go_to([x[0], x[1], z], it.yaw_rad)
    elif it.kind == "waypoint":
        tg.go_to(it.p_enu, it.yaw_rad)
    elif it.kind == "land":
        if it.p_enu is not None:
            tg.go_to([it.p_enu[0], it.p_enu[1], tg.p[2]])
            s.rtl.approach_landing()
        else:
            start_land(s)
    elif it.kind == "rtl":
        s.rtl.start()


def apply_setpoint(s: FlightState, t_s: float, sp: Setpoint) -> None:
    tg = s.target
    if sp.p_enu is not None and sp.v_enu is not None:
        tg.pass_through(t_s, sp.p_enu, sp.v_enu, sp.a_enu, sp.yaw_rad, sp.yaw_rate_rad_s)
    elif sp.p_enu is not None:
        tg.go_to(sp.p_enu, sp.yaw_rad)
        if sp.yaw_rad is None and sp.yaw_rate_rad_s is not None:
            tg.set_yaw(None, sp.yaw_rate_rad_s)
    elif sp.v_enu is not None:
        tg.fly_velocity(sp.v_enu, sp.yaw_rad, sp.yaw_rate_rad_s)
        s.velocity_mode_t = t_s
    else:
        tg.set_yaw(sp.yaw_rad, sp.yaw_rate_rad_s)


def disarm(s: FlightState, t_s: float, force: bool = False, reason: str = "Disarmed") -> Outcome:
    """Disarm; refused in the air unless ``force`` (motors stop, the vehicle falls)."""
    if not s.armed:
        return Outcome(ACCEPTED)
    if s.in_air and not force:
        return Outcome(DENIED, "Disarm denied: in air (land first)")
    s.armed = False
    s.landed_state = LandedState.ON_GROUND if not force or not s.in_air else s.landed_state
    s.event(SEV_INFO, reason)
    if s.identity == Identity.PX4 and s.mode in (Mode.LAND, Mode.RTL, Mode.TAKEOFF):
        s.mode = Mode.HOLD
    s.pending_takeoff_alt = None
    return Outcome(ACCEPTED)


def land(s: FlightState, t_s: float, x: np.ndarray | None) -> Outcome:
    """NAV_LAND: land where we are."""
    s.observe(x)
    if s.mode != Mode.LAND:
        s.switch(Mode.LAND)
    if s.armed:
        start_land(s)
    return Outcome(ACCEPTED)
