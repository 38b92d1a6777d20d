"""The full split's check of the told motor-command age against the body rates (control/delay_check.py): a wrong
echo that the measured-delay controller alone diverges on is corrected, and the check is configured strictly."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from qdelay_sitl.config.paths import config_file
from qdelay_sitl.config.scenarios import load_scenario
from qdelay_sitl.control.params import controller_config_from_dict, load_controller_config
from qdelay_sitl.delay.measurement import DelayMeasurement
from qdelay_sitl.sim.runner import RunSpec, run_batch
from qdelay_sitl.strict import ConfigError

VARIABLE_ROW_S = 20.0  # the landing offset alone leaves the bound within this [s] under x1.5 and -0.1 s


def _spec(check: str, fault: DelayMeasurement, row: str, duration_s: float, changing: str = "") -> RunSpec:
    cfg = load_controller_config(config_file("controllers/measured_full.toml"))
    mp = dataclasses.replace(cfg.motor_predictor, delay_check=check)
    cfg = dataclasses.replace(cfg, motor_predictor=dataclasses.replace(mp, check_while_changing=changing) if changing
                              else mp)
    s = load_scenario(row, overrides={"duration_s": duration_s})
    return RunSpec(dataclasses.replace(s, controller=cfg, delay_measurement=fault), "adaptive", "all")


def test_given_a_wrong_echo_then_the_rate_check_keeps_measured_full_bounded_where_the_told_age_alone_diverges():
    # Table 2's 0.4 s row with the delay on the motor commands, the echo told x0.5 (0.2 s) or +0.1 s: the
    # shipped measured_full (its check on) stays bounded and near its exact-echo RMSE; the same controller with
    # the check off, flying the told age, leaves the bound.
    x05, bias = DelayMeasurement(scale=0.5), DelayMeasurement(bias_s=0.1)
    with_check = run_batch([_spec("rates", f, "table2/0.4", 15.0) for f in (x05, bias)])
    without = run_batch([_spec("off", f, "table2/0.4", 15.0) for f in (x05, bias)])
    for r in with_check:
        assert not r.diverged, r.outcome
        assert max(r.rmse_m) < 0.1, r.rmse_m
    assert all(r.diverged for r in without), [r.outcome for r in without]


def test_given_a_biased_echo_on_the_variable_row_then_the_landing_offset_keeps_measured_full_bounded():
    # Table 2's variable row (the fit stands aside all through the rising delay), the echo told +0.1 s: the
    # shipped measured_full (its affine fit starts from the told age shifted by its offset at the first landing)
    # stays bounded; the same check flying the told age as is while it stands aside leaves the bound within 12 s.
    bias = DelayMeasurement(bias_s=0.1)
    shipped, as_told = run_batch([_spec("rates", bias, "table2/variable", 12.0),
                                  _spec("rates", bias, "table2/variable", 12.0, changing="as_told")])
    assert not shipped.diverged and max(shipped.rmse_m) < 0.5, (shipped.outcome, shipped.rmse_m)
    assert as_told.diverged, as_told.outcome


@pytest.mark.parametrize("fault", [DelayMeasurement(scale=1.5), DelayMeasurement(bias_s=-0.1)], ids=["x1.5", "-0.1s"])
def test_given_a_scaled_or_negatively_biased_echo_on_the_variable_row_then_the_affine_fit_keeps_it_bounded(fault):
    # Table 2's variable row (the told age changes all the time, the fit stands aside): the shipped measured_full
    # (the affine correction of the told age the rates confirm best) stays bounded; the landing offset alone
    # (issue 22's 4/6: a scale gives no offset at the variable profile's zero first delay, and -0.1 s is clipped
    # to a told 0 s there) leaves the bound within VARIABLE_ROW_S.
    shipped, offset = run_batch([_spec("rates", fault, "table2/variable", VARIABLE_ROW_S),
                                 _spec("rates", fault, "table2/variable", VARIABLE_ROW_S, changing="landing_offset")])
    assert not shipped.diverged and max(shipped.rmse_m) < 0.2, (shipped.outcome, shipped.rmse_m)
    assert offset.diverged, offset.outcome


def test_given_the_full_splits_default_controller_then_its_check_is_on_and_the_as_told_variant_has_none():
    # The full split's default (up --split full, the kit's split="full", the docker full-* profiles) is the
    # checked law; the told age as is lives on only as the named variant measured_full_as_told.
    from qdelay_sitl.delay.site import SPLIT_CONTROLLER

    cfg = load_controller_config(config_file(f"controllers/{SPLIT_CONTROLLER['full']}.toml"))
    assert cfg.motor_predictor.delay_check == "rates" and cfg.delay_info == "measured"
    assert cfg.motor_predictor.check_while_changing == "affine_fit"
    as_told = load_controller_config(config_file("controllers/measured_full_as_told.toml"))
    assert as_told.motor_predictor.delay_check == "off" and as_told.delay_info == "measured"
    law = {k: v for k, v in cfg.motor_predictor.__dict__.items() if not k.startswith(("check_", "delay_check"))}
    assert law == {k: v for k, v in as_told.motor_predictor.__dict__.items() if k in law}
    assert (cfg.position, cfg.attitude, cfg.estimator) == (as_told.position, as_told.attitude, as_told.estimator)


def test_given_a_check_without_a_told_age_or_with_too_many_candidates_then_the_config_is_refused():
    with pytest.raises(ConfigError, match="delay_check"):
        controller_config_from_dict({"motor_predictor": {"kind": "fixed_horizon", "horizon_s": 0.4,
                                                         "delay_check": "rates"}})
    with pytest.raises(ConfigError, match="check_step_s"):
        controller_config_from_dict({"motor_predictor": {"kind": "measured", "max_delay_s": 0.8,
                                                         "delay_check": "rates", "check_step_s": 0.01}})
    with pytest.raises(ConfigError, match="delay_check"):
        controller_config_from_dict({"motor_predictor": {"kind": "measured", "delay_check": "always"}})
    with pytest.raises(ConfigError, match="check_while_changing"):
        controller_config_from_dict({"motor_predictor": {"kind": "measured", "delay_check": "rates",
                                                         "check_while_changing": "offset"}})


def _check_row(dt: float):
    from qdelay_sitl.config.scenarios import CONFIG_DIR, load_vehicle
    from qdelay_sitl.control.api import Controller

    cfg = load_controller_config(config_file("controllers/measured_full.toml"))
    return Controller(cfg, load_vehicle(CONFIG_DIR / "vehicles" / "paper.toml", 0.0), dt)


@pytest.mark.parametrize("pending_steps", [0, 50])
def test_the_check_times_only_a_landing_of_its_own_first_command(pending_steps):
    # Before its fit runs the check flies the first command's age at landing, a time the controller measures
    # itself -- but only when it saw no command in force before (the echo negative). A gateway resets its
    # controller at motors on while its own motors-off command (0.2 s old) is in force: then there is no landing
    # to time, and the told age is flown (it flew one control step before: the SITL hold swung 2.8-5.2 m).
    from qdelay_sitl.control.delay_check import corrected_age, delay_check_update
    from qdelay_sitl.control.layout import CS_MPRED_K
    from qdelay_sitl.control.motor_predictor import motor_echo

    dt = 0.004
    c = _check_row(dt)
    cp, cs = c.row, c.state
    for k in range(pending_steps + 20):
        motor_echo(cs, -1.0 if k < pending_steps else 0.2, cp)
        delay_check_update(cp, cs, np.zeros(3))
        cs[CS_MPRED_K] = k + 1.0
    want = pending_steps * dt if pending_steps else 0.2  # timed by the controller / the told age
    assert corrected_age(cp, cs, 0.2) == pytest.approx(want)
