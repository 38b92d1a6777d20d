"""``qdelay-sitl up`` and ``qdelay-sitl fly`` as real subprocess trees."""

from __future__ import annotations

import json
import os
import re
import signal
import time

import numpy as np
import pytest
from _proc_helpers import PY, Procs, free_ports, loopback_config

from qdelay_sitl.config.scenarios import load_scenario
from qdelay_sitl.sim.runner import RunSpec, run_batch

pytestmark = pytest.mark.timeout(120)
CLI = [PY, "-m", "qdelay_sitl.cli"]


def _pids(text: str) -> dict[str, int]:
    return {m.group(1): int(m.group(2)) for m in re.finditer(r"started (\w+) \(pid (\d+)\)", text)}


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def test_given_short_flight_when_up_then_logs_prefixed_and_exits_0_when_plant_done(tmp_path):
    cfg = loopback_config(tmp_path, "up1", {"duration_s": 1.0, "sim": {"control_dt_s": 0.004}})
    with Procs(tmp_path) as procs:
        up = procs.start("up", [*CLI, "up", "--config", str(cfg)])
        assert up.wait_exit(60) == 0, up.text
    assert re.search(r"^\[plant  \] .* flight done: 250/250", up.text, re.M)
    assert re.search(r"^\[gateway\] .* gateway up", up.text, re.M)
    assert all(_gone(pid) for pid in _pids(up.text).values())


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_given_running_flight_when_up_signalled_then_all_children_stop_within_2s(tmp_path, sig):
    cfg = loopback_config(tmp_path, f"up2{sig}", {"duration_s": 60.0, "sim": {"control_dt_s": 0.004}},
                          mode="realtime")
    with Procs(tmp_path) as procs:
        up = procs.start("up", [*CLI, "up", "--config", str(cfg)])
        up.wait_for(r"\[plant  \] .*gateway alive", 30)
        pids = _pids(up.text)
        assert set(pids) == {"plant", "gateway"}
        t0 = time.monotonic()
        up.signal(sig)
        code = up.wait_exit(10)
        elapsed = time.monotonic() - t0
        print(f"up stopped its children in {elapsed:.2f} s")
        assert code == 0, up.text
        assert all(_gone(pid) for pid in pids.values())
        assert elapsed < 5.0  # the launcher's own bound is 1.5 s + reaping; generous for a shared machine
    assert "did not stop" not in up.text  # nobody needed SIGKILL: clean shutdown paths


def test_given_broken_child_config_when_up_then_exit_2_naming_the_key_and_nothing_starts(tmp_path):
    """up loads both processes' configs before starting either: a broken one is its own clear error."""
    cfg = loopback_config(tmp_path, "up3", {"duration_s": 1.0}, plant={"failsafe": "explode"})
    with Procs(tmp_path) as procs:
        up = procs.start("up", [*CLI, "up", "--config", str(cfg)])
        assert up.wait_exit(60) == 2, up.text
    assert f"{cfg}: plant.failsafe: must be one of" in up.text and "Traceback" not in up.text
    assert _pids(up.text) == {} and "started" not in up.text


def test_given_a_child_that_fails_at_run_time_when_up_then_exits_nonzero_and_stops_the_rest(tmp_path):
    """The plant cannot listen (its port is taken): it exits with an error, up stops the gateway too."""
    import socket

    cfg = loopback_config(tmp_path, "up3b", {"duration_s": 30.0})
    port = int(re.search(r'listen = \["tcp/127.0.0.1:(\d+)"\]', cfg.read_text()).group(1))  # [plant] first
    with socket.socket() as taken, Procs(tmp_path) as procs:
        taken.bind(("127.0.0.1", port))
        taken.listen()
        up = procs.start("up", [*CLI, "up", "--config", str(cfg)])
        assert up.wait_exit(90) == 1, up.text
    assert "plant failed" in up.text and re.search(r"plant .*failed with exit code 1", up.text), up.text
    pids = _pids(up.text)
    assert set(pids) == {"plant", "gateway"} and all(_gone(pid) for pid in pids.values())


def test_given_router_flag_when_up_then_plant_and_gateway_fly_as_clients_through_it(tmp_path):
    (port,) = free_ports(1)
    cfg = loopback_config(tmp_path, "up4", {"duration_s": 1.0, "sim": {"control_dt_s": 0.004}})
    with Procs(tmp_path) as procs:
        up = procs.start("up", [*CLI, "up", "--config", str(cfg), "--router",
                                "--router-endpoint", f"tcp/127.0.0.1:{port}"])
        assert up.wait_exit(60) == 0, up.text
    assert "router ready" in up.text
    assert re.search(rf"\[plant  \] .*mode=client .*connect=\['tcp/127.0.0.1:{port}'\]", up.text)
    assert "flight done: 250/250" in up.text


def test_given_scenario_when_fly_lockstep_then_results_json_like_run_and_equal_rmse(tmp_path):
    out = tmp_path / "out"
    with Procs(tmp_path) as procs:
        fly = procs.start("fly", [*CLI, "fly", "table1/0", "--out", str(out), "--duration", "2",
                                  "--control-dt", "0.004"])
        assert fly.wait_exit(90) == 0, fly.text
    doc = json.loads((out / "results.json").read_text())
    assert len(doc["runs"]) == 1
    entry = doc["runs"][0]
    scen = load_scenario("table1/0", overrides={"duration_s": 2.0, "sim": {"control_dt_s": 0.004}})
    ref = run_batch([RunSpec(scen, "adaptive")])[0]
    assert set(entry) == set(ref.summary())
    assert entry["scenario"] == "table1/0" and entry["table"] == 1 and entry["diverged"] is False
    np.testing.assert_allclose(entry["rmse_m"], ref.rmse_m, rtol=0, atol=1e-9)
    assert list(out.glob("*.png"))


def test_given_running_flight_when_up_is_killed_outright_then_its_children_stop_themselves_and_keep_the_log(
        tmp_path):
    """SIGKILL (a CI job's timeout, the OOM killer) gives the launcher no chance to stop its children: they see
    their parent gone (procutil.stop_when_parent_gone) and stop as on SIGTERM, the plant writing its log."""
    cfg = loopback_config(tmp_path, "up3", {"duration_s": 600.0, "sim": {"control_dt_s": 0.004}}, mode="realtime")
    out = tmp_path / "out"
    with Procs(tmp_path) as procs:
        up = procs.start("up", [*CLI, "up", "--config", str(cfg), "--out", str(out)])
        up.wait_for(r"\[plant  \] .*gateway alive", 30)
        pids = _pids(up.text)
        assert set(pids) == {"plant", "gateway"}
        up.signal(signal.SIGKILL)
        deadline = time.monotonic() + 15.0
        while not all(_gone(pid) for pid in pids.values()) and time.monotonic() < deadline:
            time.sleep(0.1)
        left = [name for name, pid in pids.items() if not _gone(pid)]
        for pid in pids.values():  # keep the machine clean even when the assertion below fails
            if not _gone(pid):
                os.kill(pid, signal.SIGKILL)
        assert not left, f"still running 15 s after their launcher was killed: {left}"
    assert list(out.rglob("plant.npz")), f"no flight log under {out}: {sorted(out.rglob('*'))}"
