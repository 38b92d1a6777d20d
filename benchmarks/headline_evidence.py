"""Evidence behind report.md's "why one set cannot have both" (prints figures; asserts nothing).

One batch in the in-process runner, 60 s runs, delay on the outer loop:

1. The headline set with and without its mass estimate, Table 2's setting (exact model) at constant
   delays 0.55 / 0.7 / 0.85 s (its own gains bound it), and a low-gain adaptive set (K1 = 0.5, K2 = 1,
   alpha k_hat = 0.1) with and without the estimator at 0.85 s: what the estimator costs in margin.
2. A low-gain PD (K1 = 0.5, K2 = 1, no switching term) with the plant's exact model, Table 3's payload and
   disturbance, at 0.85 s: a loop that survives 0.85 s, and the disturbance error it then leaves.
3. A thin-boundary-layer set (K = I, omega_p = 0.02, alpha k_hat = 1: the sliding-mode regime) on the
   rows where it shines (Table 3 x/y) and where it breaks (the 0-0.8 s variable delay).

Usage: .venv/bin/python benchmarks/headline_evidence.py
"""

from __future__ import annotations

import copy
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from qdelay_sitl.config.scenarios import load_scenario, resolve_controller_config  # noqa: E402
from qdelay_sitl.config.strict import load_toml  # noqa: E402
from qdelay_sitl.control.params import controller_config_from_dict  # noqa: E402
from qdelay_sitl.sim.runner import RunSpec, run_batch  # noqa: E402


def _merge(a: dict, b: dict) -> dict:
    out = copy.deepcopy(a)
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def main() -> int:
    head = load_toml(resolve_controller_config("robust"))
    sets = {
        "headline": head,
        "headline, estimator off": _merge(head, {"estimator": {"kind": "off"}}),
        "low-gain PD": _merge(head, {"position": {"k1": [0.5] * 3, "k2": [1.0] * 3}}),
        "low-gain adaptive": _merge(head, {"position": {"k1": [0.5] * 3, "k2": [1.0] * 3, "q": [1.0] * 6,
                                                        "omega": 0.1, "k_hat0": 0.05, "adapt_rate": 0.0,
                                                        "adapt_rate_down": 0.0},
                                           "estimator": {"filter_s": 3.0, "apply_filter_s": 0.0}}),
        "low-gain adaptive, est. off": _merge(head, {"position": {"k1": [0.5] * 3, "k2": [1.0] * 3, "q": [1.0] * 6,
                                                                  "omega": 0.1, "k_hat0": 0.05, "adapt_rate": 0.0,
                                                                  "adapt_rate_down": 0.0},
                                                     "estimator": {"kind": "off"}}),
        "thin layer": _merge(head, {"position": {"k1": [1.0] * 3, "k2": [1.0] * 3, "q": [1.0] * 6, "omega": 0.02,
                                                 "k_hat0": 0.5, "adapt_rate": 0.0, "adapt_rate_down": 0.0125},
                                    "estimator": {"filter_s": 2.0, "apply_filter_s": 0.0}}),
    }
    cfg = {k: controller_config_from_dict(v) for k, v in sets.items()}
    plan: list[tuple[str, str, str, dict]] = []
    for h in (0.55, 0.7, 0.85):
        for name in ("headline", "headline, estimator off"):
            plan.append((name, "adaptive", f"table2/0 at {h} s", {"base": "table2/0", "delay_s": h}))
    for name in ("low-gain adaptive", "low-gain adaptive, est. off"):
        plan.append((name, "adaptive", "table2/0 at 0.85 s", {"base": "table2/0", "delay_s": 0.85}))
    plan.append(("low-gain PD", "nominal", "table3/0, exact model, at 0.85 s",
                 {"base": "table3/0", "delay_s": 0.85, "model": "exact"}))
    for row in ("table3/0.4", "table3/variable", "table2/variable"):
        plan.append(("thin layer", "adaptive", row, {"base": row}))
    specs = []
    for name, kind, _, how in plan:
        ov: dict = {}
        if "delay_s" in how:
            ov["delay"] = {"kind": "constant", "delay_s": how["delay_s"]}
        if "model" in how:
            ov["model"] = how["model"]
        s = load_scenario(how["base"], overrides=ov or None)
        specs.append(RunSpec(dataclasses.replace(s, controller=cfg[name]), kind, "position"))
    t0 = time.perf_counter()
    results = run_batch(specs)
    for (name, kind, label, _), r in zip(plan, results, strict=True):
        rmse = "-" if r.diverged else " ".join(f"{v:.3f}" for v in r.rmse_m)
        print(f"{name:28s} ({kind:8s}) {label:34s} {r.outcome or '?':15s} rmse x y z [m]: {rmse}")
    print(f"{len(specs)} runs of 60 s in {time.perf_counter() - t0:.1f} s (one batch)")
    return 0 if np.all([r.t_s.size for r in results]) else 1


if __name__ == "__main__":
    sys.exit(main())
