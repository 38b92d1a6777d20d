"""How far the round-trip delay estimate is from the true loop delay, and whether the measured-delay
predictor fed it stays bounded (prints tables; never asserts).

Part 1, the estimate alone (``qdelay_sitl/delay/round_trip.py``, pings every 0.1 s, median of 3): on each
shipped delay profile, plus jitter and loss, with the injected delay on the command path only, on the
state path only, and split 50/50 (each direction carries half of h(t); jitter and loss on both). Printed
per case: the error est - L [ms] against the true loop delay L(t) (state age + command delay) at every
1 kHz control step after the first return, as p50 and p99 of |error|, and the signed median (a lag shows
as a bias on a varying profile).

Part 2, the closed loop, for each direction split (the scenario's ``delay_state_share``: 0 command path
only, 1 state path only, 0.5 half each; ``qdelay_sitl/delay/directions.py``, in-process):
controllers/measured.toml told the round-trip estimate (``[delay_measurement] source = "round_trip"``)
instead of the plant's echo, on the paper's 11 rows (60 s), beside the exact echo (the age of the command
in force, carried with the state sample: the command path's delay only, as the SITL plant echoes it) and
the unknown-delay headline (told only the bound; it reads the delayed state too). Per split and controller:
rows bounded (of 11) and cells within +25 % of the paper or below (of 33).

Usage: .venv/bin/python benchmarks/delay_estimate.py [--duration-s 60] [--skip-closed-loop] [--splits ...]
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np

from qdelay_sitl.config.scenarios import load_scenario, paper_scenario_names, resolve_controller_config
from qdelay_sitl.control.params import load_controller_config
from qdelay_sitl.delay import profile_from_config
from qdelay_sitl.delay.directions import link_delays
from qdelay_sitl.delay.measurement import DelayMeasurement
from qdelay_sitl.delay.round_trip import RoundTripPings, estimate_at, ping_returns, true_loop_delay_s
from qdelay_sitl.sim.runner import RunSpec, run_batch

DELAY_DIR = Path(__file__).resolve().parents[1] / "qdelay_sitl" / "configs" / "delay"
PROFILES = {
    "constant 0.2 s": {"kind": "constant", "delay_s": 0.2},
    "constant 0.4 s": {"kind": "constant", "delay_s": 0.4},
    "paper variable": {"kind": "paper_variable"},
    "congested trace": {"kind": "trace", "path": "congested_link.csv"},
    "0.2 s + jitter 50 ms": {"kind": "constant", "delay_s": 0.2,
                             "jitter": {"kind": "uniform", "width_s": 0.05, "seed": 3}},
    "0.2 s + 5 % loss": {"kind": "constant", "delay_s": 0.2, "loss": {"probability": 0.05, "seed": 4}},
    "variable + jitter + loss": {"kind": "paper_variable", "jitter": {"kind": "uniform", "width_s": 0.05, "seed": 5},
                                 "loss": {"probability": 0.05, "seed": 6}},
}
#: the share of the injected delay on the state path (the scenario's ``delay_state_share``)
SPLITS = {"command only": 0.0, "state only": 1.0, "50/50": 0.5}


def estimate_errors(duration_s: float, dt_s: float = 0.001) -> None:
    t = np.arange(int(round(duration_s / dt_s))) * dt_s
    seq = np.arange(t.size)
    pings = RoundTripPings()
    print(f"round-trip estimate (ping every {pings.ping_period_s:g} s, median of {pings.window}) vs the true "
          f"loop delay, {duration_s:g} s at {1 / dt_s:g} Hz; |error| p50 / p99 [ms], signed median [ms]")
    for name, cfg in PROFILES.items():
        prof = profile_from_config(cfg, DELAY_DIR)
        cells = []
        for split, share in SPLITS.items():
            # the runner's own two directions: the state path's jitter and loss drawn on other numbers
            ln = link_delays(prof, t, seq, share)
            back, rtt = ping_returns(t, ln.h_cmd_s, ln.lost_cmd, ln.h_state_s, ln.lost_state, pings.ping_period_s)
            est = estimate_at(t, back, rtt, pings.window)
            err = est - true_loop_delay_s(t, ln.h_cmd_s, ln.h_state_s, ln.lost_state)
            e = err[np.isfinite(err)]
            a = np.abs(e)
            cells.append(f"{split}: {1e3 * np.median(a):.1f} / {1e3 * np.quantile(a, 0.99):.1f}, "
                         f"{1e3 * np.median(e):+.1f}")
        print(f"  {name:26s} | " + " | ".join(cells))


TOLD = {"measured, exact echo": ("measured", None),
        "measured, round-trip estimate": ("measured", DelayMeasurement(source="round_trip")),
        "measured, round-trip estimate x1.5": ("measured", DelayMeasurement(source="round_trip", scale=1.5)),
        "unknown_delay (the bound only)": ("unknown_delay", None)}


def closed_loop(duration_s: float, splits: list[str]) -> None:
    names = paper_scenario_names()
    specs, tags = [], []
    for split in splits:
        base = {n: load_scenario(n, overrides={"duration_s": duration_s, "delay_state_share": SPLITS[split]})
                for n in names}
        for label, (ctrl, meas) in TOLD.items():
            cfg = load_controller_config(resolve_controller_config(ctrl))
            for n in names:
                specs.append(RunSpec(dataclasses.replace(base[n], controller=cfg, delay_measurement=meas),
                                     "adaptive", "position"))
                tags.append((split, label, cfg.delay_info, n))
    t0 = time.perf_counter()
    runs = run_batch(specs)
    print(f"\nclosed loop: {len(specs)} runs of {duration_s:g} s in {time.perf_counter() - t0:.1f} s "
          "(in-process, outer split: the attitude loop onboard reads the current state)")
    for split in splits:
        print({"command only": "delay on the command path only", "state only": "delay on the state path only"}.get(
            split, "delay split 50/50 between the command and state paths"))
        for label in TOLD:
            row = [(t, r) for t, r in zip(tags, runs, strict=True) if t[:2] == (split, label)]
            ok = sum(not r.diverged for _, r in row)
            within = sum(a <= 1.25 * b for _, r in row if not r.diverged
                         for a, b in zip(r.rmse_m, r.paper_rmse_m, strict=True))
            cells = "; ".join(f"{t[3]} " + (r.outcome if r.diverged else "/".join(f"{v:.3f}" for v in r.rmse_m))
                              for t, r in row)
            print(f"  {label} [told: {row[0][0][2]}]: bounded {ok}/{len(row)}, within 1.25x {within}/{3 * len(row)}"
                  f" | {cells}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration-s", type=float, default=60.0)
    ap.add_argument("--skip-closed-loop", action="store_true")
    ap.add_argument("--skip-estimate", action="store_true")
    ap.add_argument("--splits", nargs="+", choices=list(SPLITS), default=list(SPLITS))
    args = ap.parse_args()
    if not args.skip_estimate:
        estimate_errors(args.duration_s)
    if not args.skip_closed_loop:
        closed_loop(args.duration_s, args.splits)


if __name__ == "__main__":
    main()
