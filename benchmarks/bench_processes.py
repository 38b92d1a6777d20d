"""Benchmark of the two-process SITL over Zenoh (prints figures; never asserts speed).

Prints, each as the median over --repeats runs:
* lockstep real-time factor at 250 Hz control / 1 kHz physics and at 1 kHz control / 1 kHz physics (plant
  and gateway peers on loopback), over each lockstep link: Zenoh, and the local socket
  (``lockstep_link = "local"``, ``qdelay_sitl/local_link.py``);
* realtime: control-period jitter p50/p99 (|state interval - period|), injected-delay error p50/p99
  (application time - (arrival + h)), state-to-command age p50/p99, with a 50 ms injected delay, for
  split "full" and split "outer";
* CPU seconds per wall second of each process (plant from its own process_time, gateway from /proc).

Usage: .venv/bin/python benchmarks/bench_processes.py [--repeats 3] [--lockstep-s 20] [--realtime-s 5]
       [--lockstep-only]
"""

from __future__ import annotations

import argparse
import json
import os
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
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def fly(tmp: Path, mode: str, duration: float, delay_s: float, controller: str = "adaptive",
        delay_on: str = "all", plant: dict | None = None, gateway: dict | None = None,
        vehicle: str = "bench", control_dt_s: float = 0.004, link: str = "zenoh", src: Path | None = None) -> dict:
    """One two-process flight; ``delay_on`` "all" flies split "full", "position" split "outer".
    ``plant`` / ``gateway``: extra SITL-config keys (e.g. a router and a login: bench_secure.py).
    ``src``: run the processes of that checkout (cwd and PYTHONPATH), e.g. the commit before."""
    overrides = {"duration_s": duration, "delay_on": delay_on, "sim": {"control_dt_s": control_dt_s},
                 "delay": {"kind": "constant", "delay_s": delay_s}}
    top = {} if link == "zenoh" else {"lockstep_link": link}  # a checkout before the key knows no such key
    cfg = loopback_config(tmp, vehicle, overrides, plant=plant, gateway=gateway, mode=mode, controller=controller,
                          **top)
    kw = {} if src is None else {"cwd": src}
    old_path = os.environ.get("PYTHONPATH")
    if src is not None:
        os.environ["PYTHONPATH"] = str(src)
    try:
        meta = _fly(tmp, cfg, mode, duration, link if src is None else None, kw)
    finally:
        if src is not None:
            os.environ.pop("PYTHONPATH") if old_path is None else os.environ.update(PYTHONPATH=old_path)
    return meta


def _fly(tmp: Path, cfg: Path, mode: str, duration: float, link: str | None, kw: dict) -> dict:
    with Procs(tmp) as procs:
        gw = procs.gateway(cfg, **kw)
        plant = procs.plant(cfg, **kw)
        gw.wait_for("gateway up", 60)
        cpu_gw0, t0 = _cpu_of(gw.p.pid), time.monotonic()
        rc = plant.wait_exit(duration * 3 + 60)
        cpu_gw, wall = _cpu_of(gw.p.pid) - cpu_gw0, time.monotonic() - t0
        if rc != 0:
            raise RuntimeError(plant.text)
        if mode == "lockstep" and link is not None and f"lockstep link: {link}" not in plant.text:
            raise RuntimeError(f"the plant did not fly over the {link} link:\n{plant.text}")
    meta = json.loads(str(np.load(tmp / "plant.npz")["meta"]))
    meta["gateway_cpu_per_wall"] = cpu_gw / wall
    meta["plant_cpu_per_wall"] = meta["cpu_s"] / meta["wall_s"]
    return meta


LOCKSTEP_CASES = (("250 Hz control", 0.004, "zenoh"), ("250 Hz control", 0.004, "local"),
                  ("1 kHz control", 0.001, "zenoh"), ("1 kHz control", 0.001, "local"))


def _print_lockstep(lock: dict, a) -> None:  # noqa: ANN001
    print(f"lockstep, 1 kHz physics, {a.lockstep_s:.0f} s sim, median of {a.repeats}:")
    for (label, dt, link, src), rows in lock.items():
        ratio = ""
        if src is None and a.baseline is not None and (label, dt, "zenoh", a.baseline.resolve()) in lock:
            base = lock[(label, dt, "zenoh", a.baseline.resolve())]
            ratio = f"  ({_med(rows, 'realtime_factor') / _med(base, 'realtime_factor'):.2f}x the baseline's)"
        who = "baseline " if src is not None else ""
        print(f"  {who}{label:15s} over {link:5s}  real-time factor {_med(rows, 'realtime_factor'):5.1f}x  "
              f"RTT p50 {_med(rows, 'age_p50_s', 1e3):.3f} ms p99 {_med(rows, 'age_p99_s', 1e3):.3f} ms  "
              f"CPU/wall plant {_med(rows, 'plant_cpu_per_wall'):.2f} gateway {_med(rows, 'gateway_cpu_per_wall'):.2f}"
              f"{ratio}")
    print("  (goals: 250 Hz >= 20x, 1 kHz >= 5x)")


def _med(rows, key, scale=1.0):  # noqa: ANN001
    return statistics.median(r[key] * scale for r in rows)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--lockstep-s", type=float, default=20.0)
    ap.add_argument("--realtime-s", type=float, default=5.0)
    ap.add_argument("--lockstep-only", action="store_true", help="skip the realtime flights")
    ap.add_argument("--baseline", type=Path, metavar="SRC",
                    help="also fly the Zenoh lockstep cases with the processes of checkout SRC (e.g. the commit "
                         "before), interleaved with this tree's, and print them beside")
    a = ap.parse_args()
    # lee: bounded at any delay here, so no run stops early (the adaptive row may leave its bound)
    cases = [(*c, None) for c in LOCKSTEP_CASES]
    if a.baseline is not None:
        cases += [(label, dt, "zenoh", a.baseline.resolve()) for label, dt, link in LOCKSTEP_CASES if link == "zenoh"]
    lock: dict = {case: [] for case in cases}
    rt, rt_outer = [], []
    for i in range(a.repeats):
        for case in cases:  # interleaved: each link (and the baseline) measured beside the others
            with tempfile.TemporaryDirectory() as d:
                lock[case].append(fly(Path(d), "lockstep", a.lockstep_s, 0.0, "lee", control_dt_s=case[1],
                                      link=case[2], src=case[3]))
        print(f"run {i + 1}/{a.repeats}: lockstep " + ", ".join(
            f"{c[0]} {c[2]}{' (baseline)' if c[3] else ''} {rows[-1]['realtime_factor']:.1f}x"
            for c, rows in lock.items()), file=sys.stderr)
        if a.lockstep_only:
            continue
        with tempfile.TemporaryDirectory() as d:
            rt.append(fly(Path(d), "realtime", a.realtime_s, 0.05, "lee"))
        with tempfile.TemporaryDirectory() as d:
            rt_outer.append(fly(Path(d), "realtime", a.realtime_s, 0.05, "lee", delay_on="position"))
        print(f"run {i + 1}/{a.repeats}: realtime delay error "
              f"p99 {1e3 * rt[-1]['delay_error_p99_s']:.3f} ms (full), "
              f"{1e3 * rt_outer[-1]['delay_error_p99_s']:.3f} ms (outer)", file=sys.stderr)
    _print_lockstep(lock, a)
    if a.lockstep_only:
        return 0
    med = _med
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
