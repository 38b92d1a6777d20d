"""What a wrong delay measurement does to each controller on the paper's rows (prints a table; never asserts).

Every controller set flies the paper's rows (60 s, 1 kHz, one batch) with the delay it is told faulted by a
scenario ``[delay_measurement]`` (``qdelay_sitl/delay/measurement.py``): exact, x0.5 (what RTT/2 gives with
all of the delay on the command path), x1.5, +0.1 s, -0.1 s, gaussian noise sd 0.05 s. Printed per
controller and fault: rows bounded, cells within a factor of the paper or below, the worst cell's ratio to
the paper, and each row's x/y/z RMSE [m] or how it left the 10 m bound. A controller told only the bound
(unknown_delay, unknown_delay_full) gives the same numbers in every column.

Two placements of the delay:

* ``--delay-on position`` (the outer split, the default): all 11 rows of Tables 1-3, cells within 1.25x,
  controllers measured,robust.
* ``--delay-on all`` (the full split, eq (2) as written: the motor commands delayed): the six delayed rows of
  Tables 2-3 (issue 22's), cells within 2x, controllers measured_full,unknown_delay_full.

Usage: .venv/bin/python benchmarks/delay_faults.py [--delay-on position|all] [--controllers a,b]
       [--duration-s 60] [--within 1.25] [--faults exact,x0.5] [--rows table2/0.4,table3/variable]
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
#: Per placement: (rows, default controllers, default "within" factor).
PLACEMENTS = {
    "position": (tuple(paper_scenario_names()), "measured,robust", 1.25),
    "all": (tuple(n for n in paper_scenario_names() if not n.startswith("table1/") and not n.endswith("/0")),
            "measured_full,unknown_delay_full", 2.0),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--delay-on", choices=tuple(PLACEMENTS), default="position")
    ap.add_argument("--controllers", default=None, help="controller configs (names or TOML paths), comma-separated")
    ap.add_argument("--duration-s", type=float, default=60.0)
    ap.add_argument("--within", type=float, default=None, help="count cells at or below this x the paper")
    ap.add_argument("--faults", default=",".join(FAULTS), help="comma-separated subset of " + ", ".join(FAULTS))
    ap.add_argument("--rows", default=None, help="comma-separated subset of the placement's rows")
    args = ap.parse_args()
    rows, controllers, within = PLACEMENTS[args.delay_on]
    names = args.rows.split(",") if args.rows else list(rows)
    controllers = (args.controllers or controllers).split(",")
    within = args.within if args.within is not None else within
    faults = {f: FAULTS[f] for f in args.faults.split(",")}
    base = {n: load_scenario(n, overrides={"duration_s": args.duration_s}) for n in names}
    specs, tags = [], []
    for c in controllers:
        cfg = load_controller_config(resolve_controller_config(c))
        for f, m in faults.items():
            for n in names:
                specs.append(RunSpec(dataclasses.replace(base[n], controller=cfg, delay_measurement=m), "adaptive",
                                     args.delay_on))
                tags.append((c, cfg.delay_info, f, n))
    t0 = time.perf_counter()
    runs = run_batch(specs)
    print(f"{len(specs)} runs of {args.duration_s:g} s, delay_on = {args.delay_on!r}, in "
          f"{time.perf_counter() - t0:.1f} s")
    for c in controllers:
        for f in faults:
            row = [(t, r) for t, r in zip(tags, runs, strict=True) if t[0] == c and t[2] == f]
            ok = sum(not r.diverged for _, r in row)
            ratios = [a / b for _, r in row if not r.diverged for a, b in zip(r.rmse_m, r.paper_rmse_m, strict=True)]
            n_in = sum(q <= within for q in ratios)
            worst = f"{max(ratios):.2f}x" if ratios else "-"
            cells = "; ".join(f"{t[3]} " + (r.outcome if r.diverged else "/".join(f"{v:.3f}" for v in r.rmse_m))
                              for t, r in row)
            print(f"{c} [told: {row[0][0][1]}] echo {f}: bounded {ok}/{len(row)}, within {within:g}x "
                  f"{n_in}/{3 * len(row)}, worst {worst} | {cells}")


if __name__ == "__main__":
    main()
