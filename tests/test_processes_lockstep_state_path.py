"""The state path (scenario key ``delay_state_share``) in lockstep over real Zenoh between real plant and
gateway processes equals the in-process runner bit for bit (issue 20): the plant's state line delays the
state samples by the share of [delay] the runner puts there, each delayed sample goes out stamped with its
own measurement time (the gateway reads the reference at that stamp + the horizon, as the runner does) and
the echo it was measured with, and the steps before the first sample arrives fly the trim, unanswered."""

from __future__ import annotations

import numpy as np
import pytest
from _proc_helpers import fly_lockstep_pair, loopback_config

from qdelay_sitl.config.paths import config_file
from qdelay_sitl.config.scenarios import load_scenario
from qdelay_sitl.sim.runner import RunSpec, run_batch

pytestmark = pytest.mark.timeout(180)

JITTER_LOSS = {"kind": "constant", "delay_s": 0.4, "jitter": {"kind": "uniform", "width_s": 0.05, "seed": 4},
               "loss": {"probability": 0.05, "seed": 5}}


@pytest.mark.parametrize(
    "scenario, share, controller, delay",
    [("table2/0.4", 1.0, None, None), ("table2/0.4", 0.5, None, None), ("table2/0.4", 0.5, "measured", None),
     ("table3/variable", 0.5, "unknown_delay", None), ("table2/0.4", 0.5, None, JITTER_LOSS),
     ("table2/0.4", 0.5, "measured", "noisy-echo")],
    ids=["0.4-share1", "0.4-share0.5", "0.4-share0.5-measured", "variable-share0.5-unknown_delay",
         "0.4-share0.5-jitter-loss", "0.4-share0.5-measured-noisy-drifting-echo"],
)
def test_given_a_state_share_when_flown_lockstep_over_zenoh_then_the_trajectory_equals_the_in_process_run(
    tmp_path, scenario, share, controller, delay
):
    overrides = {"duration_s": 4.0, "delay_on": "position", "sim": {"control_dt_s": 0.004},
                 "delay_state_share": share}
    if controller is not None:
        overrides["controller"] = str(config_file(f"controllers/{controller}.toml"))
    if delay == "noisy-echo":  # a time-varying fault of the told delay: drawn at the step answering, both sides
        overrides["delay_measurement"] = {"noise_s": 0.02, "noise_hold_s": 0.05, "seed": 3, "drift": 0.01}
    elif delay is not None:
        overrides["delay"] = delay
    cfg = loopback_config(tmp_path, "lockstate", overrides, scenario=scenario, mode="lockstep")
    meta, plant, _ = fly_lockstep_pair(tmp_path, cfg, 150)
    log = np.load(tmp_path / "plant.npz")
    ref = run_batch([RunSpec(load_scenario(scenario, overrides=overrides), "adaptive")])[0]
    p = log["p_enu_m"]
    assert p.shape == ref.p_enu_m.shape
    assert np.max(np.abs(p - ref.p_enu_m)) == 0.0  # bit for bit
    assert np.ptp(p[:, 0]) > 0.5  # it flew the reference
    gw = np.load(tmp_path / "gateway.npz")
    seq, t_s = gw["seq"], gw["t_s"]
    # the first state went out when the first sample arrived, stamped with its own time (0), not the step's
    h0 = share * 0.4 if not isinstance(delay, dict) and "variable" not in scenario else None
    if h0 is not None:
        assert seq[0] == round(h0 / 0.004) and t_s[0] == 0.0
    assert np.all(t_s <= seq * 0.004 + 1e-12) and np.all(np.diff(seq) == 1)  # one command a step, then on
    assert float(np.max(seq * 0.004 - t_s)) > 0.1  # the state it answered really was old
