"""Lockstep over real Zenoh between real plant and gateway processes equals the in-process runner."""

from __future__ import annotations

import re

import numpy as np
import pytest
from _proc_helpers import fly_lockstep_pair, loopback_config

from qdelay_sitl.config.scenarios import load_scenario
from qdelay_sitl.sim.runner import RunSpec, run_batch

pytestmark = pytest.mark.timeout(120)


@pytest.mark.parametrize(
    "scenario, delay_on, link",
    [("table1/0", "all", "zenoh"), ("table2/0.2", "position", "zenoh"), ("table1/0", "all", "local"),
     ("table2/0.2", "position", "local")],
    ids=["split-full", "split-outer-0.2s-delay", "split-full-local-link", "split-outer-0.2s-delay-local-link"],
)
def test_given_scenario_when_flown_lockstep_over_zenoh_then_trajectory_equals_in_process_run(
    tmp_path, scenario, delay_on, link
):
    """Over Zenoh, and over the local socket (``lockstep_link = "local"``: the per-step samples bypass
    Zenoh), the flight is the in-process run bit for bit; the plant's log says which link it flew."""
    overrides = {"duration_s": 4.0, "delay_on": delay_on, "sim": {"control_dt_s": 0.004}}
    cfg = loopback_config(tmp_path, "lock1", overrides, scenario=scenario, mode="lockstep", lockstep_link=link)
    meta, plant, gw = fly_lockstep_pair(tmp_path, cfg, 90)
    log = np.load(tmp_path / "plant.npz")
    assert meta["transport"] == link  # which link the flight took, in the flight log (and results.json)
    ref = run_batch([RunSpec(load_scenario(scenario, overrides=overrides), "adaptive")])[0]
    p = log["p_enu_m"]
    assert p.shape == ref.p_enu_m.shape
    assert np.max(np.abs(p - ref.p_enu_m)) == 0.0  # bit for bit (issue 21: the closed loop is one code)
    gwlog = np.load(tmp_path / "gateway.npz")
    assert np.array_equal(gwlog["k_hat_p"][:: meta["log_every"]], ref.k_hat_p)
    # it really moved (a plant that never received a command would not follow the reference)
    assert np.ptp(p[:, 0]) > 0.5
    # both processes pinned themselves to one and the same CPU (lockstep_cpu = "auto")
    cpus = [re.search(r"threads pinned to CPU (\d+)", t) for t in (plant.text, gw.text)]
    assert all(cpus) and cpus[0].group(1) == cpus[1].group(1), (plant.text, gw.text)
    assert re.search(rf"lockstep link: {link}", plant.text), plant.text
    if link == "local":  # the gateway offered its socket and saw the plant connect; no fallback
        assert "a plant connected on the local socket" in gw.text, gw.text
        assert "back to Zenoh" not in plant.text, plant.text
