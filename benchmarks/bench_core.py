"""Benchmark of the flight core (prints figures; never asserts speed).

Prints, each the median over --repeats runs after a warm-up (so numba compilation is excluded):
* compile time: the first call in this process (numba cache load, or compile if the cache is cold) and,
  unless --no-cold, a cold compile in a subprocess with an empty NUMBA_CACHE_DIR;
* ONE run of table1/0.7 (adaptive, --duration-s, 1 kHz) in the in-process runner: sim-seconds per wall-second;
* a batch of 33 (11 paper rows x 3 controllers) in one run_batch call: total wall, per run, aggregate rate;
* the per-step cost of Controller.step + Plant.step called from Python (the process path);
* with --reproduce: the wall time of `qdelay-sitl reproduce` end to end (once);
* with --margin: the wall time of `qdelay-sitl margin` end to end (once; --margin-quick for its smoke mode).

Goal lines (issue 2): >= 50x real time for one run at 1 kHz; reproduce <= 30 s on 2 cores.

Usage: .venv/bin/python benchmarks/bench_core.py [--repeats 3] [--duration-s 60] [--no-cold] [--reproduce]
       [--margin | --margin-quick]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

# Runs in a subprocess with an empty numba cache: times the imports and first calls that compile.
_COLD_SNIPPET = """
import time
t0 = time.perf_counter()
import numpy as np
from qdelay_sitl.model.dynamics import Plant
from qdelay_sitl.control.api import Controller, Reference
from qdelay_sitl.sim.runner import RunSpec, run_batch
from qdelay_sitl.config.scenarios import load_scenario
t1 = time.perf_counter()
s = load_scenario("table1/0.7", overrides={"duration_s": 1.0})
c = Controller(s.controller, s.vehicle, s.control_dt_s)
p = Plant(s.vehicle, None, None, s.physics_dt_s)
p.step(c.step(0.0, p.x, Reference.hold((0.0, 0.0, 1.0))))
t2 = time.perf_counter()
run_batch([RunSpec(s, "adaptive")])
t3 = time.perf_counter()
print(f"{t1 - t0} {t2 - t1} {t3 - t2}")
"""


def _machine() -> str:
    model = "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    return (
        f"machine: nproc {os.cpu_count()}, usable {len(os.sched_getaffinity(0))}, {model}; "
        f"load avg {load}; Python {platform.python_version()}"
    )


def _median_wall(fn, repeats: int) -> tuple[float, list[float]]:
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        walls.append(time.perf_counter() - t0)
    return statistics.median(walls), walls


def _fmt(walls: list[float]) -> str:
    return "[" + ", ".join(f"{w:.3f}" for w in walls) + "]"


def cold_compile() -> None:
    with tempfile.TemporaryDirectory(prefix="numba-cold-") as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        t0 = time.perf_counter()
        out = subprocess.run(
            [sys.executable, "-c", _COLD_SNIPPET], cwd=REPO, env=env, capture_output=True, text=True, timeout=900
        )
        wall = time.perf_counter() - t0
    if out.returncode != 0:
        print(f"cold compile: failed ({out.stderr.strip().splitlines()[-1:]})")
        return
    imp, api, runner = (float(v) for v in out.stdout.split())
    print(
        f"cold compile (empty NUMBA_CACHE_DIR, subprocess): imports {imp:.1f} s, first Controller.step + "
        f"Plant.step {api:.1f} s (control and plant kernels), then first run_batch {runner:.1f} s (the parallel "
        f"loop kernel); process total {wall:.1f} s"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3, help="repeats per figure (median reported)")
    ap.add_argument("--duration-s", type=float, default=60.0, help="sim duration of each run [s]")
    ap.add_argument("--steps", type=int, default=20000, help="steps of the Python process-path loop")
    ap.add_argument("--no-cold", action="store_true", help="skip the cold-cache compile measurement")
    ap.add_argument("--reproduce", action="store_true", help="also time `qdelay-sitl reproduce` end to end")
    ap.add_argument("--margin", action="store_true", help="also time `qdelay-sitl margin` end to end")
    ap.add_argument("--margin-quick", action="store_true", help="also time `qdelay-sitl margin --quick`")
    a = ap.parse_args()

    print(_machine())
    print(f"repeats {a.repeats} (medians), runs of {a.duration_s:g} s sim at 1 kHz control and physics")

    t0 = time.perf_counter()
    import numpy as np

    from qdelay_sitl.config.scenarios import load_scenario, paper_scenario_names
    from qdelay_sitl.control.api import Controller, Reference
    from qdelay_sitl.control.params import KINDS
    from qdelay_sitl.model.dynamics import Plant, hover_state
    from qdelay_sitl.sim.runner import RunSpec, run_batch

    t_import = time.perf_counter() - t0
    warm = load_scenario("table1/0.7", overrides={"duration_s": 1.0})
    t0 = time.perf_counter()
    run_batch([RunSpec(warm, "adaptive")])
    t_first = time.perf_counter() - t0
    print(
        f"compile/load in this process: imports {t_import:.2f} s, first run_batch (1 s sim) {t_first:.2f} s "
        "(numba cache load if warm, JIT compile if cold)"
    )
    if not a.no_cold:
        cold_compile()

    # --- one run
    one = load_scenario("table1/0.7", overrides={"duration_s": a.duration_s})
    if (one.control_dt_s, one.physics_dt_s) != (0.001, 0.001):
        print(f"note: table1/0.7 steps are {one.control_dt_s} s control, {one.physics_dt_s} s physics, not 1 kHz")
    run_batch([RunSpec(one, "adaptive")])  # warm-up at full length (allocations, page faults)
    med, walls = _median_wall(lambda: run_batch([RunSpec(one, "adaptive")]), max(a.repeats, 3))
    rate_one = a.duration_s / med
    print(
        f"one run table1/0.7 adaptive: wall {med:.3f} s {_fmt(walls)} -> {rate_one:.1f} sim-s per wall-s "
        f"(goal >= 50x: {'met' if rate_one >= 50 else 'NOT met'})"
    )

    # --- batch of 33
    names = paper_scenario_names()
    scen = {n: load_scenario(n, overrides={"duration_s": a.duration_s}) for n in names}
    specs = [RunSpec(scen[n], k) for n in names for k in KINDS]
    med_b, walls_b = _median_wall(lambda: run_batch(specs), a.repeats)
    n_runs = len(specs)
    print(
        f"batch of {n_runs} ({len(names)} rows x {len(KINDS)} controllers, delay_on as in each scenario): "
        f"total {med_b:.2f} s {_fmt(walls_b)}, per run {med_b / n_runs:.3f} s, "
        f"aggregate {n_runs * a.duration_s / med_b:.1f} sim-s per wall-s, "
        f"{med_b / med:.1f}x the wall of one run for {n_runs}x the work"
    )

    # --- process path: Controller.step + Plant.step from Python
    ctrl = Controller(one.controller.with_kind("adaptive"), one.vehicle, one.control_dt_s)
    ref = Reference.hold((0.0, 0.0, 1.0))
    x0 = hover_state((0.0, 0.0, 1.0))

    def loop(do_ctrl: bool, do_plant: bool) -> None:
        ctrl.reset()
        plant = Plant(one.vehicle, None, x0, one.physics_dt_s)
        cmd = np.full(4, one.vehicle.hover_rotor_speed_rad_s)
        for k in range(a.steps):
            if do_ctrl:
                cmd = ctrl.step(k * 0.001, plant.x, ref)
            if do_plant:
                plant.step(cmd)

    loop(True, True)  # warm-up
    per = {}
    for label, flags in (("Controller.step", (True, False)), ("Plant.step", (False, True)), ("both", (True, True))):
        m, _ = _median_wall(lambda f=flags: loop(*f), max(a.repeats, 3))
        per[label] = m / a.steps
    print(
        f"process path from Python ({a.steps} steps): Controller.step {per['Controller.step'] * 1e6:.1f} us, "
        f"Plant.step {per['Plant.step'] * 1e6:.1f} us, both {per['both'] * 1e6:.1f} us per step "
        f"-> {0.001 / per['both']:.1f} sim-s per wall-s at 1 kHz (no network)"
    )

    # --- reproduce
    if a.reproduce:
        exe = Path(sys.executable).with_name("qdelay-sitl")
        cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "qdelay_sitl.cli"]
        with tempfile.TemporaryDirectory(prefix="bench-reproduce-") as out:
            t0 = time.perf_counter()
            res = subprocess.run([*cmd, "reproduce", "--out", out], cwd=REPO, capture_output=True, text=True)
            wall = time.perf_counter() - t0
        status = "ok" if res.returncode == 0 else f"exit {res.returncode}"
        print(
            f"qdelay-sitl reproduce ({status}, once, incl. process start, report and figures): wall {wall:.1f} s "
            f"(goal <= 30 s on 2 cores: {'met' if res.returncode == 0 and wall <= 30 else 'NOT met'})"
        )
    else:
        print("reproduce: not timed (pass --reproduce); the batch of 33 above is one of its variants")
    if a.margin or a.margin_quick:
        exe = Path(sys.executable).with_name("qdelay-sitl")
        cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "qdelay_sitl.cli"]
        extra = ["--quick"] if a.margin_quick and not a.margin else []
        with tempfile.TemporaryDirectory(prefix="bench-margin-") as out:
            t0 = time.perf_counter()
            res = subprocess.run([*cmd, "margin", *extra, "--out", out], cwd=REPO, capture_output=True, text=True)
            wall = time.perf_counter() - t0
        status = "ok" if res.returncode == 0 else f"exit {res.returncode}"
        runs = next((ln for ln in res.stdout.splitlines() if ln.startswith("wall time")), "")
        print(f"qdelay-sitl margin{' --quick' if extra else ''} ({status}, once, end to end): wall {wall:.1f} s; "
              f"its own report: {runs or '-'} (goal: minutes, not hours)")
    else:
        print("margin: not timed (pass --margin or --margin-quick)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
