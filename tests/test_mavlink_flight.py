"""Flight manager and setpoint shaper (pure units; the vehicle follows its reference ideally here,
a fake that is enough to exercise mode logic. Closed-loop flights with the real plant are in
test_mavlink_udp.py)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gateway.mavlink.flight import (
    ACCEPTED,
    DENIED,
    FAILED,
    FlightManager,
    FlightSettings,
    Health,
    LandedState,
    MissionItem,
    Setpoint,
    tick,
)
from gateway.mavlink.flight.shaper import ShaperLimits, shape
from gateway.mavlink.flight.target import Target
from gateway.mavlink.modes import Identity, Mode

OK = Health(True, True)
DT = 0.01


def state(p=(0, 0, 0), v=(0, 0, 0), yaw=0.0):
    x = np.zeros(13)
    x[0:3] = p
    x[3:6] = v
    x[6] = math.cos(yaw / 2)
    x[9] = math.sin(yaw / 2)
    return x


class Follower:
    """Ideal vehicle: sits on its reference, ground at z = 0."""

    def __init__(self, fm: FlightManager, p=(0, 0, 0)):
        self.fm, self.t, self.x = fm, 0.0, state(p)
        self.refs = []

    def run(self, seconds, health=OK, each=None):
        for _ in range(int(round(seconds / DT))):
            self.t += DT
            if each is not None:
                each(self)
            ref = tick.reference(self.fm.state, self.t, self.x, health)
            self.refs.append(ref)
            if ref is None:
                self.x[3:6] = 0.0
                self.x[2] = max(0.0, self.x[2] - 0.05)
                continue
            p, v = ref.p_enu.copy(), ref.v_enu.copy()
            if p[2] <= 0.0:
                p[2], v[:] = 0.0, 0.0
            self.x = state(p, v, ref.yaw_rad)
        return self


# ----------------------------------------------------------------------------- shaper
def _run_shaper(sh, seconds, dt=DT):
    out = []
    for k in range(int(round(seconds / dt))):
        out.append(shape(sh, (k + 1) * dt, dt))
    p = np.array([o[0] for o in out])
    v = np.array([o[1] for o in out])
    a = np.array([o[2] for o in out])
    return p, v, a


@settings(max_examples=25, deadline=None)
@given(
    st.tuples(st.floats(-15, 15), st.floats(-15, 15), st.floats(-8, 8)),
    st.floats(0.5, 5.0),
    st.floats(0.5, 4.0),
    st.floats(0.5, 4.0),
)
def test_shaper_given_position_step_then_limits_hold_and_target_reached(target, vmax, amax, bw):
    lim = ShaperLimits(vmax, vmax, vmax, amax, amax, bw)
    sh = Target(lim, np.zeros(3), 0.0)
    sh.go_to(target)
    dist = np.linalg.norm(target)
    seconds = dist / vmax + 2 * vmax / amax + 4 * math.sqrt(dist / amax) + 12.0 / bw + 2.0
    p, v, a = _run_shaper(sh, seconds)
    assert np.max(np.hypot(v[:, 0], v[:, 1])) <= vmax * 1.02 + 1e-9
    assert np.max(np.abs(v[:, 2])) <= vmax * 1.02 + 1e-9
    assert np.max(np.hypot(a[:, 0], a[:, 1])) <= amax + 1e-9
    assert np.max(np.abs(a[:, 2])) <= amax + 1e-9
    # a is continuous: jerk bounded by 2 k3 a_max
    jerk = np.abs(np.diff(a, axis=0)) / DT
    assert np.max(jerk) <= 2 * 3 * bw * amax * 1.01 + 1e-9
    # v is the derivative of p (consistent reference, Assumption 2)
    assert np.allclose(np.diff(p, axis=0) / DT, 0.5 * (v[1:] + v[:-1]), atol=0.05 * amax * DT + 1e-6)
    assert np.linalg.norm(p[-1] - np.array(target)) < 0.05 + 0.01 * dist


def test_shaper_given_small_step_then_no_overshoot():
    sh = Target(ShaperLimits(), np.zeros(3), 0.0)
    sh.go_to([0.5, 0.0, 0.0])
    p, _, _ = _run_shaper(sh, 10.0)
    assert p[:, 0].max() <= 0.5 + 1e-3
    assert abs(p[-1, 0] - 0.5) < 1e-3


def test_shaper_given_full_pva_then_passes_through_unchanged():
    sh = Target(ShaperLimits(), np.zeros(3), 0.0)
    p0, v0, a0 = np.array([1.0, 2, 3]), np.array([0.5, 0, -0.1]), np.array([0.1, 0.2, 0.0])
    sh.pass_through(10.0, p0, v0, a0, yaw_rad=0.0)
    p, v, a, _ = shape(sh, 10.0, 0.0)
    assert np.allclose(p, p0) and np.allclose(v, v0) and np.allclose(a, a0)
    p, v, a, _ = shape(sh, 10.1, 0.1)  # extrapolated at constant acceleration until the next setpoint
    assert np.allclose(p, p0 + v0 * 0.1 + 0.5 * a0 * 0.01) and np.allclose(v, v0 + a0 * 0.1)


def test_shaper_yaw_slews_at_limited_rate_the_short_way():
    sh = Target(ShaperLimits(yaw_rate_max_rad_s=0.5), np.zeros(3), math.radians(170))
    sh.go_to(np.zeros(3), yaw_rad=math.radians(-170))
    _, _, _, yaw = shape(sh, 0.1, 0.1)
    assert math.isclose(yaw, math.radians(170) + 0.05, abs_tol=1e-9)  # crosses +-180, not through 0
    for k in range(10):
        _, _, _, yaw = shape(sh, 0.2 + k * 0.1, 0.1)
    assert math.isclose(math.cos(yaw - math.radians(-170)), 1.0, abs_tol=1e-9)


# ----------------------------------------------------------------------------- arming
def test_given_plant_dead_or_state_stale_when_arming_then_denied_and_stays_disarmed():
    fm = FlightManager()
    assert fm.arm(0.0, state(), Health(False, True)).result == DENIED
    assert fm.arm(0.0, state(), Health(True, False)).result == DENIED
    assert not fm.armed
    assert tick.reference(fm.state, 0.1, state(), OK) is None


def test_given_armed_on_ground_without_takeoff_then_auto_disarms():
    fm = FlightManager(settings=FlightSettings(disarm_preflight_s=1.0))
    assert fm.arm(0.0, state(), OK).accepted
    f = Follower(fm).run(1.5)
    assert not fm.armed and f.refs[-1] is None


def test_given_in_air_when_disarm_without_force_then_denied():
    fm = FlightManager()
    fm.arm(0.0, state(), OK)
    fm.takeoff(0.0, state(), OK, 2.0)
    Follower(fm).run(3.0)
    assert fm.in_air
    assert fm.disarm(3.0).result == DENIED and fm.armed
    assert fm.disarm(3.0, force=True).accepted and not fm.armed


# ----------------------------------------------------------------------------- PX4 flight
def test_px4_takeoff_default_altitude_then_hold_then_land_and_auto_disarm():
    fm = FlightManager(Identity.PX4, FlightSettings(takeoff_alt_m=3.0))
    assert fm.arm(0.0, state(), OK).accepted
    assert fm.takeoff(0.0, state(), OK, None).accepted  # MAVSDK sends NaN -> MIS_TAKEOFF_ALT
    f = Follower(fm).run(8.0)
    assert fm.mode == Mode.HOLD and fm.landed_state == LandedState.IN_AIR
    assert abs(f.x[2] - 3.0) < 0.05
    assert max(abs(r.v_enu[2]) for r in f.refs) <= fm.settings.limits.v_up_max_m_s * 1.02
    assert fm.land(f.t, f.x).accepted
    f.run(4.0)
    assert fm.landed_state in (LandedState.LANDING, LandedState.IN_AIR) or f.x[2] < 0.5
    for _ in range(100):
        if fm.landed_state == LandedState.ON_GROUND:
            break
        f.run(0.1)
    f.run(0.5)
    assert fm.landed_state == LandedState.ON_GROUND and fm.armed and f.refs[-1] is None  # idle until disarm
    f.run(fm.settings.disarm_after_land_s)
    assert not fm.armed and f.x[2] == 0.0
    events = [t for _, t in fm.drain_events()]
    assert "Takeoff complete" in events and "Landing detected" in events and "Disarmed after landing" in events


def test_px4_takeoff_while_disarmed_selects_takeoff_and_climbs_on_arming():
    fm = FlightManager(Identity.PX4)
    assert fm.takeoff(0.0, state(), OK, 4.0).accepted  # QGC: NAV_TAKEOFF first, then arm
    assert fm.mode == Mode.TAKEOFF and not fm.armed
    assert fm.arm(0.1, state(), OK).accepted
    f = Follower(fm).run(10.0)
    assert abs(f.x[2] - 4.0) < 0.05 and fm.mode == Mode.HOLD


def _airborne(identity=Identity.PX4, **kw):
    fm = FlightManager(identity, FlightSettings(**kw))
    if identity == Identity.ARDUPILOT:
        fm.set_mode(0.0, state(), Mode.GUIDED)
    fm.arm(0.0, state(), OK)
    fm.takeoff(0.0, state(), OK, 2.0)
    f = Follower(fm).run(6.0)
    assert fm.landed_state == LandedState.IN_AIR
    return fm, f


def test_px4_offboard_refused_without_stream_then_accepted_and_loss_goes_to_hold():
    fm, f = _airborne()
    assert fm.set_mode(f.t, f.x, Mode.OFFBOARD).result == DENIED
    target = np.array([3.0, -2.0, 4.0])
    fm.setpoint(f.t, f.x, Setpoint(p_enu=target, yaw_rad=0.5))
    assert fm.mode == Mode.HOLD  # setpoint outside Offboard is only remembered
    assert fm.set_mode(f.t, f.x, Mode.OFFBOARD).accepted

    def stream(fol):
        fm.setpoint(fol.t, fol.x, Setpoint(p_enu=target, yaw_rad=0.5))

    f.run(8.0, each=stream)
    assert np.allclose(f.x[0:3], target, atol=0.05) and fm.mode == Mode.OFFBOARD
    t_last = f.t
    f.run(fm.settings.offboard_loss_timeout_s + 0.1)
    assert fm.mode == Mode.HOLD
    assert any("Offboard lost" in t for _, t in fm.drain_events())
    assert f.t - t_last > fm.settings.offboard_loss_timeout_s


def test_offboard_full_pva_trajectory_passes_through():
    fm, f = _airborne()

    def traj(t):  # the paper's Section 4 shape, shifted up
        p = np.array([1 + math.cos(0.5 * t), math.sin(0.5 * t), 2.0])
        v = np.array([-0.5 * math.sin(0.5 * t), 0.5 * math.cos(0.5 * t), 0.0])
        a = np.array([-0.25 * math.cos(0.5 * t), -0.25 * math.sin(0.5 * t), 0.0])
        return p, v, a

    p, v, a = traj(f.t)
    fm.setpoint(f.t, f.x, Setpoint(p, v, a, 0.0))
    assert fm.set_mode(f.t, f.x, Mode.OFFBOARD).accepted
    seen = []

    def stream(fol):
        p, v, a = traj(fol.t)
        fm.setpoint(fol.t, fol.x, Setpoint(p, v, a, 0.0))
        seen.append((p, v, a))

    f.run(3.0, each=stream)
    ref = f.refs[-1]
    p, v, a = seen[-1]
    assert np.allclose(ref.p_enu, p) and np.allclose(ref.v_enu, v) and np.allclose(ref.a_enu, a)


def test_nan_and_out_of_fence_setpoints_never_reach_the_reference():
    fm, f = _airborne(fence_radius_m=20.0)
    good = np.array([1.0, 1.0, 2.0])
    fm.setpoint(f.t, f.x, Setpoint(p_enu=good))
    fm.set_mode(f.t, f.x, Mode.OFFBOARD)
    bad = [
        Setpoint(p_enu=np.array([np.nan, 0, 2])),
        Setpoint(p_enu=good, yaw_rad=math.inf),
        Setpoint(v_enu=np.array([0, np.inf, 0])),
        Setpoint(p_enu=np.array([50.0, 0, 2])),
    ]
    for sp in bad:
        assert fm.setpoint(f.t, f.x, sp).result != ACCEPTED

    def stream(fol):
        fm.setpoint(fol.t, fol.x, Setpoint(p_enu=good))
        for sp in bad:
            fm.setpoint(fol.t, fol.x, sp)

    f.run(6.0, each=stream)
    assert all(r.is_finite() for r in f.refs if r is not None)
    assert max(abs(r.p_enu[0]) for r in f.refs if r is not None) < 2.0
    assert fm.rejected_setpoints >= 4 * 600


def test_given_vehicle_leaves_fence_then_rtl_brings_it_home_and_lands():
    fm, f = _airborne(fence_radius_m=8.0, rtl_alt_m=5.0)
    fm.setpoint(f.t, f.x, Setpoint(v_enu=np.array([2.0, 0, 0])))
    fm.set_mode(f.t, f.x, Mode.OFFBOARD)
    f.run(8.0, each=lambda fol: fm.setpoint(fol.t, fol.x, Setpoint(v_enu=np.array([2.0, 0, 0]))))
    assert fm.mode == Mode.RTL
    assert any("Geofence" in t for _, t in fm.drain_events())
    f.run(40.0)
    assert not fm.armed and np.linalg.norm(f.x[0:2]) < 0.6


def test_reposition_flies_there_in_hold_and_rejects_targets_outside_fence():
    fm, f = _airborne(fence_radius_m=50.0)
    assert fm.reposition(f.t, f.x, np.array([5.0, 5.0, 3.0]), None, True).accepted
    assert fm.reposition(f.t, f.x, np.array([500.0, 0, 3.0]), None, True).result == DENIED
    f.run(10.0)
    assert np.allclose(f.x[0:3], [5, 5, 3], atol=0.05) and fm.mode == Mode.HOLD


def test_mission_waypoints_are_flown_in_order_then_landed():
    fm = FlightManager()
    items = [
        MissionItem("takeoff", np.array([0, 0, 3.0])),
        MissionItem("waypoint", np.array([4.0, 0, 3.0])),
        MissionItem("waypoint", np.array([4.0, 4.0, 3.0]), hold_s=1.0),
        MissionItem("land"),
    ]
    assert fm.set_mission(items).accepted
    assert fm.set_mode(0.0, state(), Mode.MISSION).accepted
    assert fm.arm(0.0, state(), OK).accepted
    f = Follower(fm).run(40.0)
    assert fm.mission_reached == [0, 1, 2]
    assert not fm.armed and np.allclose(f.x[0:2], [4.0, 4.0], atol=0.1)


# ----------------------------------------------------------------------------- ArduPilot identity
def test_ardupilot_takeoff_needs_armed_guided_and_guided_holds_last_position_target():
    fm = FlightManager(Identity.ARDUPILOT)
    assert fm.takeoff(0.0, state(), OK, 2.0).result == FAILED  # not armed
    assert fm.set_mode(0.0, state(), Mode.LAND).accepted
    assert fm.arm(0.0, state(), OK).result == DENIED  # LAND not armable
    fm.set_mode(0.0, state(), Mode.GUIDED)
    assert fm.arm(0.0, state(), OK).accepted
    assert fm.takeoff(0.0, state(), OK, 2.0).accepted
    f = Follower(fm).run(6.0)
    assert abs(f.x[2] - 2.0) < 0.05 and fm.mode == Mode.GUIDED
    target = np.array([2.0, 3.0, 2.5])
    assert fm.setpoint(f.t, f.x, Setpoint(p_enu=target)).accepted
    f.run(20.0)  # one position target, no stream: held far beyond any timeout
    assert np.allclose(f.x[0:3], target, atol=0.05) and fm.mode == Mode.GUIDED


def test_ardupilot_velocity_target_times_out_into_a_stop():
    fm, f = _airborne(Identity.ARDUPILOT, guided_velocity_timeout_s=1.0)
    fm.setpoint(f.t, f.x, Setpoint(v_enu=np.array([1.0, 0, 0])))
    f.run(8.0)
    x_stop = f.x[0]
    f.run(2.0)
    assert abs(f.x[0] - x_stop) < 0.01 and 1.0 < x_stop < 4.0  # ~1 s at 1 m/s, then a smooth stop


def test_ardupilot_ignores_setpoints_outside_guided():
    fm, f = _airborne(Identity.ARDUPILOT)
    fm.set_mode(f.t, f.x, Mode.LOITER)
    assert fm.setpoint(f.t, f.x, Setpoint(p_enu=np.array([5.0, 0, 2]))).result == DENIED
    f.run(3.0)
    assert abs(f.x[0]) < 0.05


@pytest.mark.parametrize("identity", [Identity.PX4, Identity.ARDUPILOT])
def test_rtl_from_away_returns_home_and_disarms(identity):
    fm, f = _airborne(identity, rtl_alt_m=4.0)
    fm.reposition(f.t, f.x, np.array([6.0, -3.0, 2.0]), None, True)
    f.run(8.0)
    assert fm.rtl(f.t, f.x).accepted
    f.run(40.0)
    assert not fm.armed and np.linalg.norm(f.x[0:2]) < 0.1
    assert max(r.p_enu[2] for r in f.refs if r is not None) >= 4.0 - 0.05
