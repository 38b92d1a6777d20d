"""The thrust-to-acceleration mass estimate (extension of eq 5, ``laws.mass_estimate``): bounded by its
projection whatever it is fed, silent when the model is exact, and the paper's law exactly when off."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from qdelay_sitl.config.scenarios import CONFIG_DIR, load_scenario, load_vehicle
from qdelay_sitl.control.laws import mass_estimate, position_loop
from qdelay_sitl.control.layout import CS_DIM, CS_MEST, CS_TPREV
from qdelay_sitl.control.params import controller_config_from_dict, controller_row
from qdelay_sitl.sim.runner import RunSpec, run_batch

PAPER = load_vehicle(CONFIG_DIR / "vehicles" / "paper.toml", 0.0)
DT = 0.001
G = 9.81
EST = {"kind": "thrust_ratio", "filter_s": 0.2, "mass_min_kg": 0.6, "mass_max_kg": 3.0, "apply_filter_s": 0.5}


def _row(estimator: dict | None, **top) -> np.ndarray:
    data = dict(top)
    if estimator is not None:
        data["estimator"] = estimator
    return controller_row(controller_config_from_dict(data), PAPER, DT)


finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)


@settings(deadline=None, max_examples=60)
@given(st.lists(st.tuples(finite, finite, finite, finite, finite, finite), min_size=1, max_size=60))
def test_given_any_velocities_and_commands_when_estimating_then_the_estimate_stays_in_its_projection_bounds(seq):
    cp = _row(EST)
    cs = np.zeros(CS_DIM)
    for vx, vy, vz, fx, fy, fz in seq:
        m = mass_estimate(cp, cs, np.array([vx, vy, vz]), 1.0, G)
        cs[CS_TPREV : CS_TPREV + 3] = (fx, fy, fz)  # the command "sent" (CS_TPREV), as position_loop stores it
        assert EST["mass_min_kg"] <= m <= EST["mass_max_kg"]
        assert math.isfinite(cs[CS_MEST])


def test_given_a_nan_velocity_then_the_estimate_holds_its_last_value():
    cp = _row(EST)
    cs = np.zeros(CS_DIM)
    for _ in range(100):
        before = mass_estimate(cp, cs, np.array([0.0, 0.0, -1.0]) * 0.0, 1.0, G)
    assert mass_estimate(cp, cs, np.array([np.nan, 0.0, 0.0]), 1.0, G) == before


def test_given_a_vehicle_heavier_than_m_hat_falling_under_the_trim_then_the_estimate_finds_its_mass():
    # The plant holds the trim m_hat g; a 1.9 kg vehicle then accelerates at g (1/1.9 - 1): the ratio of the
    # filtered signals is the true mass, whatever m_hat was.
    cp = _row({**EST, "apply_filter_s": 0.0})
    cs = np.zeros(CS_DIM)
    v = np.zeros(3)
    for _ in range(3000):
        m = mass_estimate(cp, cs, v, 1.0, G)
        cs[CS_TPREV : CS_TPREV + 3] = (0.0, 0.0, 1.0 * G)
        v = v + DT * np.array([0.0, 0.0, 1.0 * G / 1.9 - G])
    assert m == pytest.approx(1.9, rel=1e-3)


@settings(deadline=None, max_examples=40)
@given(st.tuples(finite, finite, finite).map(np.array), st.tuples(finite, finite, finite).map(np.array),
       st.floats(min_value=0.3, max_value=3.0))
def test_given_the_estimator_off_then_the_position_loop_is_the_papers_law_exactly(p, v, m_hat):
    # eq (5) with m_hat, eq (7), eq (13)-(14) by hand; with estimator off the kernel must agree bit for bit
    # with the same row built without an [estimator] table, and to rounding with the hand computation.
    gains = {"k1": [1.0] * 3, "k2": [1.0] * 3, "q": [1.0] * 6, "alpha": 2.0, "omega": 0.3, "k_hat0": 1.0}
    cp_off = _row({"kind": "off", "filter_s": 0.7}, m_hat_kg=m_hat, position=gains)
    cp_none = _row(None, m_hat_kg=m_hat, position=gains)
    x = np.zeros(13)
    x[0:3], x[3:6], x[6] = p, v, 1.0
    p_d, v_d, a_d = np.array([1.0, -1.0, 2.0]), np.array([0.5, 0.0, 0.1]), np.array([0.0, 0.2, -0.3])
    t_off = position_loop(cp_off, np.zeros(CS_DIM), x, p_d, v_d, a_d)
    t_none = position_loop(cp_none, np.zeros(CS_DIM), x, p_d, v_d, a_d)
    assert np.array_equal(t_off, t_none)
    e, ed = p_d - p, v_d - v
    s = 0.5 * e + 1.0 * ed  # B^T P e for K = Q = I
    ns = np.linalg.norm(s)
    du = 2.0 * 1.0 * s / max(ns, 0.3)
    expected = m_hat * (a_d + e + ed + du) + np.array([0.0, 0.0, m_hat * G])
    assert np.allclose(t_off, expected, rtol=1e-9, atol=1e-9 * (1.0 + np.max(np.abs(expected))))


def test_given_the_exact_model_and_no_disturbance_then_the_estimate_stays_at_the_model():
    # Table 2's reading: m_hat = m. The estimate has nothing to remove. Without delay it stays within 1 % of
    # m over the run on the Section 4 trajectory (the headline set flies the estimator); with 0.4 s of delay
    # the command it compares the acceleration with is 0.4 s too new, which biases it while the start-up
    # manoeuvre changes the thrust (documented in laws.mass_estimate): within 5 %, and within 1 % once the
    # vehicle has settled on the trajectory (t >= 10 s).
    # (the measured-delay set robust.toml, whose regressor is the command in force by the echo; the paper rows'
    # default, unknown_delay.toml, delays its regressor by a fixed h_max / 2 instead)
    specs = [RunSpec(load_scenario(n, overrides={"duration_s": 20.0, "controller": "robust"}), "adaptive")
             for n in ("table2/0", "table2/0.4")]
    r0, r4 = run_batch(specs)
    for r in (r0, r4):
        assert not r.diverged
    dev0 = np.abs(r0.m_hat_est_kg / 1.2 - 1.0)
    dev4 = np.abs(r4.m_hat_est_kg / 1.2 - 1.0)
    assert np.max(dev0) < 0.01, np.max(dev0)
    assert np.max(dev4) < 0.05, np.max(dev4)
    assert np.max(dev4[r4.t_s >= 10.0]) < 0.01, np.max(dev4[r4.t_s >= 10.0])


def _fall_under_the_trim(cp: np.ndarray, m_true: float = 1.9, tol: float = 0.05) -> tuple[float, float]:
    """A vehicle of ``m_true`` kg falling under the trim m_hat g (m_hat = 1 kg) for 6 s: the seconds until the
    estimate stays within ``tol`` of the true mass, and the final estimate [kg]."""
    cs = np.zeros(CS_DIM)
    v = np.zeros(3)
    last_out = 0.0
    for k in range(6000):
        m = mass_estimate(cp, cs, v, 1.0, G)
        cs[CS_TPREV : CS_TPREV + 3] = (0.0, 0.0, 1.0 * G)
        v = v + DT * np.array([0.0, 0.0, 1.0 * G / m_true - G])
        if abs(m / m_true - 1.0) > tol:
            last_out = (k + 1) * DT
    return last_out, m


def test_given_a_growing_filter_then_the_unknown_weight_is_learnt_faster_and_the_same_mass_is_found():
    # unknown_delay.toml's choice: T from 0.15 s to 0.5 s over 3 s; the constant 0.5 s filter it replaced
    grow = _row({**EST, "filter_s": 0.5, "apply_filter_s": 0.0, "filter_start_s": 0.15, "filter_ramp_s": 3.0})
    const = _row({**EST, "filter_s": 0.5, "apply_filter_s": 0.0})
    (t_grow, m_grow), (t_const, _) = _fall_under_the_trim(grow), _fall_under_the_trim(const)
    assert t_grow < 0.6 * t_const, (t_grow, t_const)
    assert m_grow == pytest.approx(1.9, rel=1e-3)


@pytest.mark.parametrize("start", [0.0, 0.6])
def test_given_a_growing_filter_starting_outside_zero_to_filter_s_then_the_config_is_refused(start):
    from qdelay_sitl.strict import ConfigError

    with pytest.raises(ConfigError, match=r"estimator\.filter_start_s"):
        _row({**EST, "filter_s": 0.5, "filter_start_s": start, "filter_ramp_s": 3.0})
