"""Benchmark of a fleet in real time (issue 10): ONE plant process simulating N vehicles and ONE gateway process
serving them, both clients of a Python Zenoh router, every vehicle on its own keys (prints figures; never
asserts speed).

For N = 1, 2, 4, 8 (``--vehicles``), a scripted flight (table1/0, split "outer", 250 Hz control, 1 kHz
physics, ``--seconds`` long, starts on a 1 m grid) prints per N:
* control deadline misses [%] over all vehicles' control steps: a command that reached the plant later than
  one control period (4 ms) after its state was sent or a state never answered ("cmd"), plus a plant loop
  tick (a control step's first physics tick) later than one control period ("tick"); a step with both counts
  twice, so the sum is an upper bound;
* state -> command age p50 / p99 [ms] (over all vehicles' commands);
* CPU per vehicle: (plant + gateway + router CPU seconds) / N / wall second, and each process's share;
* the machine's load average (1 min) at the start and the end (the machine is shared);
* the scheduler the processes ran under: "fifo" (SCHED_FIFO, ``qdelay_sitl/rt_sched.py``; the processes'
  default when the OS permits) or "normal" (``--rt-priority 0``, or not permitted);
then the largest N with < 1 % misses.

Usage: .venv/bin/python benchmarks/bench_fleet.py [--vehicles 1 2 4 8] [--seconds 10] [--repeats 1]
       [--rt-priority N]   (0: the normal scheduler; default: the processes' default)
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
from _proc_helpers import PY, ZENOH, Procs, free_ports, write_sitl_config  # noqa: E402


def _cpu_of(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def fleet_config(tmp: Path, seconds: float) -> Path:
    """A SITL config for a scripted realtime fleet flight, logs in ``tmp/out``."""
    overrides = {"duration_s": seconds, "delay_on": "position", "sim": {"control_dt_s": 0.004},
                 "delay": {"kind": "constant", "delay_s": 0.0}}
    top = {"scenario": "table1/0", "vehicle_id": "uav1", "mode": "realtime", "fleet_spacing_m": 1.0}
    return write_sitl_config(tmp / "fleet.toml", top, overrides, {"log": tmp / "out" / "plant.npz"},
                             {"log": tmp / "out" / "gateway.npz"})


def _vehicle_figures(npz: Path, dtc: float) -> tuple[int, int, int, np.ndarray]:
    """(control steps, late or missing commands, late ticks, ages [s]) of one vehicle's plant log."""
    d = np.load(npz)
    meta = json.loads(str(d["meta"]))
    steps = int(meta["steps"])
    ages = np.asarray(d["ages_s"], float)
    late = np.asarray(d["period_lateness_s"], float)
    return steps, int(np.sum(ages > dtc)) + max(0, steps - ages.size), int(np.sum(late > dtc)), ages


def fly(n: int, seconds: float, rt_priority: int | None = None) -> dict:
    """One fleet flight of ``n`` vehicles over a router; returns its figures."""
    rt = [] if rt_priority is None else ["--rt-priority", str(rt_priority)]
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        cfg = fleet_config(tmp, seconds)
        (port,) = free_ports(1)
        ep = f"tcp/127.0.0.1:{port}"
        net = ["--zenoh", str(ZENOH / "client.json5"), "--connect", ep, "--listen", "none", "--vehicles", str(n), *rt]
        load0 = os.getloadavg()[0]
        with Procs(tmp) as procs:
            router = procs.start("router", [PY, "-m", "qdelay_sitl.cli", "router", "--listen", ep, *rt])
            router.wait_for("router ready", 30)
            gw = procs.gateway(cfg, "gateway", *net)
            plant = procs.plant(cfg, "plant", *net)
            for i in range(n):
                gw.wait_for(f"gateway up: vehicle uav{i + 1}", 90)
            plant.wait_for(f"plant up: vehicle uav{n}", 90)
            cpu0 = {p.name: _cpu_of(p.p.pid) for p in (router, gw)}
            t0 = time.monotonic()
            rc = plant.wait_exit(seconds * 3 + 90)
            wall = time.monotonic() - t0
            cpu = {p.name: _cpu_of(p.p.pid) - cpu0[p.name] for p in (router, gw)}
            if rc != 0:
                raise RuntimeError(plant.text[-3000:])
            text = plant.text
            fifo = all("SCHED_FIFO" in p.text for p in (router, gw, plant))
        dirs = [tmp / "out"] if n == 1 else [tmp / "out" / f"uav{i + 1}" for i in range(n)]
        metas = [json.loads(str(np.load(p / "plant.npz")["meta"])) for p in dirs]
        cpu["plant"] = metas[0]["cpu_s"] * wall / metas[0]["wall_s"]  # its flight's process CPU, on this wall
        figs = [_vehicle_figures(p / "plant.npz", 0.004) for p in dirs]
    steps = sum(f[0] for f in figs)
    ages = np.concatenate([f[3] for f in figs])
    cmd_pct, tick_pct = (100.0 * sum(f[k] for f in figs) / max(1, steps) for k in (1, 2))
    return {  # a step with a late command and a late tick counts twice: the miss figure is an upper bound
        "n": n, "miss_pct": min(100.0, cmd_pct + tick_pct), "cmd_pct": cmd_pct, "tick_pct": tick_pct,
        "age_p50_ms": 1e3 * float(np.percentile(ages, 50)), "age_p99_ms": 1e3 * float(np.percentile(ages, 99)),
        "cpu_per_vehicle": sum(cpu.values()) / n / wall,
        "cpu": {k: v / wall for k, v in cpu.items()}, "load": (load0, os.getloadavg()[0]),
        "complete": all(m["complete"] for m in metas), "diverged": "diverg" in text,
        "sched": "fifo" if fifo else "normal",
        "said": [ln.split(" WARNING ", 1)[-1] for ln in text.splitlines() if "deadlines missed" in ln],
    }


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--vehicles", type=int, nargs="+", default=[1, 2, 4, 8])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--rt-priority", type=int, default=None,
                    help="passed to router, plant and gateway (0: the normal scheduler; default: theirs)")
    a = ap.parse_args()
    rows = []
    for n in a.vehicles:
        runs = [fly(n, a.seconds, a.rt_priority) for _ in range(a.repeats)]
        for r in runs:
            print(f"N={n}: misses {r['miss_pct']:.2f} % (late commands {r['cmd_pct']:.2f} %, late ticks "
                  f"{r['tick_pct']:.2f} %), age p50 {r['age_p50_ms']:.2f} p99 {r['age_p99_ms']:.2f} ms, "
                  f"cpu/vehicle {r['cpu_per_vehicle']:.3f} ({', '.join(f'{k} {v:.2f}' for k, v in r['cpu'].items())}),"
                  f" load {r['load'][0]:.1f}->{r['load'][1]:.1f}, sched {r['sched']}", file=sys.stderr)
            for line in r["said"][:3]:  # what the plant said in its own log while it missed them
                print(f"    plant: {line}", file=sys.stderr)
        keys = ("miss_pct", "cmd_pct", "tick_pct", "age_p50_ms", "age_p99_ms", "cpu_per_vehicle")
        rows.append({k: statistics.median(r[k] for r in runs) for k in keys}
                    | {"n": n, "cpu": runs[-1]["cpu"], "load": runs[-1]["load"],
                       "sched": "/".join(sorted({r["sched"] for r in runs})),
                       "complete": all(r["complete"] for r in runs)})
    print(f"fleet in real time: table1/0 split outer, 250 Hz control / 1 kHz physics, {a.seconds:.0f} s, one plant "
          f"+ one gateway process over a Python router, median of {a.repeats}")
    print(f"{'N':>3} {'misses %':>9} {'cmd/tick %':>12} {'age p50 ms':>11} {'age p99 ms':>11} {'CPU/vehicle':>12}  "
          f"{'plant':>6} {'gateway':>8} {'router':>7}  {'load 1m':>11}  complete  sched")
    for r in rows:
        c = r["cpu"]
        print(f"{r['n']:>3} {r['miss_pct']:>9.2f} {r['cmd_pct']:>5.2f}/{r['tick_pct']:<6.2f} "
              f"{r['age_p50_ms']:>11.2f} {r['age_p99_ms']:>11.2f} "
              f"{r['cpu_per_vehicle']:>12.3f}  {c['plant']:>6.2f} {c['gateway']:>8.2f} {c['router']:>7.2f}  "
              f"{r['load'][0]:>5.1f}->{r['load'][1]:<5.1f}  {str(r['complete']):8}  {r['sched']}")
    ok = [r["n"] for r in rows if r["miss_pct"] < 1.0]
    print(f"largest N with < 1 % missed deadlines: {max(ok) if ok else 'none'} (on {os.cpu_count()} CPUs)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
