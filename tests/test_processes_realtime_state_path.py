"""Realtime with a state-path share (``delay_state_share``, issue 20): the plant's state line delays the
states on its wall clock, the flight stays bounded and near the in-process run at the same split, the
watchdog (shorter than the state delay) does not trip before the first sample arrives, and the age of the
state each command answered, by its own stamp, is the share of the delay."""

from __future__ import annotations

import numpy as np
import pytest
from _proc_helpers import Procs, loopback_config

from qdelay_sitl.config.scenarios import load_scenario
from qdelay_sitl.sim.runner import RunSpec, run_batch
from qdelay_sitl.tools.flight_result import result_from_logs

pytestmark = pytest.mark.timeout(150)


def test_given_half_the_delay_on_the_state_path_when_flown_realtime_then_bounded_and_the_state_age_is_the_share(
        tmp_path):
    overrides = {"duration_s": 10.0, "delay_on": "position", "sim": {"control_dt_s": 0.004},
                 "delay_state_share": 0.5}
    cfg = loopback_config(tmp_path, "rtstate", overrides, scenario="table2/0.4", mode="realtime",
                          plant={"watchdog_s": 0.1})
    with Procs(tmp_path) as procs:
        gw = procs.gateway(cfg)
        plant = procs.plant(cfg)
        assert plant.wait_exit(90) == 0, plant.text
        gw.stop()
    assert "FAILSAFE" not in plant.text, plant.text
    scen = load_scenario("table2/0.4", overrides=overrides)
    rt = result_from_logs(scen, "adaptive", "position", tmp_path / "plant.npz", tmp_path / "gateway.npz",
                          "realtime")
    ref = run_batch([RunSpec(scen, "adaptive")])[0]
    assert not rt.diverged and not ref.diverged
    print("realtime rmse", rt.rmse_m, "in-process rmse", ref.rmse_m)
    gwlog = np.load(tmp_path / "gateway.npz")
    seq, t_s = gwlog["seq"][1:], gwlog["t_s"][1:]  # row 0: the start handshake's state 0, past the line
    age = seq * 0.004 - t_s  # how old the state each command answered was, by its own stamp
    print("state age p50/p99/max", np.percentile(age, [50, 99]), age.max(), "first seq", seq[0])
    assert gwlog["seq"][0] == 0 and t_s[0] == 0.0 and seq[0] >= 50  # nothing answered before the first sample came
    assert 0.2 - 1e-9 <= np.median(age) <= 0.2 + 0.012  # 0.5 x 0.4 s, plus up to a few periods of the loop
    applied = rt.delay_s[np.isfinite(rt.delay_s)]
    assert applied.size and np.allclose(applied, 0.2)  # the command path carries the other half
    rel = np.abs(np.array(rt.rmse_m) - np.array(ref.rmse_m)) / np.array(ref.rmse_m)
    assert np.all(rel <= 0.10), (rt.rmse_m, ref.rmse_m)
