"""What a wrong delay measurement does to each controller on the paper's 11 rows (prints a table; never asserts).

Every controller set flies all 11 rows of Tables 1-3 (60 s, 1 kHz, delay on the outer loop, one batch) with
the delay it is told faulted by a scenario ``[delay_measurement]`` (``qdelay_sitl/delay/measurement.py``):
exact, x0.5 (what RTT/2 gives with all of the delay on the command path), x1.5, +0.1 s, -0.1 s, gaussian
noise sd 0.05 s. Printed per controller and fault: rows bounded (of 11), cells within 1.25x of the paper
or below (of 33), and each row's x/y/z RMSE [m] or how it left the 10 m bound. A controller told only the
bound (unknown_delay) gives the same numbers in every column.

Usage: .venv/bin/python benchmarks/delay_faults.py [--controllers measured,robust,unknown_delay] [--duration-s 60]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

from qdelay_sitl.config.scenarios import load_scenario, paper_scenario_names, resolve_controller_config
from qdelay_sitl.control.params import load_controller_config
from qdelay_sitl.delay.measurement import DelayMeasurement
from qdelay_sitl.sim.runner import RunSpec, run_batch

FAULTS = {
    "exact": DelayMeasurement(),
    "x0.5": DelayMeasurement(scale=0.5),
    "x1.5": DelayMeasurement(scale=1.5),
    "+0.1 s": DelayMeasurement(bias_s=0.1),
    "-0.1 s": DelayMeasurement(bias_s=-0.1),
    "sd 0.05 s": DelayMeasurement(noise_s=0.05, seed=1),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controllers", default="measured,robust")
    ap.add_argument("--duration-s", type=float, default=60.0)
    args = ap.parse_args()
    names = paper_scenario_names()
    base = {n: load_scenario(n, overrides={"duration_s": args.duration_s}) for n in names}
    specs, tags = [], []
    for c in args.controllers.split(","):
        cfg = load_controller_config(resolve_controller_config(c))
        for f, m in FAULTS.items():
            for n in names:
                specs.append(RunSpec(dataclasses.replace(base[n], controller=cfg, delay_measurement=m), "adaptive",
                                     "position"))
                tags.append((c, cfg.delay_info, f, n))
    t0 = time.perf_counter()
    runs = run_batch(specs)
    print(f"{len(specs)} runs of {args.duration_s:g} s in {time.perf_counter() - t0:.1f} s")
    for c in args.controllers.split(","):
        for f in FAULTS:
            row = [(t, r) for t, r in zip(tags, runs, strict=True) if t[0] == c and t[2] == f]
            ok = sum(not r.diverged for _, r in row)
            within = sum(a <= 1.25 * b for _, r in row if not r.diverged
                         for a, b in zip(r.rmse_m, r.paper_rmse_m, strict=True))
            cells = "; ".join(f"{t[3]} " + (r.outcome if r.diverged else "/".join(f"{v:.3f}" for v in r.rmse_m))
                              for t, r in row)
            print(f"{c} [told: {row[0][0][1]}] echo {f}: bounded {ok}/11, within 1.25x {within}/33 | {cells}")


if __name__ == "__main__":
    main()
