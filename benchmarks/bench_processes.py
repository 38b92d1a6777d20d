"""Benchmark of the two-process SITL over Zenoh (prints figures; never asserts speed).

Prints, each as the median over --repeats runs:
* lockstep real-time factor at 250 Hz control / 1 kHz physics (plant and gateway peers on loopback);
* realtime: control-period jitter p50/p99 (|state interval - period|), injected-delay error p50/p99
  (application time - (arrival + h)), state-to-command age p50/p99, with a 50 ms injected delay, for
  split "full" and split "outer";
* CPU seconds per wall second of each process (plant from its own process_time, gateway from /proc).

Usage: .venv/bin/python benchmarks/bench_processes.py [--repeats 3] [--lockstep-s 20] [--realtime-s 5]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from _proc_helpers import Procs, loopback_config  # noqa: E402


def _cpu_of(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    import os

    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def fly(tmp: Path, mode: str, duration: float, delay_s: float, controller: str = "adaptive",
        delay_on: str = "all", plant: dict | None = None, gateway: dict | None = None,
        vehicle: str = "bench") -> dict:
    """One two-process flight; ``delay_on`` "all" flies split "full", "position" split "outer".
    ``plant`` / ``gateway``: extra SITL-config keys (e.g. a router and a login: bench_secure.py)."""
    overrides = {"duration_s": duration, "delay_on": delay_on, "sim": {"control_dt_s": 0.004},
                 "delay": {"kind": "constant", "delay_s": delay_s}}
    cfg = loopback_config(tmp, vehicle, overrides, plant=plant, gateway=gateway, mode=mode, controller=controller)
    with Procs(tmp) as procs:
        gw = procs.gateway(cfg)
        plant = procs.plant(cfg)
        gw.wait_for("gateway up", 60)
        cpu_gw0, t0 = _cpu_of(gw.p.pid), time.monotonic()
        rc = plant.wait_exit(duration * 3 + 60)
        cpu_gw, wall = _cpu_of(gw.p.pid) - cpu_gw0, time.monotonic() - t0
        if rc != 0:
            raise RuntimeError(plant.text)
    meta = json.loads(str(np.load(tmp / "plant.npz")["meta"]))
    meta["gateway_cpu_per_wall"] = cpu_gw / wall
    meta["plant_cpu_per_wall"] = meta["cpu_s"] / meta["wall_s"]
    return meta


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--lockstep-s", type=float, default=20.0)
    ap.add_argument("--realtime-s", type=float, default=5.0)
    a = ap.parse_args()
    # lee: bounded at any delay here, so no run stops early (the adaptive row may leave its bound)
    lock, rt, rt_outer = [], [], []
    for i in range(a.repeats):
        with tempfile.TemporaryDirectory() as d:
            lock.append(fly(Path(d), "lockstep", a.lockstep_s, 0.0, "lee"))
        with tempfile.TemporaryDirectory() as d:
            rt.append(fly(Path(d), "realtime", a.realtime_s, 0.05, "lee"))
        with tempfile.TemporaryDirectory() as d:
            rt_outer.append(fly(Path(d), "realtime", a.realtime_s, 0.05, "lee", delay_on="position"))
        print(f"run {i + 1}/{a.repeats}: lockstep {lock[-1]['realtime_factor']:.1f}x, realtime delay error "
              f"p99 {1e3 * rt[-1]['delay_error_p99_s']:.3f} ms (full), "
              f"{1e3 * rt_outer[-1]['delay_error_p99_s']:.3f} ms (outer)", file=sys.stderr)

    def med(rows, key, scale=1.0):
        return statistics.median(r[key] * scale for r in rows)

    print(f"lockstep 250 Hz control / 1 kHz physics, {a.lockstep_s:.0f} s sim, median of {a.repeats}:")
    print(f"  real-time factor          {med(lock, 'realtime_factor'):.1f}x  (goal >= 10x)")
    print(f"  state->command RTT p50    {med(lock, 'age_p50_s', 1e3):.3f} ms   "
          f"p99 {med(lock, 'age_p99_s', 1e3):.3f} ms")
    print(f"  CPU per wall second       plant {med(lock, 'plant_cpu_per_wall'):.2f}  "
          f"gateway {med(lock, 'gateway_cpu_per_wall'):.2f}")
    print(f"realtime 250 Hz / 1 kHz, 50 ms injected delay, {a.realtime_s:.0f} s, median of {a.repeats}, "
          "split full:")
    print(f"  control-period jitter     p50 {med(rt, 'period_jitter_p50_s', 1e3):.3f} ms  "
          f"p99 {med(rt, 'period_jitter_p99_s', 1e3):.3f} ms")
    print(f"  injected-delay error      p50 {med(rt, 'delay_error_p50_s', 1e3):.3f} ms  "
          f"p99 {med(rt, 'delay_error_p99_s', 1e3):.3f} ms  (goal p99 <= 2 ms)")
    print(f"  state->command age        p50 {med(rt, 'age_p50_s', 1e3):.3f} ms  "
          f"p99 {med(rt, 'age_p99_s', 1e3):.3f} ms")
    print(f"  CPU per wall second       plant {med(rt, 'plant_cpu_per_wall'):.2f}  "
          f"gateway {med(rt, 'gateway_cpu_per_wall'):.2f}")
    print("realtime, same, split outer (attitude loop onboard, outer command delayed):")
    print(f"  injected-delay error      p50 {med(rt_outer, 'delay_error_p50_s', 1e3):.3f} ms  "
          f"p99 {med(rt_outer, 'delay_error_p99_s', 1e3):.3f} ms  (goal p99 <= 2 ms)")
    print(f"  state->command age        p50 {med(rt_outer, 'age_p50_s', 1e3):.3f} ms  "
          f"p99 {med(rt_outer, 'age_p99_s', 1e3):.3f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
