"""How far the round-trip delay estimate is from the true loop delay, and whether the measured-delay
predictor fed it stays bounded (prints tables; never asserts).

Part 1, the estimate alone (``qdelay_sitl/delay/round_trip.py``, pings every 0.1 s, median of 3): on each
shipped delay profile, plus jitter and loss, with the injected delay on the command path only, on the
state path only, and split 50/50 (each direction carries half of h(t); jitter and loss on both). Printed
per case: the error est - L [ms] against the true loop delay L(t) (state age + command delay) at every
1 kHz control step after the first return, as p50 and p99 of |error|, and the signed median (a lag shows
as a bias on a varying profile).

Part 2, the closed loop: controllers/measured.toml told the round-trip estimate (``[delay_measurement]
source = "round_trip"``) instead of the plant's echo, on the paper's 11 rows (60 s, in-process: eq (2)
delays the command path only, so the state path is undelayed there), beside the exact echo and the
unknown-delay headline (told only the bound).

Usage: .venv/bin/python benchmarks/delay_estimate.py [--duration-s 60] [--skip-closed-loop]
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
SPLITS = {"command only": (1.0, 0.0), "state only": (0.0, 1.0), "50/50": (0.5, 0.5)}


def estimate_errors(duration_s: float, dt_s: float = 0.001) -> None:
    t = np.arange(int(round(duration_s / dt_s))) * dt_s
    seq = np.arange(t.size)
    pings = RoundTripPings()
    print(f"round-trip estimate (ping every {pings.ping_period_s:g} s, median of {pings.window}) vs the true "
          f"loop delay, {duration_s:g} s at {1 / dt_s:g} Hz; |error| p50 / p99 [ms], signed median [ms]")
    for name, cfg in PROFILES.items():
        prof = profile_from_config(cfg, DELAY_DIR)
        h, lost = prof.delays_s(t, seq), prof.lost(seq)
        # the state direction: the same profile, its jitter and loss drawn on other sequence numbers
        h_other, lost_other = prof.delays_s(t, seq + 10_000_019), prof.lost(seq + 10_000_019)
        cells = []
        for split, (fc, fs) in SPLITS.items():
            h_c, h_s = fc * h, fs * h_other
            l_c = lost if fc > 0 else np.zeros_like(lost)
            l_s = lost_other if fs > 0 else np.zeros_like(lost)
            back, rtt = ping_returns(t, h_c, l_c, h_s, l_s, pings.ping_period_s)
            est = estimate_at(t, back, rtt, pings.window)
            err = est - true_loop_delay_s(t, h_c, h_s, l_s)
            e = err[np.isfinite(err)]
            a = np.abs(e)
            cells.append(f"{split}: {1e3 * np.median(a):.1f} / {1e3 * np.quantile(a, 0.99):.1f}, "
                         f"{1e3 * np.median(e):+.1f}")
        print(f"  {name:26s} | " + " | ".join(cells))


def closed_loop(duration_s: float) -> None:
    names = paper_scenario_names()
    base = {n: load_scenario(n, overrides={"duration_s": duration_s}) for n in names}
    told = {"measured, exact echo": ("measured", None),
            "measured, round-trip estimate": ("measured", DelayMeasurement(source="round_trip")),
            "measured, round-trip estimate x1.5": ("measured", DelayMeasurement(source="round_trip", scale=1.5)),
            "unknown_delay (the bound only)": ("unknown_delay", None)}
    specs, tags = [], []
    for label, (ctrl, meas) in told.items():
        cfg = load_controller_config(resolve_controller_config(ctrl))
        for n in names:
            specs.append(RunSpec(dataclasses.replace(base[n], controller=cfg, delay_measurement=meas), "adaptive",
                                 "position"))
            tags.append((label, cfg.delay_info, n))
    t0 = time.perf_counter()
    runs = run_batch(specs)
    print(f"\nclosed loop: {len(specs)} runs of {duration_s:g} s in {time.perf_counter() - t0:.1f} s "
          f"(in-process, delay on the command path)")
    for label in told:
        row = [(t, r) for t, r in zip(tags, runs, strict=True) if t[0] == label]
        ok = sum(not r.diverged for _, r in row)
        within = sum(a <= 1.25 * b for _, r in row if not r.diverged for a, b in zip(r.rmse_m, r.paper_rmse_m,
                                                                                   strict=True))
        cells = "; ".join(f"{t[2]} " + (r.outcome if r.diverged else "/".join(f"{v:.3f}" for v in r.rmse_m))
                          for t, r in row)
        print(f"  {label} [told: {row[0][0][1]}]: bounded {ok}/11, within 1.25x {within}/33 | {cells}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration-s", type=float, default=60.0)
    ap.add_argument("--skip-closed-loop", action="store_true")
    args = ap.parse_args()
    estimate_errors(args.duration_s)
    if not args.skip_closed_loop:
        closed_loop(args.duration_s)


if __name__ == "__main__":
    main()
