"""Batched in-process runner: finite results, determinism, batch == solo, delay semantics of eq (2)
checked against an independent loop over the single-vehicle Controller and Plant, strict scenario files."""

import math

import numpy as np
import pytest

from qdelay_sitl.config.scenarios import SCENARIO_DIR, controller_airframe, load_scenario
from qdelay_sitl.control.api import Controller, OuterCommand, Reference
from qdelay_sitl.model.dynamics import Plant, hover_state
from qdelay_sitl.sim.runner import RunSpec, run_batch
from qdelay_sitl.strict import ConfigError
from qdelay_sitl.trajectories import TRAJECTORIES

BASE_TOML = (SCENARIO_DIR / "paper_base.toml").resolve()
SHORT = {"duration_s": 2.0}


def _write_scenario(tmp_path, body: str, name: str = "custom.toml"):
    # include paths are relative to the including file: an absolute path works from anywhere.
    path = tmp_path / name
    path.write_text(f'include = "{BASE_TOML.as_posix()}"\n{body}')
    return path


def _same_run(a, b) -> bool:
    arrays = ("t_s", "p_enu_m", "yaw_rad", "k_hat_p", "k_hat_q", "rotor_speed_rad_s", "delay_s")
    return all(np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True) for f in arrays) and (
        np.array_equal(a.rmse_m, b.rmse_m, equal_nan=True) and a.diverged == b.diverged
    )


def test_short_batch_of_table1_row0_gives_finite_bounded_results():
    s = load_scenario("table1/0", overrides=SHORT)
    results = run_batch([RunSpec(s, k) for k in ("adaptive", "nominal", "lee")])
    assert [r.controller for r in results] == ["adaptive", "nominal", "lee"]
    for r in results:
        assert r.scenario == "table1/0" and r.table == 1 and r.row == "0"
        assert r.t_s.shape == (200,) and r.p_enu_m.shape == (200, 3) and r.rotor_speed_rad_s.shape == (200, 4)
        assert np.all(np.isfinite(r.p_enu_m)) and np.all(np.isfinite(r.rotor_speed_rad_s))
        assert np.all(np.isfinite(r.rmse_m)) and not r.diverged
        assert max(r.rmse_m) < 1.0  # bounded tracking from the trajectory's start, not a blow-up
        assert r.paper_rmse_m == (0.0267, 0.0388, 0.0325)
    assert np.all(results[0].k_hat_p > 0.0)  # the adaptive law ran (eq 15 keeps k_hat above 0)
    assert np.all(results[1].k_hat_p == 0.0)  # nominal: no adaptation


def test_batch_of_two_identical_specs_gives_bit_identical_trajectories():
    s = load_scenario("table1/0.7", overrides=SHORT)
    a, b = run_batch([RunSpec(s, "adaptive"), RunSpec(s, "adaptive")])
    assert _same_run(a, b)


def test_batch_result_equals_running_the_spec_alone():
    specs = [
        RunSpec(load_scenario("table1/0", overrides=SHORT), "adaptive"),
        RunSpec(load_scenario("table1/0.7", overrides=SHORT), "lee"),
        RunSpec(load_scenario("table2/0.2", overrides=SHORT), "nominal", delay_on="all"),
    ]
    batch = run_batch(specs)
    for spec, in_batch in zip(specs, batch, strict=True):
        (alone,) = run_batch([spec])
        assert _same_run(in_batch, alone), spec.scenario.name
    # The runs really differ (the comparison above is not between copies of one run).
    assert not np.array_equal(batch[0].p_enu_m, batch[1].p_enu_m)


def _reference_loop(scenario, kind: str, delay_steps: int, delay_on: str) -> np.ndarray:
    """Independent closed loop on the process path (Controller + Plant) with a FIFO of ``delay_steps``.

    Returns the rotor command applied at each control step (what the plant received).
    """
    dt = scenario.control_dt_s
    k_steps = int(round(scenario.duration_s / dt))
    # sampled past the end too: the headline's predictor reads the reference at t + h (the runner's way)
    ref_p, ref_v, ref_a, ref_yaw = TRAJECTORIES[scenario.trajectory](np.arange(2 * k_steps + 1) * dt)
    cfg = scenario.controller.with_kind(kind)
    vn = controller_airframe(scenario)
    ctrl = Controller(cfg, vn, dt)
    x0 = hover_state(tuple(ref_p[0]), scenario.initial_yaw_rad)
    x0[3:6] = ref_v[0]
    plant = Plant(scenario.vehicle, None, x0, scenario.physics_dt_s)
    trim_n = cfg.m_hat_kg * vn.gravity_m_s2  # before anything arrives: hover thrust of the nominal model
    sent, applied = [], np.empty((k_steps, 4))
    for k in range(k_steps):
        ref = Reference(ref_p[k], ref_v[k], ref_a[k], float(ref_yaw[k]))
        if delay_on == "all":
            sent.append(ctrl.step(k * dt, plant.x, ref).copy())
            cmd = sent[k - delay_steps] if k >= delay_steps else np.full(4, math.sqrt(trim_n / (4 * vn.thrust_coeff)))
        else:
            # the plant's delay echo with each state, as over the wire: -1 until a command took effect
            ctrl.delay_echo(delay_steps * dt if k > delay_steps else -1.0)
            kr = k + int(round(ctrl.horizon_s / dt))
            ref_h = Reference(ref_p[kr], ref_v[kr], ref_a[kr], float(ref_yaw[kr]))
            sent.append(ctrl.position(k * dt, plant.x, ref_h))
            outer = sent[k - delay_steps] if k >= delay_steps else OuterCommand(np.array([0.0, 0.0, trim_n]), 0.0)
            cmd = ctrl.attitude(k * dt, plant.x, outer)
        applied[k] = cmd
        plant.step(cmd)
    return applied, sent


@pytest.mark.parametrize("delay_on", ["all", "position"])
def test_constant_delay_applies_the_command_computed_200_steps_earlier(tmp_path, delay_on):
    path = _write_scenario(
        tmp_path,
        f'duration_s = 0.6\ndelay_on = "{delay_on}"\n'
        '[delay]\nkind = "constant"\ndelay_s = 0.2\n'
        "[sim]\nlog_dt_s = 0.001\n",  # log every control step
    )
    s = load_scenario(str(path))
    assert s.delay_on == delay_on and s.control_dt_s == 0.001
    (r,) = run_batch([RunSpec(s, "adaptive")])
    applied, sent = _reference_loop(s, "adaptive", 200, delay_on)
    # The runner logs the rotor speeds the plant received at each step (no rotor lag in this vehicle).
    np.testing.assert_allclose(r.rotor_speed_rad_s, applied, rtol=1e-9, atol=1e-9)
    if delay_on == "all":
        # Given h = 0.2 s at 1 kHz, the command applied at step k is the one computed at step k - 200.
        np.testing.assert_allclose(r.rotor_speed_rad_s[200:], np.array(sent[:400]), rtol=1e-9, atol=1e-9)
        # and it is not the one computed at k - 199 or k - 201 (the test can tell an off-by-one).
        assert not np.allclose(r.rotor_speed_rad_s[200:], np.array(sent[1:401]), rtol=1e-6)
        assert not np.allclose(r.rotor_speed_rad_s[201:], np.array(sent[:399]), rtol=1e-6)
    # The logged delay is that of the applied command: none has arrived during the first 0.2 s.
    assert np.all(np.isnan(r.delay_s[:200]))
    np.testing.assert_allclose(r.delay_s[200:], 0.2, rtol=1e-12)


def test_zero_delay_applies_the_command_of_the_same_step(tmp_path):
    path = _write_scenario(tmp_path, 'duration_s = 0.3\ndelay_on = "all"\n[sim]\nlog_dt_s = 0.001\n')
    s = load_scenario(str(path))
    (r,) = run_batch([RunSpec(s, "nominal")])
    applied, sent = _reference_loop(s, "nominal", 0, "all")
    np.testing.assert_allclose(r.rotor_speed_rad_s, np.array(sent), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(r.delay_s, 0.0)


def test_custom_scenario_inherits_the_base_by_absolute_include(tmp_path):
    path = _write_scenario(tmp_path, "payload_kg = 0.3\n[sim]\ncontrol_dt_s = 0.002\n", name="light.toml")
    s = load_scenario(str(path))
    base = load_scenario(str(BASE_TOML))
    assert s.name == "light" and s.table == 0
    assert s.vehicle.mass_kg == pytest.approx(base.vehicle.mass_kg + 0.3)
    assert s.control_dt_s == 0.002 and s.physics_dt_s == base.physics_dt_s and s.substeps == 2
    assert s.duration_s == base.duration_s and s.trajectory == "paper"


def test_unknown_top_level_key_raises_config_error_naming_file_and_key(tmp_path):
    path = _write_scenario(tmp_path, "duraton_s = 2.0\n", name="typo.toml")
    with pytest.raises(ConfigError) as info:
        load_scenario(str(path))
    assert info.value.key == "duraton_s"
    assert str(path) in str(info.value) and "duraton_s" in str(info.value)


def test_unknown_nested_key_raises_config_error_naming_file_and_dotted_key(tmp_path):
    path = _write_scenario(tmp_path, "[sim]\nphysics_step_s = 0.001\n", name="nested.toml")
    with pytest.raises(ConfigError) as info:
        load_scenario(str(path))
    assert info.value.key == "sim.physics_step_s"
    assert str(path) in str(info.value)


def test_batch_rejects_specs_with_different_durations():
    a = load_scenario("table1/0", overrides={"duration_s": 1.0})
    b = load_scenario("table1/0", overrides={"duration_s": 2.0})
    with pytest.raises(ValueError, match="batch shares"):
        run_batch([RunSpec(a, "adaptive"), RunSpec(b, "adaptive")])
