"""The full split's predictor (control/motor_predictor.py): its prediction is the plant's future state, it
keeps the delay-on-all-loops flight bounded where the outer-loop controllers diverge, and it is configured
strictly."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from qdelay_sitl.config.paths import config_file
from qdelay_sitl.config.scenarios import CONFIG_DIR, load_scenario, load_vehicle
from qdelay_sitl.control.layout import CS_DIM
from qdelay_sitl.control.motor_predictor import motor_echo, motor_horizon, motor_in_flight, predict_state, push_motor
from qdelay_sitl.control.params import controller_config_from_dict, controller_row, load_controller_config
from qdelay_sitl.model.dynamics import Disturbance, hover_state, plant_params, plant_step
from qdelay_sitl.sim.runner import RunSpec, run_batch
from qdelay_sitl.strict import ConfigError

PAPER = load_vehicle(CONFIG_DIR / "vehicles" / "paper.toml", 0.0)


def _row(dt: float, mp: dict, **top) -> np.ndarray:
    return controller_row(controller_config_from_dict({"motor_predictor": mp, **top}), PAPER, dt)


@settings(deadline=None, max_examples=25)
@given(d=st.integers(min_value=1, max_value=200), seed=st.integers(min_value=0, max_value=2**31))
def test_given_the_plants_own_model_then_the_prediction_over_the_commands_in_flight_is_its_future_state(d, seed):
    # The true plant (RK4 at 1 kHz, no disturbance) flown with random rotor speeds around hover; the
    # controller's model is the plant's (m, J, rigid-body C). After the commands of steps 0..d-1 were sent and
    # none has landed... the state d steps on is predicted from the state now and the d commands in flight.
    dt = 0.001
    cp = _row(dt, {"kind": "fixed_horizon", "horizon_s": 0.2, "max_delay_s": 1.0}, m_hat_kg=PAPER.mass_kg,
              j_hat_kg_m2=list(PAPER.inertia_kg_m2), c_hat="rigid_body")
    rng = np.random.default_rng(seed)
    cs = np.zeros(CS_DIM)
    pp = plant_params([PAPER], [Disturbance()])
    x = hover_state((0.0, 0.0, 5.0), 0.3)
    x[3:6] = rng.normal(0.0, 1.0, 3)
    x[10:13] = rng.normal(0.0, 0.3, 3)
    hover = PAPER.hover_rotor_speed_rad_s
    cmds = hover + rng.normal(0.0, 15.0, (d, 4))
    for c in cmds:
        push_motor(cp, cs, c)
    xp = predict_state(cp, cs, x, PAPER.mass_kg, d, d)
    rotor = cmds[0].copy()
    for c in cmds:
        plant_step(x, rotor, c, 0.0, dt, pp, 0)
    np.testing.assert_allclose(xp[0:3], x[0:3], atol=2e-4)
    np.testing.assert_allclose(xp[3:6], x[3:6], atol=2e-3)
    np.testing.assert_allclose(xp[6:10] * np.sign(xp[6] * x[6]), x[6:10], atol=2e-4)
    np.testing.assert_allclose(xp[10:13], x[10:13], atol=2e-3)


def test_given_an_echo_then_the_horizon_follows_it_and_a_fixed_horizon_ignores_it():
    meas = _row(0.001, {"kind": "measured", "max_delay_s": 0.8, "echo_filter_s": 0.0})
    fixed = _row(0.001, {"kind": "fixed_horizon", "horizon_s": 0.3, "max_delay_s": 0.8})
    cs = np.zeros(CS_DIM)
    assert motor_horizon(meas, cs) == 0  # no echo: idle
    assert motor_horizon(fixed, cs) == 300 and motor_in_flight(fixed, cs) == 300
    motor_echo(cs, 0.2, meas)
    assert motor_horizon(meas, cs) == 200 and motor_in_flight(meas, cs) == 200
    motor_echo(cs, 5.0, meas)  # clipped to the bound
    assert motor_in_flight(meas, cs) == 800
    assert motor_horizon(fixed, cs) == 300


def _fly(controller: str, row: str, duration_s: float = 20.0):
    s = load_scenario(row, overrides={"duration_s": duration_s})
    cfg = load_controller_config(config_file(f"controllers/{controller}.toml"))
    return dataclasses.replace(s, controller=cfg)


def test_given_the_delay_on_all_loops_then_the_full_split_predictor_stays_bounded_where_the_outer_loop_one_diverges():
    # 0.2 s on the motor commands (eq 2 as written), exact model (Table 2): the outer split's headline and its
    # measured variant diverge (their predictor acts on tau_p only); the full-split variants stay bounded,
    # the measured one below the paper's RMSE.
    specs = [RunSpec(_fly(c, "table2/0.2"), "adaptive", "all")
             for c in ("unknown_delay", "measured", "measured_full")]
    r_unknown, r_measured, r_full = run_batch(specs)
    assert r_unknown.diverged and r_measured.diverged
    assert not r_full.diverged
    assert all(a < b for a, b in zip(r_full.rmse_m, r_full.paper_rmse_m, strict=True))


def test_given_the_payload_and_a_large_delay_on_all_loops_then_the_measured_full_split_variant_stays_bounded():
    # Table 3's 0.4 s row: m = 1.9 kg against m_hat = 1 kg, J 2.35x J_hat, the paper's disturbance.
    r = run_batch([RunSpec(_fly("measured_full", "table3/0.4", 30.0), "adaptive", "all")])[0]
    assert not r.diverged
    assert max(r.rmse_m) < 0.5


def test_given_the_motor_predictor_table_then_bad_keys_and_horizons_beyond_the_bound_are_refused():
    with pytest.raises(ConfigError, match="motor_predictor"):
        controller_config_from_dict({"motor_predictor": {"kind": "sometimes"}})
    with pytest.raises(ConfigError, match="horizon_s"):
        controller_config_from_dict({"h_max_s": 0.5, "motor_predictor": {"kind": "fixed_horizon", "horizon_s": 0.6}})
    with pytest.raises(ConfigError, match="nonsense"):
        controller_config_from_dict({"motor_predictor": {"nonsense": 1}})
    told = {n: load_controller_config(config_file(f"controllers/{n}.toml")) for n in ("measured_full",
                                                                                        "unknown_delay_full")}
    assert told["measured_full"].delay_info == "measured"
    assert told["unknown_delay_full"].delay_info == "bound"
    assert told["measured_full"].with_kind("lee").delay_info == "none"


def test_given_reproduce_then_the_full_split_variants_fly_the_delay_on_all_loops_and_say_what_they_were_told():
    from qdelay_sitl.tools.experiments import VARIANTS, variant_info

    info = variant_info(VARIANTS)
    assert info["measured_full/all"]["delay_on"] == "all" and info["unknown_delay_full/all"]["delay_on"] == "all"
    assert info["measured_full/all"]["delay_info"] == "measured"
    assert info["unknown_delay_full/all"]["delay_info"] == "bound"
    assert info["unknown_delay_full/all"]["delay_info_by_controller"]["nominal"] == "none"
    assert VARIANTS[0].label == "unknown_delay/position"  # the paper comparison stays the outer split's headline


def test_given_the_gateway_core_and_the_plant_core_in_lockstep_then_the_full_split_predictor_flies_as_in_process():
    # The process side of the full split: the plant's core echoes the age of the motor command in force with
    # every state (as plant/publishing.py puts it on the wire), the gateway's core feeds it to the controller
    # and asks the reference at t + its horizon; the flight equals the in-process runner's bit for bit.
    from gateway.core import GatewayCore, ScenarioReference
    from plant.core import PlantCore
    from qdelay_sitl.config.scenarios import controller_airframe
    from qdelay_sitl.control.api import Controller

    s = _fly("measured_full", "table3/variable", 3.0)
    plant = PlantCore(s, "full")
    gw = GatewayCore(lambda: Controller.from_config(s.controller, controller_airframe(s), s.control_dt_s),
                     ScenarioReference(s), "full", control_dt_s=s.control_dt_s)
    while not plant.complete:
        k = plant.k
        echo = plant.line.stats.last_delay_s
        cmd = gw.on_state(k, k * s.control_dt_s, plant.state_for_step(),
                          delay_echo_s=echo if np.isfinite(echo) and echo >= 0.0 else -1.0)
        plant.push_command(k, cmd.values)
        plant.step_lockstep()
    ref = run_batch([RunSpec(s, "adaptive", "all")])[0]
    p = np.asarray(plant.log.as_arrays()["p_enu_m"])
    assert p.shape == ref.p_enu_m.shape
    assert np.max(np.abs(p - ref.p_enu_m)) == 0.0


def test_the_attitude_integral_is_off_unless_configured_and_its_integral_is_clipped():
    # Extension (unknown_delay_full): u_q += k_iq int e_1q dt in eq (21); every other file writes k_iq = 0, so
    # the paper's law runs unchanged there. The integral is clipped per axis at attitude_integral_max.
    from qdelay_sitl.control.laws import attitude_integral
    from qdelay_sitl.control.layout import CP_KI_Q, CP_KI_QMAX, CS_IQ
    off = _row(0.001, {"kind": "fixed_horizon", "horizon_s": 0.4, "max_delay_s": 0.8})
    assert off[CP_KI_Q] == 0.0
    for name in ("measured_full", "unknown_delay", "robust", "paper"):
        cfg = load_controller_config(config_file(f"controllers/{name}.toml"))
        assert controller_row(cfg, PAPER, 0.001)[CP_KI_Q] == 0.0, name
    cp = _row(0.01, {"kind": "fixed_horizon", "horizon_s": 0.4, "max_delay_s": 0.8, "attitude_integral": 2.0,
                     "attitude_integral_max": 0.05})
    assert (cp[CP_KI_Q], cp[CP_KI_QMAX]) == (2.0, 0.05)
    cs = np.zeros(CS_DIM)
    u = np.zeros(3)
    attitude_integral(cp, cs, np.array([1.0, -1.0, 0.5]), u)
    np.testing.assert_allclose(cs[CS_IQ : CS_IQ + 3], [0.01, -0.01, 0.005])
    np.testing.assert_allclose(u, [0.02, -0.02, 0.01])
    for _ in range(20):
        attitude_integral(cp, cs, np.array([1.0, -1.0, 0.5]), np.zeros(3))
    np.testing.assert_allclose(cs[CS_IQ : CS_IQ + 3], [0.05, -0.05, 0.05])
