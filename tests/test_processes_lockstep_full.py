"""The full split in lockstep over real Zenoh between real plant and gateway processes equals the in-process runner
bit for bit (issue 22): the delay on the motor commands (``delay_on = "all"``, eq (2) as written), the
full-split predictor closing both loops on the state predicted over the motor commands in flight, told the
plant's echo of the motor command's age (``measured_full``) or only the bound (``unknown_delay_full``)."""

from __future__ import annotations

import numpy as np
import pytest
from _proc_helpers import fly_lockstep_pair, loopback_config

from qdelay_sitl.config.paths import config_file
from qdelay_sitl.config.scenarios import load_scenario
from qdelay_sitl.sim.runner import RunSpec, run_batch

pytestmark = pytest.mark.timeout(180)


@pytest.mark.parametrize(
    "scenario, controller",
    [("table2/0.4", "measured_full"), ("table3/variable", "measured_full"), ("table2/0.2", "unknown_delay_full")],
)
def test_given_the_full_split_with_delay_when_flown_lockstep_over_zenoh_then_it_equals_the_in_process_run_bit_for_bit(
    tmp_path, scenario, controller
):
    overrides = {"duration_s": 4.0, "delay_on": "all", "sim": {"control_dt_s": 0.004},
                 "controller": str(config_file(f"controllers/{controller}.toml"))}
    cfg = loopback_config(tmp_path, "lockfull", overrides, scenario=scenario, mode="lockstep")
    meta, plant, _ = fly_lockstep_pair(tmp_path, cfg, 150)
    assert "split full" in plant.text, plant.text
    log = np.load(tmp_path / "plant.npz")
    ref = run_batch([RunSpec(load_scenario(scenario, overrides=overrides), "adaptive")])[0]
    assert ref.delay_on == "all"
    p = log["p_enu_m"]
    assert p.shape == ref.p_enu_m.shape
    assert np.max(np.abs(p - ref.p_enu_m)) == 0.0  # bit for bit
    gwlog = np.load(tmp_path / "gateway.npz")
    # the gateway's gains of both loops: equal bit for bit while the reference at t + h lies inside the flight;
    # within h_max of its end the gateway's reference grid holds no sample past the end (the runner's does), so
    # the gains of the last commands, still in flight when the run ends, may differ in the last bits
    inside = int(round((overrides["duration_s"] - 0.8) / (overrides["sim"]["control_dt_s"] * meta["log_every"])))
    for key in ("k_hat_p", "k_hat_q"):
        got, want = gwlog[key][:: meta["log_every"]], getattr(ref, key)
        assert np.array_equal(got[:inside], want[:inside]), key
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert np.ptp(p[:, 0]) > 0.3  # it really flew (the paper trajectory moves x), across the delayed link
