"""The response-driven feedback reduction (``control/gain_adapt.py``): its weight rho stays in [0, 1] whatever it
is fed, falls when the sliding variable rings faster than the reference, recovers slowly when it stops, holds
on a non-finite input, and is off (the paper's eqs 6-7) in every controller file that does not ask for it."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from qdelay_sitl.config.scenarios import CONFIG_DIR, load_vehicle, resolve_controller_config
from qdelay_sitl.control.gain_adapt import feedback_weight
from qdelay_sitl.control.layout import CP_GA_MODE, CS_DIM, CS_GA_RHO
from qdelay_sitl.control.params import controller_config_from_dict, controller_row, load_controller_config
from qdelay_sitl.sim.runner import RunSpec, run_batch

PAPER = load_vehicle(CONFIG_DIR / "vehicles" / "paper.toml", 0.0)
DT = 0.001
GA = {"kind": "ringing", "k1_floor": 0.75, "k2_floor": 1.5, "highpass_s": 0.5, "energy_s": 1.0, "threshold": 0.02,
      "rate_down": 1.0, "rate_up": 0.05, "rho0": 1.0}


def _row(**ga) -> np.ndarray:
    return controller_row(controller_config_from_dict({"gain_adaptation": {**GA, **ga}}), PAPER, DT)


def _fly(cp, cs, s_of_t, t0: float, t1: float) -> list[float]:
    out = []
    for k in range(int(round(t0 / DT)), int(round(t1 / DT))):
        out.append(feedback_weight(cp, cs, s_of_t(k * DT)))
    return out


def test_given_s_following_the_reference_slowly_then_rho_stays_at_one():
    cp, cs = _row(), np.zeros(CS_DIM)
    rho = _fly(cp, cs, lambda t: 0.05 * np.array([math.sin(0.5 * t), math.cos(0.5 * t), 0.0]), 0.0, 30.0)
    assert min(rho) > 0.99


def test_given_s_ringing_at_the_loop_crossover_then_rho_falls_to_the_floor_and_recovers_slowly_after():
    cp, cs = _row(), np.zeros(CS_DIM)
    ring = lambda t: 0.3 * np.array([math.sin(3.0 * t), 0.0, 0.0])  # noqa: E731
    rho = _fly(cp, cs, ring, 0.0, 10.0)
    assert rho[-1] < 0.05
    quiet = _fly(cp, cs, lambda t: np.zeros(3), 10.0, 30.0)
    assert quiet[-1] > 0.5  # recovered, at about rate_up once the energy has decayed
    assert quiet[-1] < rho[-1] + 20.0 * GA["rate_up"] + 1e-9  # never faster than rate_up


def test_given_a_non_finite_s_then_rho_and_the_detector_hold():
    cp, cs = _row(), np.zeros(CS_DIM)
    _fly(cp, cs, lambda t: 0.3 * np.array([math.sin(3.0 * t), 0.0, 0.0]), 0.0, 2.0)
    before = cs.copy()
    feedback_weight(cp, cs, np.array([np.nan, 0.0, 0.0]))
    assert np.array_equal(cs, before)


finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)


@settings(deadline=None, max_examples=60)
@given(st.lists(st.tuples(finite, finite, finite), min_size=1, max_size=80),
       st.floats(min_value=0.0, max_value=1.0), st.floats(min_value=0.0, max_value=50.0))
def test_given_any_s_then_rho_stays_in_zero_one(seq, rho0, rate_down):
    cp, cs = _row(rho0=rho0, rate_down=rate_down), np.zeros(CS_DIM)
    for s in seq:
        r = feedback_weight(cp, cs, np.array(s))
        assert 0.0 <= r <= 1.0 and 0.0 <= cs[CS_GA_RHO] <= 1.0


def test_given_the_shipped_controller_files_then_only_the_unknown_delay_headline_adapts_its_feedback():
    for path in sorted((CONFIG_DIR / "controllers").glob("*.toml")):
        cfg = load_controller_config(path)
        on = controller_row(cfg, PAPER, DT)[CP_GA_MODE] != 0.0
        assert on == (path.stem == "unknown_delay"), path.name
        assert controller_row(cfg.with_kind("nominal"), PAPER, DT)[CP_GA_MODE] == 0.0  # baselines: never


@pytest.mark.timeout(600)
def test_given_a_constant_delay_at_its_bound_then_the_unknown_delay_headline_stays_bounded():
    # Before the feedback reduction (with its regressor delay moved toward 0.8 s) the headline diverged within 5 s
    # at 0.8 s with 0 kg and with 0.7 kg (its margin was 0.51 / 0.49 s); the margin study's settings, 30 s.
    from qdelay_sitl.tools.margin import MARGIN_BASE, study_scenario

    cfg = load_controller_config(resolve_controller_config("unknown_delay"))
    specs = [RunSpec(dataclasses.replace(study_scenario(p, {"kind": "constant", "delay_s": 0.8}, 30.0,
                                                        base=MARGIN_BASE[p]), controller=cfg), "adaptive", "position")
             for p in (0.0, 0.7)]
    for r in run_batch(specs):
        assert not r.diverged, (r.scenario, r.outcome)
