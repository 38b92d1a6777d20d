"""The outer loop's delay-compensating predictor (control/predictor.py): exact on a double integrator,
idle (the law bit for bit) without an echo, bounded under a wrong delay measurement, and configured
strictly."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from qdelay_sitl.config.scenarios import CONFIG_DIR, load_scenario, load_vehicle
from qdelay_sitl.control.laws import position_loop
from qdelay_sitl.control.layout import CS_DIM, PRED_RING_LEN
from qdelay_sitl.control.params import controller_config_from_dict, controller_row
from qdelay_sitl.control.predictor import delay_echo, horizon_s, horizon_steps, predict, push
from qdelay_sitl.sim.runner import RunSpec, run_batch
from qdelay_sitl.strict import ConfigError

PAPER = load_vehicle(CONFIG_DIR / "vehicles" / "paper.toml", 0.0)
G = PAPER.gravity_m_s2
ON = {"kind": "double_integrator", "max_delay_s": 1.5}


def _row(dt: float, predictor: dict | None = ON, **top) -> np.ndarray:
    data = dict(top)
    if predictor is not None:
        data["predictor"] = predictor
    return controller_row(controller_config_from_dict(data), PAPER, dt)


@settings(deadline=None, max_examples=40)
@given(
    d=st.integers(min_value=0, max_value=80),
    n=st.integers(min_value=0, max_value=300),
    seed=st.integers(min_value=0, max_value=2**31),
)
def test_given_a_double_integrator_with_a_known_delay_then_the_prediction_is_its_future_state(d, n, seed):
    # Plant: p_dd = tau / m - g e3 with the command sent at step i in force during step i + d (ZOH), the
    # trim m_hat g e3 before the first one. After n commands were sent, the predictor's (p, v) from the
    # state at step n must be the plant's state at step n + d, whatever the commands were.
    dt, m = 0.01, 1.0
    cp = _row(dt, m_hat_kg=m)
    cs = np.zeros(CS_DIM)
    rng = np.random.default_rng(seed)
    taus = rng.normal(0.0, 5.0, (n + d, 3)) + np.array([0.0, 0.0, m * G])
    trim = np.array([0.0, 0.0, m * G])
    p, v = rng.normal(0.0, 1.0, 3), rng.normal(0.0, 1.0, 3)
    states = [(p.copy(), v.copy())]
    for j in range(n + d):  # step j: command j - d in force
        tau = taus[j - d] if j >= d else trim
        a = tau / m - np.array([0.0, 0.0, G])
        p = p + dt * v + 0.5 * dt * dt * a
        v = v + dt * a
        states.append((p.copy(), v.copy()))
    for i in range(n):
        push(cp, cs, taus[i])
    x = np.zeros(13)
    x[0:3], x[3:6] = states[n]
    x[6] = 1.0
    pv = predict(cp, cs, x, m, d)
    np.testing.assert_allclose(pv[0:3], states[n + d][0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(pv[3:6], states[n + d][1], rtol=0, atol=1e-9)


def test_given_no_echo_yet_or_the_predictor_off_then_the_horizon_is_zero_and_an_echo_sets_it():
    cs = np.zeros(CS_DIM)
    on, off = _row(0.004), _row(0.004, predictor=None)
    assert horizon_steps(on, cs) == 0
    delay_echo(cs, 0.2, on)
    assert horizon_steps(on, cs) == 50 and horizon_s(on, cs) == pytest.approx(0.2)
    assert horizon_steps(off, cs) == 0
    delay_echo(cs, float("nan"), on)  # ignored
    delay_echo(cs, -1.0, on)  # ignored
    assert horizon_steps(on, cs) == 50
    for _ in range(2000):  # later echoes are low-passed (0.2 s), then clipped to max_delay_s
        delay_echo(cs, 9.0, on)
    assert horizon_s(on, cs) == pytest.approx(1.5)


def test_given_the_predictor_on_without_an_echo_then_the_flight_is_the_law_without_it_bit_for_bit():
    # delay_on = "all": the runner feeds no echo, so the predictor never leaves idle (horizon 0).
    base = load_scenario("table3/0.2", overrides={"duration_s": 4.0})
    cfg = base.controller
    off = dataclasses.replace(cfg, predictor=dataclasses.replace(cfg.predictor, kind="off"))
    on = dataclasses.replace(cfg, predictor=dataclasses.replace(cfg.predictor, kind="double_integrator"))
    r_off, r_on = run_batch([RunSpec(dataclasses.replace(base, controller=c), "adaptive", "all") for c in (off, on)])
    assert np.array_equal(r_off.p_enu_m, r_on.p_enu_m, equal_nan=True)
    assert np.array_equal(r_off.k_hat_p, r_on.k_hat_p, equal_nan=True)
    assert np.array_equal(r_off.m_hat_est_kg, r_on.m_hat_est_kg, equal_nan=True)


def _point_mass_flight(delay_s: float, echo_s: float, t_end_s: float = 40.0) -> float:
    """Largest position error [m] after 20 s of a point mass (m = m_hat) flown by the headline's
    position loop with the predictor, commands delayed by ``delay_s``, the echo saying ``echo_s``."""
    from qdelay_sitl.config.scenarios import resolve_controller_config
    from qdelay_sitl.control.params import load_controller_config

    dt = 0.01
    cfg = load_controller_config(resolve_controller_config("robust"))
    cfg = dataclasses.replace(cfg, predictor=dataclasses.replace(cfg.predictor, kind="double_integrator"),
                              m_hat_kg=PAPER.mass_kg)
    cp = controller_row(cfg, PAPER, dt)
    cs = np.zeros(CS_DIM)
    d = int(round(delay_s / dt))
    x = np.zeros(13)
    x[6] = 1.0
    sent = []
    trim = np.array([0.0, 0.0, PAPER.mass_kg * G])
    worst = 0.0
    for k in range(int(t_end_s / dt)):
        delay_echo(cs, echo_s if k >= d else -1.0, cp)  # -1: no command has taken effect yet
        h = horizon_s(cp, cs)
        t_ref = k * dt + h
        p_d = np.array([np.cos(0.5 * t_ref), np.sin(0.5 * t_ref), 2.0])
        v_d = 0.5 * np.array([-np.sin(0.5 * t_ref), np.cos(0.5 * t_ref), 0.0])
        a_d = 0.25 * np.array([-np.cos(0.5 * t_ref), -np.sin(0.5 * t_ref), 0.0])
        sent.append(position_loop(cp, cs, x, p_d, v_d, a_d))
        tau = sent[k - d] if k >= d else trim
        a = tau / PAPER.mass_kg - np.array([0.0, 0.0, G])
        x[0:3] += dt * x[3:6] + 0.5 * dt * dt * a
        x[3:6] += dt * a
        if not np.all(np.isfinite(x)):
            return float("inf")
        if k * dt >= 20.0:
            t = (k + 1) * dt
            worst = max(worst, float(np.linalg.norm(x[0:3] - [np.cos(0.5 * t), np.sin(0.5 * t), 2.0])))
    return worst


@pytest.mark.parametrize(
    "delay_s, scale, bound_m",
    [(0.8, 1.0, 0.005), (0.8, 0.9, 0.05), (0.8, 1.1, 0.05), (0.4, 0.75, 0.05), (0.4, 1.25, 0.05)],
)
def test_given_a_wrongly_measured_delay_within_its_tolerance_then_the_flight_stays_bounded(delay_s, scale, bound_m):
    # The headline position loop on a point mass (m = m_hat). Exact echo: the prediction is exact. A wrong
    # echo leaves part of the delay in the loop: at 0.4 s the headline tolerates +/-25 %, at 0.8 s (the
    # paper's largest) +/-10 % (measured: 0.0004 m exact, 0.014 / 0.018 m at -10 / +10 %, 0.43 m at -15 %,
    # divergence at -25 % or +25 %; 0.007 / 0.012 m at 0.4 s -25 / +25 %).
    worst = _point_mass_flight(delay_s, delay_s * scale)
    assert worst < bound_m, worst


def test_given_a_bad_predictor_config_then_loading_fails_naming_the_key():
    with pytest.raises(ConfigError, match="kind"):
        controller_config_from_dict({"predictor": {"kind": "smith"}})
    with pytest.raises(ConfigError, match="max_delay_s"):
        controller_config_from_dict({"predictor": {"max_delay_s": 0.0}})
    with pytest.raises(ValueError, match="max_delay_s"):  # more than the ring holds at this period
        _row(0.001, predictor={"kind": "double_integrator", "max_delay_s": (PRED_RING_LEN + 10) * 0.001})


def test_given_the_gain_schedule_then_feedback_falls_with_the_measured_delay_and_is_one_without_it():
    from qdelay_sitl.control.predictor import gain_scale

    cp = _row(0.01, predictor={"kind": "double_integrator", "gain_delay_s": 0.6})
    assert gain_scale(cp, 0) == 1.0
    assert gain_scale(cp, 60) == pytest.approx(0.5)  # h = h0
    assert gain_scale(cp, 80) == pytest.approx(1.0 / (1.0 + (0.8 / 0.6) ** 2))
    assert gain_scale(_row(0.01), 80) == 1.0  # gain_delay_s = 0: no schedule
