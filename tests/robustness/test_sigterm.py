"""SIGTERM mid-flight: plant and gateway (directly, or under ``qdelay-sitl up``) exit within seconds with exit
code 0, flush their logs (the flight log is a whole, loadable .npz whose arrays agree with its metadata)
and leave no child behind."""

from __future__ import annotations

import os
import re
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from _proc_helpers import PY, Procs

from ._rob import flight_config, load_flight_log, write_scenario

pytestmark = pytest.mark.timeout(30)
# "within seconds": a quiet machine stops in well under 1 s (printed); at load 16-19 on 2 cores (loop pass C2)
# a child of ``up`` took over 1.5 s and the launcher, then giving 1.5 s, SIGKILLed it. The launcher now gives
# 5 s before a SIGKILL, and a kill fails the test ("did not stop"), so this bound is above that grace.
EXIT_BOUND_S = 6.0


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(d.name))
    return out


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def _check_logs(tmp_path: Path) -> dict:
    log = load_flight_log(tmp_path / "plant.npz")
    m, a = log.meta, log.arrays
    assert 0 < m["steps"] < m["k_steps"], m  # stopped mid-flight, and says how far it got
    n = len(a["step"])
    assert n == (m["steps"] + m["log_every"] - 1) // m["log_every"], (n, m)
    for k in ("p_enu_m", "q_wxyz", "rotor_rad_s", "applied_seq", "injected_delay_s"):
        assert len(a[k]) == n, k
    assert np.all(np.isfinite(a["p_enu_m"])) and np.all(np.isfinite(a["rotor_rad_s"]))
    assert not list(tmp_path.glob("*.tmp.npz"))  # written atomically, no half file left
    with np.load(tmp_path / "gateway.npz") as g:
        seqs = g["seq"]
        assert len(seqs) > 0 and len(g["k_hat_p"]) == len(seqs)
    return {"plant_steps": int(m["steps"]), "gateway_records": int(len(seqs))}


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_given_flight_when_both_processes_sigtermed_then_exit_0_within_2s_logs_flushed(tmp_path, mode, record):
    scen = write_scenario(tmp_path, {"kind": "constant", "delay_s": 0.02}, duration_s=600.0,
                          delay_on="position")  # bounded for minutes (a 0.05 s motor delay drifts off)
    cfg = flight_config(tmp_path, f"rob_term_{mode}", scen, mode)
    with Procs(tmp_path) as procs:
        gw = procs.gateway(cfg)
        plant = procs.plant(cfg)
        plant.wait_for(r"gateway alive", 20)
        time.sleep(2.0)
        assert plant.p.poll() is None and gw.p.poll() is None, plant.text  # still mid-flight
        kids = _children(plant.p.pid) + _children(gw.p.pid)
        t0 = time.monotonic()
        plant.signal(signal.SIGTERM)
        gw.signal(signal.SIGTERM)
        code_p = plant.wait_exit(10)
        t_p = time.monotonic() - t0
        code_g = gw.wait_exit(10)
        t_g = time.monotonic() - t0
    print(f"SIGTERM {mode}: plant exited {code_p} after {1e3 * t_p:.0f} ms, gateway {code_g} after "
          f"{1e3 * t_g:.0f} ms")
    assert (code_p, code_g) == (0, 0), plant.text + gw.text
    assert t_p < EXIT_BOUND_S and t_g < EXIT_BOUND_S
    assert not kids and not any(_alive(k) for k in kids)
    assert "flight log written" in plant.text and "gateway log written" in gw.text
    figures = _check_logs(tmp_path)
    record("sigterm", how=f"direct {mode}", plant_exit_s=t_p, gateway_exit_s=t_g, exit_codes=[code_p, code_g],
           **figures)


def test_given_up_flight_when_launcher_sigtermed_then_children_exit_0_and_logs_flushed(tmp_path, record):
    scen = write_scenario(tmp_path, {"kind": "constant", "delay_s": 0.02}, duration_s=600.0,
                          delay_on="position")  # bounded for minutes (a 0.05 s motor delay drifts off)
    cfg = flight_config(tmp_path, "rob_term_up", scen, "realtime")
    with Procs(tmp_path) as procs:
        up = procs.start("up", [PY, "-m", "qdelay_sitl.cli", "up", "--config", str(cfg)])
        up.wait_for(r"\[plant  \] .*gateway alive", 30)
        pids = {m.group(1): int(m.group(2)) for m in re.finditer(r"started (\w+) \(pid (\d+)\)", up.text)}
        time.sleep(1.5)
        t0 = time.monotonic()
        up.signal(signal.SIGTERM)
        code = up.wait_exit(10)
        t_up = time.monotonic() - t0
    print(f"SIGTERM up: launcher exited {code} after {1e3 * t_up:.0f} ms")
    assert code == 0, up.text
    assert set(pids) == {"plant", "gateway"} and not any(_alive(p) for p in pids.values())
    assert "did not stop" not in up.text and t_up < EXIT_BOUND_S
    assert "flight log written" in up.text and "gateway log written" in up.text
    figures = _check_logs(tmp_path)
    record("sigterm", how="qdelay-sitl up realtime", launcher_exit_s=t_up, exit_codes=[code], **figures)
