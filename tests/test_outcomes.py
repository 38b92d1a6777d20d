"""Run outcomes: a run that leaves the 10 m bound through a steady offset is "left the bound", one that
blows up is "diverged"; both count out of the tables, and the RMSE after settling sits beside the
whole-run RMSE."""

import math

import pytest

from qdelay_sitl.config.scenarios import load_scenario, resolve_controller_config
from qdelay_sitl.control.params import load_controller_config
from qdelay_sitl.sim.runner import RunSpec, run_batch


@pytest.mark.timeout(300)
def test_given_offset_blowup_and_bounded_runs_then_each_is_named_for_what_it_did():
    import dataclasses

    # nominal (no switching term, m_hat = 1 kg) with K1 = 1 (the lowgain set; the headline's K1 = 3 only
    # sags 2.9 m) on 1.9 kg: the weight deficit alone, g (m/m_hat - 1) / K1, sags it ~8.8 m below the
    # reference, plus the disturbance: out of the bound, but a steady offset.
    lowgain = load_controller_config(resolve_controller_config("lowgain"))
    s3 = load_scenario("table3/0", overrides={"duration_s": 20.0})
    offset = RunSpec(dataclasses.replace(s3, controller=lowgain), "nominal")
    # the literal paper gains with eq (2)'s motor-command delay of 0.4 s blow up.
    paper = load_controller_config(resolve_controller_config("paper"))
    s = load_scenario("table2/0.4", overrides={"duration_s": 20.0})

    blowup = RunSpec(dataclasses.replace(s, controller=paper), "adaptive", "all")
    fine = RunSpec(load_scenario("table2/0.2", overrides={"duration_s": 20.0}), "adaptive")
    r_off, r_blow, r_fine = run_batch([offset, blowup, fine])
    assert r_off.diverged and r_off.outcome == "left the bound"
    assert r_blow.diverged and r_blow.outcome == "diverged" and r_blow.meta["blown_at_s"] is not None
    assert not r_fine.diverged and r_fine.outcome == "bounded"
    assert r_fine.settle_s == 10.0 and all(math.isfinite(v) for v in r_fine.rmse_settled_m)
    assert r_fine.summary()["outcome"] == "bounded" and r_off.summary()["outcome"] == "left the bound"
