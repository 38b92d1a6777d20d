"""Control laws: Lyapunov P (eqs 13/25), switching term (14/26), adaptive gain (15/27), eq (18), and the
Controller API for all three kinds (adaptive, nominal, lee) on finite, extreme and NaN inputs."""

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from qdelay_sitl.config.scenarios import CONFIG_DIR, load_vehicle
from qdelay_sitl.control import lyapunov
from qdelay_sitl.control.api import Controller, OuterCommand, Reference
from qdelay_sitl.control.laws import adapt_gain, desired_attitude, switching_term
from qdelay_sitl.control.layout import CS_DIM
from qdelay_sitl.control.params import KINDS, controller_config_from_dict, load_controller_config, lyapunov_p
from qdelay_sitl.model.dynamics import hover_state
from qdelay_sitl.model.rotations import euler_zyx_to_matrix, matrix_to_quat

PAPER = load_vehicle(CONFIG_DIR / "vehicles" / "paper.toml", 0.0)
DT = 0.001
relaxed = settings(deadline=None)

pos_gain = st.floats(min_value=0.05, max_value=20.0, allow_nan=False)
gain3 = st.tuples(pos_gain, pos_gain, pos_gain)
gain6 = st.tuples(pos_gain, pos_gain, pos_gain, pos_gain, pos_gain, pos_gain)
unit = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False)
direction = (
    st.tuples(unit, unit, unit).filter(lambda v: np.linalg.norm(v) > 0.1).map(lambda v: np.array(v) / np.linalg.norm(v))
)


@pytest.fixture(autouse=True, scope="module")
def _p_cache_of_its_own(tmp_path_factory):
    """The P of the random gains below kept in a folder of this module's (control/lyapunov.py), not beside the
    checkout's numba cache: a file per set of gains solved."""
    folder = tmp_path_factory.mktemp("lyapunov")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(lyapunov, "cache_file", lambda key: folder / f"{key.hex()}.bin")
        yield


def _a_matrix(k1, k2):
    a = np.zeros((6, 6))
    a[0:3, 3:6] = np.eye(3)
    a[3:6, 0:3] = -np.diag(k1)
    a[3:6, 3:6] = -np.diag(k2)
    return a


# --- eqs (12)-(13), (24)-(25): P from the Lyapunov equation


@relaxed
@given(gain3, gain3, gain6)
@example((1.0, 1.0, 1.0), (1.0, 1.0, 1.0), (1.0,) * 6)
def test_lyapunov_p_solves_its_equation_and_is_positive_definite(k1, k2, q):
    p = lyapunov_p(np.array(k1), np.array(k2), np.array(q))
    a = _a_matrix(k1, k2)
    residual = a.T @ p + p @ a + np.diag(q)
    assert np.max(np.abs(residual)) <= 1e-9 * (1.0 + np.max(np.abs(p)) * np.max(np.abs(a)))
    assert np.array_equal(p, p.T)
    assert np.min(np.linalg.eigvalsh(p)) > 0.0


def test_with_k_and_q_identity_s_is_half_e_plus_e_dot():
    # Per axis A = [[0, 1], [-1, -1]], Q = I gives P = [[1.5, 0.5], [0.5, 1.0]]; B^T P = [0.5, 1.0].
    unit_gains = {"k1": [1.0] * 3, "k2": [1.0] * 3, "q": [1.0] * 6}
    cfg = controller_config_from_dict({"position": unit_gains, "attitude": unit_gains})
    expected = np.hstack([0.5 * np.eye(3), 1.0 * np.eye(3)])
    np.testing.assert_allclose(cfg.attitude.btp(), expected, rtol=0, atol=1e-12)
    btp = cfg.position.btp()
    expected = np.hstack([0.5 * np.eye(3), 1.0 * np.eye(3)])
    np.testing.assert_allclose(btp, expected, rtol=0, atol=1e-12)
    p = lyapunov_p(np.ones(3), np.ones(3), np.ones(6))
    np.testing.assert_allclose(p[0:3, 0:3], 1.5 * np.eye(3), atol=1e-12)


# --- eq (14)/(26): switching term with boundary layer


@relaxed
@given(
    direction,
    st.floats(min_value=1e-3, max_value=10.0),
    # k_hat and alpha 0 or >= 1e-100, so that their product (the scale below) is 0 or a normal float: hypothesis
    # found alpha = 2.2e-309, k_hat = 7e-7, where the subnormal scale (1.6e-315) keeps too few digits for a
    # relative bound (a 3.8e-321 difference, one subnormal step, against a 1.1e-321 bound)
    st.one_of(st.just(0.0), st.floats(min_value=1e-100, max_value=100.0)),
    st.one_of(st.just(0.0), st.floats(min_value=1e-100, max_value=10.0)),
    st.floats(min_value=1e-12, max_value=1e-6),
)
def test_switching_term_is_continuous_at_the_boundary_layer(d, omega, k_hat, alpha, eps):
    inside = switching_term(d * omega * (1.0 - eps), k_hat, alpha, omega)
    outside = switching_term(d * omega * (1.0 + eps), k_hat, alpha, omega)
    at = switching_term(d * omega, k_hat, alpha, omega)
    scale = alpha * k_hat
    # The inside branch gives alpha k (1 - eps) d, the outside branch alpha k d: a jump would be O(scale).
    assert np.max(np.abs(outside - inside)) <= 2.0 * eps * scale + 1e-15 * scale
    np.testing.assert_allclose(at, scale * d, rtol=0, atol=1e-14 * (1.0 + scale))


@relaxed
@given(
    st.tuples(unit, unit, unit).map(lambda v: 10.0 * np.array(v)),
    st.floats(min_value=1e-3, max_value=10.0),
    st.floats(min_value=0.0, max_value=100.0),
    # 0 or >= 1e-100: below that |du|^2 is subnormal and np.linalg.norm itself loses digits (hypothesis
    # found alpha = 9e-161, where norm() returned 1.00005 x the exact value)
    st.one_of(st.just(0.0), st.floats(min_value=1e-100, max_value=10.0)),
)
def test_switching_term_is_saturated_and_parallel_to_s(s, omega, k_hat, alpha):
    du = switching_term(s, k_hat, alpha, omega)
    ns = np.linalg.norm(s)
    assert np.linalg.norm(du) <= alpha * k_hat * (1.0 + 1e-12)
    expected = alpha * k_hat * s / (ns if ns >= omega else omega)
    np.testing.assert_allclose(du, expected, rtol=1e-12, atol=0)


# --- eq (15)/(27): adaptive gain


@relaxed
@given(
    st.floats(min_value=-1.0, max_value=1.0).map(lambda f: 0.01 * (1.0 + f) / 2.0),  # k_hat in [0, gamma]
    st.tuples(unit, unit, unit).map(np.array),
    st.tuples(unit, unit, unit).map(np.array),
)
def test_gamma_floor_raises_k_hat_by_gamma_dt_whatever_s(k_hat, s, s_prev):
    gamma = 0.01
    assert adapt_gain(k_hat, s, s_prev, gamma, 1.0, DT) == pytest.approx(k_hat + gamma * DT, rel=1e-15)


def test_gain_grows_by_norm_s_when_s_moves_away_from_zero():
    s_prev = np.array([0.1, 0.0, 0.0])
    s = np.array([0.2, 0.0, 0.0])  # s.(s - s_prev) > 0
    assert adapt_gain(1.0, s, s_prev, 0.01, 1.0, DT) == pytest.approx(1.0 + 0.2 * DT, rel=1e-15)


def test_gain_grows_when_s_is_constant():
    s = np.array([0.0, 0.3, -0.4])  # s.(s - s_prev) = 0 counts as ">= 0"
    assert adapt_gain(1.0, s, s.copy(), 0.01, 1.0, DT) == pytest.approx(1.0 + 0.5 * DT, rel=1e-15)


def test_gain_shrinks_by_norm_s_when_s_approaches_zero():
    s_prev = np.array([0.0, 0.0, -0.5])
    s = np.array([0.0, 0.0, -0.4])  # s.(s - s_prev) < 0
    assert adapt_gain(1.0, s, s_prev, 0.01, 1.0, DT) == pytest.approx(1.0 - 0.4 * DT, rel=1e-15)


@relaxed
@given(
    st.floats(min_value=0.0, max_value=3.0),
    st.tuples(unit, unit, unit).map(np.array),
    st.tuples(unit, unit, unit).map(np.array),
    st.floats(min_value=0.05, max_value=2.0),
)
def test_projection_bound_keeps_k_hat_at_most_k_max_and_changes_nothing_below_it(k_hat, s, s_prev, k_max):
    free = adapt_gain(k_hat, s, s_prev, 0.01, 5.0, 10 * DT)  # no bound: the paper's law (15)
    bounded = adapt_gain(k_hat, s, s_prev, 0.01, 5.0, 10 * DT, -1.0, k_max)
    assert bounded == (free if free <= k_max else k_max)  # exactly: below the bound the law is untouched
    assert adapt_gain(k_hat, s, s_prev, 0.01, 5.0, 10 * DT, -1.0, math.inf) == free


def test_given_a_persistent_error_when_the_controller_runs_long_then_k_hat_p_stops_at_k_hat_max():
    # given the headline set (k_hat_max = 1.0) and a vehicle held 1 m off its reference, s moving a little
    cfg = load_controller_config(CONFIG_DIR / "controllers" / "robust.toml")
    assert cfg.position.k_hat_max == 1.0
    free = replace(cfg, position=replace(cfg.position, k_hat_max=math.inf))  # the law without the bound
    ref = Reference(np.array([0.0, 0.0, 1.0]), np.zeros(3), np.zeros(3), 0.0)
    peaks = []
    for c in (cfg, free):
        ctrl = Controller.from_config(c, PAPER, 0.004)
        x = hover_state(np.array([1.0, 0.0, 1.0]))
        peak = 0.0
        for k in range(20000):  # 80 s at 250 Hz
            ctrl.position(k * 0.004, x, ref)
            x[0] += 1e-6 if k % 2 else -1e-6  # both branches of (15) fire
            peak = max(peak, ctrl.gains[0])
        peaks.append((peak, ctrl.gains[0]))
    (peak, last), (peak_free, _) = peaks
    assert peak_free > 1.2  # the drift the bound is for
    assert peak == 1.0 and last > 0.99  # then: reached, never passed, held there


def test_adapt_rate_scales_only_the_plus_minus_norm_s_branches():
    s_prev = np.array([0.1, 0.0, 0.0])
    s = np.array([0.2, 0.0, 0.0])
    assert adapt_gain(1.0, s, s_prev, 0.01, 5.0, DT) == pytest.approx(1.0 + 5.0 * 0.2 * DT, rel=1e-15)
    assert adapt_gain(0.005, s, s_prev, 0.01, 5.0, DT) == pytest.approx(0.005 + 0.01 * DT, rel=1e-15)


def test_rate_down_scales_only_the_minus_norm_s_branch():
    s_prev = np.array([0.2, 0.0, 0.0])
    s = np.array([0.1, 0.0, 0.0])  # approaching zero
    assert adapt_gain(1.0, s, s_prev, 0.01, 5.0, DT, 0.5) == pytest.approx(1.0 - 0.5 * 0.1 * DT, rel=1e-15)
    assert adapt_gain(1.0, s_prev, s, 0.01, 5.0, DT, 0.5) == pytest.approx(1.0 + 5.0 * 0.2 * DT, rel=1e-15)


# --- eq (18): desired attitude


def _is_rotation(r):
    return np.allclose(r.T @ r, np.eye(3), atol=1e-12) and abs(np.linalg.det(r) - 1.0) < 1e-12


def test_desired_attitude_aligns_z_with_tau_p_and_x_with_yaw():
    cs = np.zeros(CS_DIM)
    tau = np.array([1.0, -2.0, 15.0])
    yaw = 0.6
    rd = desired_attitude(cs, tau, yaw)
    assert _is_rotation(rd)
    np.testing.assert_allclose(rd[:, 2], tau / np.linalg.norm(tau), atol=1e-15)
    # x_B lies in the plane normal to y_A = (-sin psi, cos psi, 0): its heading is psi_d.
    y_a = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    assert abs(rd[:, 0] @ y_a) < 1e-15
    assert math.atan2(rd[1, 0], rd[0, 0]) == pytest.approx(yaw, abs=1e-12)


def test_desired_attitude_keeps_previous_z_b_when_tau_p_is_zero():
    cs = np.zeros(CS_DIM)
    tau = np.array([3.0, 1.0, 12.0])
    before = desired_attitude(cs, tau, 0.2)
    for bad in (np.zeros(3), np.full(3, math.nan)):
        after = desired_attitude(cs, bad, 0.2)
        assert np.array_equal(after[:, 2], before[:, 2])
        assert _is_rotation(after)
    # A new valid tau_p replaces the remembered z_B.
    again = desired_attitude(cs, np.array([0.0, 0.0, 1.0]), 0.2)
    np.testing.assert_allclose(again[:, 2], [0.0, 0.0, 1.0], atol=1e-15)


def test_zero_tau_p_gives_the_torque_of_the_previous_desired_attitude():
    # Through the API: with tau_p = 0 the attitude loop steers to the last valid z_B (nominal, so no
    # adaptive state changes between the calls).
    x = hover_state((0.0, 0.0, 1.0))
    x[6:10] = matrix_to_quat(euler_zyx_to_matrix(0.05, -0.02, 0.1))
    outer = OuterCommand(np.array([2.0, -1.0, 11.0]), 0.0)
    a = Controller(controller_config_from_dict({"kind": "nominal"}), PAPER, DT)
    a.attitude(0.0, x, outer)
    a.attitude(0.0, x, OuterCommand(np.zeros(3), 0.0))
    b = Controller(controller_config_from_dict({"kind": "nominal"}), PAPER, DT)
    b.attitude(0.0, x, outer)
    np.testing.assert_allclose(a.torque_n_m, b.torque_n_m, rtol=1e-14, atol=0)
    assert np.linalg.norm(a.torque_n_m) > 1e-4  # the vehicle is off the desired attitude
    assert a.thrust_n == 0.0


# --- the controller through the API (all three kinds)


def _controllers():
    return {k: Controller(controller_config_from_dict({"kind": k}), PAPER, DT) for k in KINDS}


CONTROLLERS = _controllers()

any_finite = st.floats(allow_nan=False, allow_infinity=False)
moderate = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False)
# Finite values from every scale: ordinary flight values and extremes up to the float range.
value = st.one_of(moderate, any_finite)
vec3 = st.tuples(value, value, value).map(lambda t: np.array(t, np.float64))
state = st.tuples(*([value] * 13)).map(lambda t: np.array(t, np.float64))


@relaxed
@given(state, vec3, vec3, vec3, value, st.booleans())
@example(np.zeros(13), np.zeros(3), np.zeros(3), np.zeros(3), 0.0, True)  # zero quaternion, tau_p = m g e3
@example(hover_state((0.0, 0.0, 0.0)), np.zeros(3), np.zeros(3), np.array([0.0, 0.0, -9.81]), 0.0, False)
@example(np.full(13, 1e308), np.full(3, -1e308), np.full(3, 1e308), np.full(3, -1e308), 1e308, True)
def test_controller_never_returns_nan_or_inf_for_finite_input(x, p_d, v_d, a_d, yaw, unit_quat):
    if unit_quat and np.any(x[6:10] != 0.0):
        x = x.copy()
        x[6:10] /= np.max(np.abs(x[6:10]))  # rescale first so the norm cannot overflow
        x[6:10] /= np.linalg.norm(x[6:10])
    ref = Reference(p_d, v_d, a_d, yaw)
    for kind, ctrl in CONTROLLERS.items():
        ctrl.reset()
        for k in range(3):  # a few steps, so the adaptive state is exercised too
            rotor = ctrl.step(k * DT, x, ref)
            assert np.all(np.isfinite(rotor)), (kind, rotor)
            assert np.all(rotor >= PAPER.rotor_speed_min_rad_s) and np.all(rotor <= PAPER.rotor_speed_max_rad_s)
            outer = ctrl.position(k * DT, x, ref)
            rotor = ctrl.attitude(k * DT, x, outer)
            assert np.all(np.isfinite(rotor)), (kind, rotor)


@pytest.mark.parametrize("kind", KINDS)
def test_nan_state_gives_minimum_rotor_speed(kind):
    floor = replace(PAPER, rotor_speed_min_rad_s=50.0)
    ctrl = Controller(controller_config_from_dict({"kind": kind}), floor, DT)
    ref = Reference.hold((0.0, 0.0, 1.0))
    rotor = ctrl.step(0.0, np.full(13, math.nan), ref)
    assert np.array_equal(rotor, np.full(4, 50.0))


@pytest.mark.parametrize("kind", KINDS)
def test_after_nan_state_controller_recovers_on_finite_state(kind):
    ctrl = Controller(controller_config_from_dict({"kind": kind}), PAPER, DT)
    ref = Reference.hold((0.0, 0.0, 1.0))
    x = hover_state((0.1, 0.0, 0.9))
    ctrl.step(0.0, x, ref)
    assert np.all(np.isfinite(ctrl.step(DT, np.full(13, math.nan), ref)))
    rotor = ctrl.step(2 * DT, x, ref)
    assert np.all(np.isfinite(rotor)) and np.all(rotor > 0.0)
    assert all(math.isfinite(g) for g in ctrl.gains)


@pytest.mark.parametrize("kind", KINDS)
def test_at_hover_on_reference_with_true_mass_thrust_is_m_g(kind):
    cfg = controller_config_from_dict({"kind": kind, "m_hat_kg": PAPER.mass_kg})
    ctrl = Controller(cfg, PAPER, DT)
    p = (1.0, -1.0, 2.0)
    rotor = ctrl.step(0.0, hover_state(p), Reference.hold(p))
    assert ctrl.thrust_n == pytest.approx(PAPER.mass_kg * PAPER.gravity_m_s2, rel=1e-15)
    np.testing.assert_allclose(ctrl.torque_n_m, 0.0, atol=1e-15)
    np.testing.assert_allclose(rotor, PAPER.hover_rotor_speed_rad_s, rtol=1e-12)


def test_nominal_position_loop_is_eqs_5_and_7():
    cfg = controller_config_from_dict({"kind": "nominal", "position": {"k1": [1.0, 2.0, 3.0], "k2": [4.0, 5.0, 6.0]}})
    ctrl = Controller(cfg, PAPER, DT)
    x = hover_state((0.0, 0.0, 0.0))
    x[3:6] = (0.1, 0.2, 0.3)
    ref = Reference(np.array([1.0, 1.0, 1.0]), np.zeros(3), np.array([0.5, 0.0, -0.5]), 0.0)
    tau = ctrl.position(0.0, x, ref).thrust_enu_n
    e1, e1d = np.ones(3), -x[3:6]
    expected = cfg.m_hat_kg * (ref.a_enu + np.array([1.0, 2.0, 3.0]) * e1 + np.array([4.0, 5.0, 6.0]) * e1d)
    expected[2] += cfg.m_hat_kg * PAPER.gravity_m_s2
    np.testing.assert_allclose(tau, expected, rtol=1e-15)


@pytest.mark.parametrize("kind", KINDS)
def test_attitude_loop_torque_restores_a_rolled_vehicle(kind):
    ctrl = Controller(controller_config_from_dict({"kind": kind}), PAPER, DT)
    x = hover_state((0.0, 0.0, 1.0))
    x[6:10] = matrix_to_quat(euler_zyx_to_matrix(0.1, 0.0, 0.0))  # rolled +0.1 rad, desired level
    ctrl.attitude(0.0, x, OuterCommand(np.array([0.0, 0.0, 10.0]), 0.0))
    tau = ctrl.torque_n_m
    assert tau[0] < 0.0
    assert abs(tau[1]) < 1e-3 * abs(tau[0]) and abs(tau[2]) < 1e-3 * abs(tau[0])


def test_adaptive_gain_grows_while_the_error_grows():
    ctrl = Controller(controller_config_from_dict({"kind": "adaptive"}), PAPER, DT)
    ref = Reference.hold((0.0, 0.0, 1.0))
    k0 = None
    for k in range(100):
        x = hover_state((0.0, 0.0, 1.0 - 0.01 * k))  # drifting away from the reference
        ctrl.step(k * DT, x, ref)
        if k == 1:
            k0 = ctrl.gains[0]
    assert ctrl.gains[0] > k0
