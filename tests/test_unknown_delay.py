"""The unknown-delay headline is told only the delay's bound: whatever the plant echoes (exact, scaled,
biased, noisy, absent) its flight is the same bit for bit, while the measured-delay extension's is not;
every result says what its controller was told; ``[delay_measurement]`` is checked like every table."""

import dataclasses
import subprocess
import sys

import numpy as np
import pytest

from qdelay_sitl.config.scenarios import load_scenario, resolve_controller_config
from qdelay_sitl.control.params import load_controller_config
from qdelay_sitl.delay.measurement import DelayMeasurement
from qdelay_sitl.sim.runner import RunSpec, run_batch
from qdelay_sitl.strict import ConfigError

FAULTS = (
    None,
    DelayMeasurement(scale=1.5),
    DelayMeasurement(scale=0.5, bias_s=0.1),
    DelayMeasurement(noise_s=0.05, noise_hold_s=0.05, seed=3),
    DelayMeasurement(offset_s=-0.2, drift=0.01),
    DelayMeasurement(absent=True),
)


def _fly(controller: str, row: str = "table3/variable") -> list:
    cfg = load_controller_config(resolve_controller_config(controller))
    base = load_scenario(row, overrides={"duration_s": 4.0})
    specs = [RunSpec(dataclasses.replace(base, controller=cfg, delay_measurement=f), "adaptive") for f in FAULTS]
    return run_batch(specs)


@pytest.mark.timeout(600)
def test_given_any_fault_of_the_delay_echo_then_the_unknown_delay_headline_flies_bit_for_bit_the_same():
    runs = _fly("unknown_delay")
    for r in runs[1:]:
        assert np.array_equal(r.p_enu_m, runs[0].p_enu_m, equal_nan=True)
        assert np.array_equal(r.m_hat_est_kg, runs[0].m_hat_est_kg, equal_nan=True)


@pytest.mark.timeout(600)
def test_given_a_fault_of_the_delay_echo_then_the_measured_delay_extension_flies_differently():
    runs = _fly("robust")
    assert all(not np.array_equal(r.p_enu_m, runs[0].p_enu_m, equal_nan=True) for r in runs[1:])


def test_given_each_shipped_controller_then_it_says_what_it_is_told_about_the_delay():
    told = {name: load_controller_config(resolve_controller_config(name)) for name in ("unknown_delay", "robust",
                                                                                      "paper")}
    assert told["unknown_delay"].delay_info == "bound" and told["unknown_delay"].h_max_s == 0.8
    assert told["robust"].delay_info == "measured"
    assert told["paper"].delay_info == "none"
    for cfg in told.values():
        assert cfg.with_kind("nominal").delay_info == cfg.with_kind("lee").delay_info == "none"


def test_given_a_fixed_delay_above_the_bound_then_the_controller_config_is_refused(tmp_path):
    bad = tmp_path / "c.toml"
    bad.write_text('h_max_s = 0.5\n[predictor]\nkind = "fixed_horizon"\nhorizon_s = 0.6\n')
    with pytest.raises(ConfigError, match=r"predictor\.horizon_s.*h_max_s"):
        load_controller_config(bad)


def test_given_a_delay_measurement_table_then_every_key_is_read_and_checked(tmp_path):
    ok = tmp_path / "ok.toml"
    ok.write_text('include = "{}"\n[delay_measurement]\nscale = 0.5\nbias_s = 0.1\nnoise_s = 0.05\n'
                  'noise_hold_s = 0.1\nseed = 4\noffset_s = 0.01\ndrift = 0.001\nabsent = false\n'
                  .format(resolve_controller_config("robust").parents[1] / "scenarios" / "table2" / "0.4.toml"))
    m = load_scenario(str(ok)).delay_measurement
    assert m == DelayMeasurement(scale=0.5, bias_s=0.1, noise_s=0.05, noise_hold_s=0.1, seed=4, offset_s=0.01,
                                 drift=0.001)
    bad = tmp_path / "bad.toml"
    bad.write_text(ok.read_text().replace("scale = 0.5", "sclae = 0.5"))
    with pytest.raises(ConfigError, match=r"bad\.toml.*delay_measurement\.sclae"):
        load_scenario(str(bad))


def test_given_a_bad_delay_measurement_key_on_the_command_line_then_run_exits_2_naming_file_and_key(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('include = "{}"\n[delay_measurement]\nnoise_s = -0.1\n'.format(
        resolve_controller_config("robust").parents[1] / "scenarios" / "table2" / "0.4.toml"))
    r = subprocess.run([sys.executable, "-m", "qdelay_sitl.cli", "run", str(bad), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, r.stderr
    assert "bad.toml" in r.stderr and "delay_measurement.noise_s" in r.stderr
    assert not (tmp_path / "o").exists()


def test_given_a_told_delay_then_faults_combine_and_never_go_negative():
    m = DelayMeasurement(scale=0.5, bias_s=-0.3)
    assert m.told_s(0.4, m.additive_s(np.array([0.0]), 0.001)[0]) == 0.0
    assert DelayMeasurement(scale=1.5, bias_s=0.1).told_s(0.4, 0.1) == pytest.approx(0.7)
    assert DelayMeasurement(absent=True).told_s(0.4, 0.0) == -1.0
    noisy = DelayMeasurement(noise_s=0.05, noise_hold_s=0.01, seed=1).additive_s(np.arange(1000) * 0.001, 0.001)
    assert np.all(noisy[:10] == noisy[0]) and noisy[10] != noisy[0] and 0.02 < noisy.std() < 0.08


class _Recorder:
    """A controller stand-in that records the delay echoes it is told (a unit fake: the core's wiring only)."""

    control_dt_s = 0.001

    def __init__(self) -> None:
        self.told: list[float] = []

    def tell(self, code: int, age_s: float) -> int:
        self.told.append(age_s)
        return 0

    def command(self, code, x, ref, d):
        return np.array([0.0, 0.0, 10.0, 0.0])


def test_given_a_scenario_delay_measurement_then_the_gateway_core_tells_the_controller_the_faulted_echo():
    from gateway.core import GatewayCore, ScenarioReference

    s = load_scenario("table2/0.4", overrides={"duration_s": 1.0, "delay_measurement": {"scale": 1.5,
                                                                                         "bias_s": -0.1}})
    rec = _Recorder()
    core = GatewayCore(lambda: rec, ScenarioReference(s), "outer", measurement=s.delay_measurement,
                       control_dt_s=s.control_dt_s)
    x = np.zeros(13)
    x[6] = 1.0
    for k, echo in enumerate((-1.0, 0.4, 0.05)):
        core.on_state(k, k * s.control_dt_s, x, delay_echo_s=echo)
    assert rec.told == [-1.0, pytest.approx(0.5), 0.0]


@pytest.mark.timeout(900)
def test_given_the_echo_halved_or_half_again_then_the_fault_tolerant_measured_predictor_stays_bounded():
    # the rows where the raw measured-delay set (robust.toml) leaves the bound with x0.5 / x1.5
    # (benchmarks/delay_faults.py flies all 11 rows under every fault)
    cfg = load_controller_config(resolve_controller_config("measured"))
    assert cfg.delay_info == "measured"
    specs = [RunSpec(dataclasses.replace(load_scenario(row), controller=cfg, delay_measurement=DelayMeasurement(
        scale=k)), "adaptive") for row in ("table2/0.4", "table3/0.4", "table3/variable") for k in (0.5, 1.5)]
    for r in run_batch(specs):
        assert not r.diverged, (r.scenario, r.outcome)
