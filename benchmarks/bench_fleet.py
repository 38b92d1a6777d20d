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

``--split full`` (issue 22) flies the full split instead: the gateway sends motor commands (rotor speeds) to the
plant, the delay on them (``delay_on = "all"``), the full split's controller (``measured_full``, fed the plant's
echo of the motor command's age); ``--delay S`` injects a constant delay on the link (the plant's delay line
holds each command after it arrived, so the ages above stay the transport's; the figure "delay err p99" is
how late a command took effect against its due time [ms]); ``--control-hz 250 1000`` flies each rate (a
deadline is one control period: 4 ms or 1 ms; physics stays at 1 kHz).

Usage: .venv/bin/python benchmarks/bench_fleet.py [--vehicles 1 2 4 8] [--seconds 10] [--repeats 1]
       [--rt-priority N]   (0: the normal scheduler; default: the processes' default)
       [--split outer|full] [--delay S] [--control-hz 250 1000]
  the full split's figures of issue 22: --split full --delay 0.2 --control-hz 250 1000 --vehicles 1 4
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


SPLIT_CONTROLLER = {"outer": None, "full": "measured_full"}  # None: the scenario's (qdelay_sitl.delay.site)


def fleet_config(tmp: Path, seconds: float, split: str = "outer", delay_s: float = 0.0,
                 control_dt_s: float = 0.004) -> Path:
    """A SITL config for a scripted realtime fleet flight, logs in ``tmp/out``."""
    from qdelay_sitl.config.paths import config_file
    from qdelay_sitl.delay.site import DELAY_ON_FOR_SPLIT

    overrides = {"duration_s": seconds, "delay_on": DELAY_ON_FOR_SPLIT[split], "sim": {"control_dt_s": control_dt_s},
                 "delay": {"kind": "constant", "delay_s": delay_s}}
    if SPLIT_CONTROLLER[split] is not None:
        overrides["controller"] = str(config_file(f"controllers/{SPLIT_CONTROLLER[split]}.toml"))
    top = {"scenario": "table1/0", "vehicle_id": "uav1", "mode": "realtime", "fleet_spacing_m": 1.0}
    return write_sitl_config(tmp / "fleet.toml", top, overrides, {"log": tmp / "out" / "plant.npz"},
                             {"log": tmp / "out" / "gateway.npz"})


def _vehicle_figures(npz: Path, dtc: float) -> tuple[int, int, int, np.ndarray, np.ndarray]:
    """(control steps, late or missing commands, late ticks, ages [s], delay errors [s]) of one vehicle's
    plant log."""
    d = np.load(npz)
    meta = json.loads(str(d["meta"]))
    steps = int(meta["steps"])
    ages = np.asarray(d["ages_s"], float)
    late = np.asarray(d["period_lateness_s"], float)
    errs = np.asarray(d["delay_errors_s"], float)
    return steps, int(np.sum(ages > dtc)) + max(0, steps - ages.size), int(np.sum(late > dtc)), ages, errs


def fly(n: int, seconds: float, rt_priority: int | None = None, split: str = "outer", delay_s: float = 0.0,
        control_hz: float = 250.0) -> dict:
    """One fleet flight of ``n`` vehicles over a router; returns its figures."""
    rt = [] if rt_priority is None else ["--rt-priority", str(rt_priority)]
    dtc = 1.0 / control_hz
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        cfg = fleet_config(tmp, seconds, split, delay_s, dtc)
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
        figs = [_vehicle_figures(p / "plant.npz", dtc) for p in dirs]
    steps = sum(f[0] for f in figs)
    ages = np.concatenate([f[3] for f in figs])
    errs = np.concatenate([f[4] for f in figs])
    cmd_pct, tick_pct = (100.0 * sum(f[k] for f in figs) / max(1, steps) for k in (1, 2))
    return {  # a step with a late command and a late tick counts twice: the miss figure is an upper bound
        "n": n, "miss_pct": min(100.0, cmd_pct + tick_pct), "cmd_pct": cmd_pct, "tick_pct": tick_pct,
        "age_p50_ms": 1e3 * float(np.percentile(ages, 50)), "age_p99_ms": 1e3 * float(np.percentile(ages, 99)),
        "delay_err_p99_ms": 1e3 * float(np.percentile(errs, 99)) if errs.size else float("nan"),
        "split": split, "hz": control_hz, "steps_per_vehicle": steps / n,
        "cpu_per_vehicle": sum(cpu.values()) / n / wall,
        "cpu": {k: v / wall for k, v in cpu.items()}, "load": (load0, os.getloadavg()[0]),
        "complete": all(m["complete"] for m in metas), "diverged": "diverg" in text,
        "sched": "fifo" if fifo else "normal",
        "said": [ln.split(" WARNING ", 1)[-1] for ln in text.splitlines() if "deadlines missed" in ln],
    }


def _print_runs(runs: list[dict]) -> None:
    for r in runs:
        print(f"{r['split']} {r['hz']:.0f} Hz N={r['n']} ({r['steps_per_vehicle']:.0f} steps/vehicle): misses "
              f"{r['miss_pct']:.2f} % (late commands "
              f"{r['cmd_pct']:.2f} %, late ticks {r['tick_pct']:.2f} %), age p50 {r['age_p50_ms']:.2f} p99 "
              f"{r['age_p99_ms']:.2f} ms, delay err p99 {r['delay_err_p99_ms']:.2f} ms, cpu/vehicle "
              f"{r['cpu_per_vehicle']:.3f} ({', '.join(f'{k} {v:.2f}' for k, v in r['cpu'].items())}),"
              f" load {r['load'][0]:.1f}->{r['load'][1]:.1f}, sched {r['sched']}", file=sys.stderr)
        for line in r["said"][:3]:  # what the plant said in its own log while it missed them
            print(f"    plant: {line}", file=sys.stderr)


def _print_table(rows: list[dict]) -> None:
    print(f"{'Hz':>5} {'N':>3} {'misses %':>9} {'cmd/tick %':>12} {'age p50 ms':>11} {'age p99 ms':>11} "
          f"{'dly err p99':>11} {'CPU/vehicle':>12}  {'plant':>6} {'gateway':>8} {'router':>7}  {'load 1m':>11}  "
          "complete  sched")
    for r in rows:
        c = r["cpu"]
        print(f"{r['hz']:>5.0f} {r['n']:>3} {r['miss_pct']:>9.2f} {r['cmd_pct']:>5.2f}/{r['tick_pct']:<6.2f} "
              f"{r['age_p50_ms']:>11.2f} {r['age_p99_ms']:>11.2f} {r['delay_err_p99_ms']:>11.2f} "
              f"{r['cpu_per_vehicle']:>12.3f}  {c['plant']:>6.2f} {c['gateway']:>8.2f} {c['router']:>7.2f}  "
              f"{r['load'][0]:>5.1f}->{r['load'][1]:<5.1f}  {str(r['complete']):8}  {r['sched']}")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--vehicles", type=int, nargs="+", default=[1, 2, 4, 8])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--rt-priority", type=int, default=None,
                    help="passed to router, plant and gateway (0: the normal scheduler; default: theirs)")
    ap.add_argument("--split", choices=tuple(SPLIT_CONTROLLER), default="outer",
                    help="full: motor commands across the link, the delay on them (measured_full)")
    ap.add_argument("--delay", type=float, default=0.0, help="constant injected delay on the link [s]")
    ap.add_argument("--control-hz", type=float, nargs="+", default=[250.0], help="control rates to fly [Hz]")
    a = ap.parse_args()
    rows = []
    for hz in a.control_hz:
        for n in a.vehicles:
            runs = [fly(n, a.seconds, a.rt_priority, a.split, a.delay, hz) for _ in range(a.repeats)]
            _print_runs(runs)
            keys = ("miss_pct", "cmd_pct", "tick_pct", "age_p50_ms", "age_p99_ms", "delay_err_p99_ms",
                    "cpu_per_vehicle")
            rows.append({k: statistics.median(r[k] for r in runs) for k in keys}
                        | {"n": n, "hz": hz, "cpu": runs[-1]["cpu"], "load": runs[-1]["load"],
                           "sched": "/".join(sorted({r["sched"] for r in runs})),
                           "complete": all(r["complete"] and not r["diverged"] for r in runs)})
    ctrl = SPLIT_CONTROLLER[a.split] or "the scenario's controller"
    print(f"fleet in real time: table1/0 split {a.split} ({ctrl}), {a.delay:g} s injected, control "
          f"{'/'.join(f'{h:.0f}' for h in a.control_hz)} Hz / 1 kHz physics, {a.seconds:.0f} s, one plant + one "
          f"gateway process over a Python router, median of {a.repeats}; a deadline = one control period")
    _print_table(rows)
    for hz in a.control_hz:
        ok = [r["n"] for r in rows if r["hz"] == hz and r["miss_pct"] < 1.0]
        print(f"{hz:.0f} Hz: largest N with < 1 % missed deadlines: {max(ok) if ok else 'none'} "
              f"(on {os.cpu_count()} CPUs)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
