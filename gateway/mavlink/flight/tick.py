"""The flight manager's control tick (pure): what happens each tick in the mode flown.

``reference(state, t_s, x, health)`` turns one vehicle's ``FlightState`` (``state.py``: the state and
the small objects it owns: the setpoint target, geofence, mission plan, touchdown detector, RTL phases) into the
controller's ``Reference`` each tick; what the mode flown does each tick is its object's ``tick``
(``modes/``). The commands that change the state from MAVLink are ``FlightManager`` (``manager.py``),
which owns the state.
"""

from __future__ import annotations

import numpy as np

from gateway.mavlink.flight.modes import MODE_OF
from gateway.mavlink.flight.shaper import shape
from gateway.mavlink.flight.state import FlightState, disarm, land, start_land
from gateway.mavlink.flight.types import (
    FENCE_HOLD,
    FENCE_LAND,
    FENCE_RTL,
    SEV_CRITICAL,
    SEV_INFO,
    Health,
    LandedState,
)
from gateway.mavlink.modes import HOLD_MODE, Mode
from qdelay_sitl.control.api import Reference

IN_AIR_HEIGHT_M = 0.3  # above ground height at arming: in air
LAND_LEAD_M = 0.15  # landing reference at most this far below the vehicle [m]


def reference(s: FlightState, t_s: float, x: np.ndarray, health: Health | None = None) -> Reference | None:
    """The controller's reference at ``t_s`` for state ``x`` (13,), or None when disarmed."""
    health = health or Health(True, True)
    s.observe(x)
    dt = 0.0 if s.last_t is None else t_s - s.last_t
    s.last_t = t_s
    if not s.armed:
        s.last_ref = None
        return None
    if not _health_check(s, t_s, health):
        return None
    _update_landed(s, t_s, x)
    if not s.armed:
        return None
    if s.landed_t is not None:
        # landed, waiting for COM_DISARM_LAND: motors idle (off) so that nothing pushes on the
        # ground and the adaptive gains cannot wind up; a new climb target resumes control
        if not _wants_up(s):
            s.last_ref = None
            return None
        s.landed_t = None
        s.landed_state = LandedState.TAKEOFF
    _mode_logic(s, t_s, x)
    if not s.armed:
        return None
    _check_fence(s, t_s, x)
    s.last_ref = _shaped_reference(s, t_s, dt, x)
    return s.last_ref


def _health_check(s: FlightState, t_s: float, health: Health) -> bool:
    """The state-lost failsafe: land in the air, disarm on the ground (False: disarmed, no reference)."""
    if health.ok:
        s.health_lost = False
        return True
    if not s.health_lost:
        s.health_lost = True
        s.event(SEV_CRITICAL, "Failsafe: vehicle state lost")
        if s.in_air and s.mode != Mode.LAND:
            land(s, t_s, None)
    if not s.in_air:
        disarm(s, t_s, reason="Disarmed: state lost on ground")
        return False
    return True


def _shaped_reference(s: FlightState, t_s: float, dt: float, x: np.ndarray) -> Reference:
    """The reference shaped towards the target (``shaper.shape``, once a tick) by ``dt`` [s]; while
    landing, the reference is kept at most ``LAND_LEAD_M`` below the vehicle, so that on the ground it pushes
    only a little (no adaptive-gain wind-up)."""
    tg = s.target
    tg.set_descent_speed(s.settings.land_speed_m_s)
    z_prev = float(tg.p[2])
    p, v, a, yaw = shape(tg, t_s, dt)
    if tg.descending and p[2] < x[2] - LAND_LEAD_M:
        # the vehicle stopped (touchdown): the reference waits LAND_LEAD_M below it, and never rises
        # (a vehicle climbing away must not drag its landing reference up)
        tg.pin_height(min(z_prev, float(x[2]) - LAND_LEAD_M))
        p[2] = tg.p[2]
        v[2] = 0.0
        a[2] = 0.0
    return Reference(p_enu=p, v_enu=v, a_enu=a, yaw_rad=yaw)


def _update_landed(s: FlightState, t_s: float, x: np.ndarray) -> None:
    height = float(x[2]) - s.ground_z_m
    ls = s.landed_state
    if ls == LandedState.ON_GROUND:
        if _wants_up(s):
            s.landed_state = LandedState.TAKEOFF
        cfg = s.settings
        if (
            not s.took_off
            and cfg.disarm_preflight_s > 0.0
            and t_s - s.armed_t > cfg.disarm_preflight_s
            and s.landed_state == LandedState.ON_GROUND
        ):
            disarm(s, t_s, reason="Disarmed: no takeoff")
    elif ls == LandedState.TAKEOFF:
        if height > IN_AIR_HEIGHT_M:
            s.landed_state = LandedState.IN_AIR
            s.took_off = True
        elif not _wants_up(s) and height < 0.1:
            s.landed_state = LandedState.ON_GROUND
    elif ls in (LandedState.IN_AIR, LandedState.LANDING):
        tg = s.target
        descending = tg.landing and tg.p[2] < x[2] - 0.05
        landed, contact = s.touchdown.touchdown(t_s, x, height, descending)
        if landed:
            s.landed_state = LandedState.ON_GROUND
            s.landed_t = t_s
            s.ground_z_m = min(s.ground_z_m, float(x[2])) if contact else float(x[2])
            tg.reset([x[0], x[1], x[2]], tg.yaw)
            s.event(SEV_INFO, "Landing detected")
    if s.landed_t is not None and s.landed_state == LandedState.ON_GROUND:
        if t_s - s.landed_t >= s.settings.disarm_after_land_s:
            s.landed_t = None
            disarm(s, t_s, reason="Disarmed after landing")


def _wants_up(s: FlightState) -> bool:
    """True when the reference aims above the in-air height (a takeoff is under way)."""
    return s.target.aim_z() > s.ground_z_m + IN_AIR_HEIGHT_M


def _mode_logic(s: FlightState, t_s: float, x: np.ndarray) -> None:
    MODE_OF[s.mode].tick(s, t_s, x)
    if s.mode == Mode.MISSION and s.rtl.landing and not s.armed:
        s.rtl.end()


def _check_fence(s: FlightState, t_s: float, x: np.ndarray) -> None:
    if not s.fence.new_breach(s.home_enu, x[0:3], s.in_air):
        return
    action = int(s.settings.fence_action)
    s.event(SEV_CRITICAL, "Geofence breached")
    if action == FENCE_HOLD:
        s.mode = HOLD_MODE[s.identity]
        s.target.go_to(s.fence.clamp(s.home_enu, s.target.stopping_point()))
    elif action == FENCE_RTL:
        s.mode = Mode.RTL
        s.rtl.start()
    elif action == FENCE_LAND:
        s.mode = Mode.LAND
        start_land(s)

