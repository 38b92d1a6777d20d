"""Realtime flight over real Zenoh: wall-clock paced, 0.2 s injected delay on top of the measured transport."""

from __future__ import annotations

import json

import numpy as np
import pytest
from _proc_helpers import Procs, lockstep_at_the_flown_delay, loopback_config

from qdelay_sitl.config.scenarios import load_scenario
from qdelay_sitl.tools.flight_result import result_from_logs

pytestmark = pytest.mark.timeout(120)


def test_given_0_2s_injected_delay_when_flown_realtime_then_rmse_within_10_percent_of_lockstep_at_the_flown_delay(
        tmp_path):
    overrides = {"duration_s": 12.0, "delay_on": "position", "sim": {"control_dt_s": 0.004}}
    # The Lee baseline: with the paper's gains the adaptive controller leaves its bound at 0.2 s
    # (issue 2's finding), and a diverged run has no RMSE to compare.
    # Watchdog shorter than the injected delay: it watches arrivals, so it must not trip.
    cfg = loopback_config(tmp_path, "rt1", overrides, scenario="table2/0.2", mode="realtime",
                          plant={"watchdog_s": 0.1}, controller="lee")
    with Procs(tmp_path) as procs:
        gw = procs.gateway(cfg)
        plant = procs.plant(cfg)
        assert plant.wait_exit(90) == 0, plant.text
        gw.stop()
    assert "FAILSAFE" not in plant.text
    scen = load_scenario("table2/0.2", overrides=overrides)
    rt = result_from_logs(scen, "lee", "position", tmp_path / "plant.npz", tmp_path / "gateway.npz",
                          "realtime")
    # lockstep == in-process (test_processes_lockstep), at 0.2 s + what this flight's loop added, command by command
    ls, total_s = lockstep_at_the_flown_delay(scen, "lee", tmp_path / "plant.npz", tmp_path)
    assert not rt.diverged and not ls.diverged
    print("realtime rmse", rt.rmse_m, "lockstep rmse", ls.rmse_m, "at the flown delay, mean", total_s, "s; age p50/p99",
          rt.meta["state_to_command_age_p50_s"], rt.meta["state_to_command_age_p99_s"])
    rel = np.abs(np.array(rt.rmse_m) - np.array(ls.rmse_m)) / np.array(ls.rmse_m)
    assert np.all(rel <= 0.10), (rt.rmse_m, ls.rmse_m)
    # the transport delay was measured and reported, and the injected 0.2 s was applied on top of it
    meta = json.loads(str(np.load(tmp_path / "plant.npz")["meta"]))
    assert meta["age_p50_s"] > 0 and sum(rt.meta["age_histogram"]["counts"]) > 2500
    applied = rt.delay_s[np.isfinite(rt.delay_s)]
    assert applied.size and np.allclose(applied, 0.2)
    assert meta["delay_error_p50_s"] >= 0.0
