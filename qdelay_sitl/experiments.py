"""The paper's experiments: every row of Tables 1-3 for every controller and parameter variant, one batch.

A *variant* is a controller parameter file plus where the delay acts. ``reproduce`` runs all 11 rows x
3 controllers x every variant in a single batched kernel call, writes the headline variant to
``results.json["runs"]`` (11 x 3 entries) and the others under ``results.json["variants"]``, and writes
report.md (all variants) and figures (headline variant).
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from qdelay_sitl.config_paths import config_file
from qdelay_sitl.control.params import load_controller_config
from qdelay_sitl.results import RunResult
from qdelay_sitl.runner import RunSpec, run_batch
from qdelay_sitl.scenarios import load_scenario, paper_scenario_names

CONTROLLERS = ("adaptive", "nominal", "lee")


@dataclass(frozen=True)
class Variant:
    """A parameter file (``controllers/<controller>.toml``, through the config layers) and where the delay acts."""

    label: str
    controller: str
    delay_on: str
    description: str

    @property
    def controller_file(self) -> Path:
        return config_file(f"controllers/{self.controller}.toml")


VARIANTS = (
    Variant(
        "robust/position", "robust", "position",
        "Headline. One parameter set that keeps every row bounded (three deviations, named in robust.toml); "
        "the delay acts on the outer loop's output (tau_p, psi_d), attitude loop and mixer onboard.",
    ),
    Variant(
        "paper/all", "paper", "all",
        "The paper literally: K = Q = I, laws (15)/(27) at rate 1, eq (2) with the motor commands delayed.",
    ),
    Variant(
        "paper/position", "paper", "position",
        "The paper's gains with the delay on the outer loop only.",
    ),
    Variant(
        "robust/all", "robust", "all",
        "The robust set with eq (2) literally (motor commands delayed).",
    ),
)


def run_variants(
    variants: tuple[Variant, ...] = VARIANTS,
    scenario_names: list[str] | None = None,
    controllers: tuple[str, ...] = CONTROLLERS,
    duration_s: float | None = None,
    progress: bool = False,
) -> dict[str, list[RunResult]]:
    """Run every (variant, scenario, controller) in one batch; results grouped by variant label."""
    names = scenario_names or paper_scenario_names()
    overrides = {"duration_s": duration_s} if duration_s else None
    base = {n: load_scenario(n, overrides=overrides) for n in names}
    specs, labels = [], []
    for v in variants:
        cfg = load_controller_config(v.controller_file)
        for n in names:
            scen = dataclasses.replace(base[n], controller=cfg)
            for c in controllers:
                specs.append(RunSpec(scen, c, v.delay_on))
                labels.append(v.label)
    results = run_batch(specs, progress=progress)
    out: dict[str, list[RunResult]] = {v.label: [] for v in variants}
    for label, r in zip(labels, results, strict=True):
        r.meta["variant"] = label
        out[label].append(r)
    return out


def _notes(variants: tuple[Variant, ...], wall_s: float, duration_s: float) -> str:
    lines = [
        "## Setup and choices",
        "",
        f"- Run length {duration_s:g} s (the paper gives none), RK4 at 1 kHz, controller at 1 kHz, RMSE over the",
        "  whole run at 100 Hz samples. Initial state on the trajectory: p_d(0), v_d(0), level, at rest in",
        "  rotation (the paper gives none; starting at rest off the trajectory's velocity adds a transient",
        "  that alone exceeds Table 1's row 0).",
        "- Vehicle: configs/vehicles/paper.toml (true unloaded 1.2 kg, payloads 0.3/0.7 kg, J scaled",
        "  linearly with mass from the paper's 1.9 kg value; C_T, C_M and rotor limits are ours).",
        "- Delay: newest-arrived command held (zero-order hold); before the first arrival the plant holds",
        "  the controller's trim (m_hat g, level). Variable delay: h(t) = 0.4 (1 - cos(2 pi t / 20)) s.",
        "- Baselines: `nominal` = the same controller with du = 0 (no switching term, no adaptation);",
        "  `lee` = Lee-Leok-McClamroch SE(3) with the same nominal m_hat and J_hat.",
        f"- Wall time of the whole batch: {wall_s:.1f} s.",
        "",
        "## Variants",
        "",
        *(f"- `{v.label}`: {v.description} (`configs/controllers/{v.controller}.toml`)" for v in variants),
        "",
        "## What we found, and why cells miss the paper",
        "",
        "- With the paper's gains literally (K = Q = I), the attitude loop is slow: P_q from",
        "  A_q^T P + P A_q = -I gives s_q = 0.5 e_q + e_q_dot, so however large the switching gain the",
        "  attitude error decays at about 0.5 rad/s, no faster than the position loop it must serve.",
        "  Without delay that still tracks (variant paper/*: Table 1 x/y below the paper, z 1.7-2.5x above);",
        "  with 0.2 s or more on the loop the cascade loses its phase margin and diverges, for the adaptive",
        "  controller and the du = 0 baseline alike (Lee, with its own faster gains, survives some rows).",
        "- The payload is the other limit. Law (15) raises k_hat_p while s^T s_dot >= 0 and lowers it at",
        "  the same rate while s^T s_dot < 0; along this periodic trajectory the two phases balance, so",
        "  k_hat_p stalls below what m - m_hat needs (alpha_p k_hat_p ~ 8.8 m/s^2 at 1.9 kg) unless",
        "  alpha_p is large (paper variant: alpha_p = 20), and a large alpha_p k_hat_p / omega_p is exactly",
        "  the high gain the delayed rows cannot tolerate. The headline set therefore uses a wide boundary",
        "  layer and the Section 5 rate extension (0.18 up, 0.0125 down): k_hat_p ratchets up, the gain",
        "  stays low, every row stays bounded and x/y reach the paper in Tables 2-3, but the z error decays",
        "  only like 1/k_hat_p (table3/0.4: 3.6 m at 12 s, 2.5 m at 60 s, 1.7 m at 168 s in a 180 s run).",
        "  That z error is the price of bounded delayed rows with this law; we found no single parameter set",
        "  that has both.",
        "- Search evidence (in-process runner, 40-60 s runs, delay_on = position): about 1,100 grid points",
        "  (alpha, omega, k_hat(0), adapt rates, K_q), then 400 random sets on the four hardest rows and",
        "  ~430 local refinements on all rows (attitude K_q, Q_p, alpha, omega, k_hat(0), both rates, K_p).",
        "  No set kept the 0.4 s and variable rows bounded with K_q = I; none with alpha_p k_hat_p / omega_p",
        "  much above ~5; the best K_p = I set is the headline; letting K_p = 2.8 I as well would lower z",
        "  by about a third (not used: one more deviation).",
        "- Longer runs (checked once, in-process): the headline set stays bounded over 180 s on all nine",
        "  distinct rows (z RMSE over 180 s 0.73-2.44 m); the literal paper set stays bounded over 120 s",
        "  without delay (table1/0: z 0.056 m, table1/0.7: z 0.253 m).",
    ]
    return "\n".join(lines)


def reproduce(out_dir: Path, quick: bool = False, progress: bool = True) -> dict[str, list[RunResult]]:
    """Run everything, print the tables, write results.json, report.md and figures into ``out_dir``."""
    from qdelay_sitl import plots, report

    duration = 5.0 if quick else None
    t0 = time.perf_counter()
    by_variant = run_variants(duration_s=duration, progress=progress)  # a bad config stops here, nothing written
    wall = time.perf_counter() - t0
    out_dir.mkdir(parents=True, exist_ok=True)
    head = VARIANTS[0].label
    headline = by_variant[head]
    report.write_results_json(headline, out_dir / "results.json")
    doc = json.loads((out_dir / "results.json").read_text())
    doc["headline_variant"] = head
    doc["variants"] = {
        label: json.loads(json.dumps({"runs": [r.summary() for r in rs]}, default=str))["runs"]
        for label, rs in by_variant.items() if label != head
    }
    doc["wall_s"] = round(wall, 2)
    (out_dir / "results.json").write_text(json.dumps(report._json_safe(doc), indent=2, sort_keys=True) + "\n")
    fig_dir = out_dir / "figures"
    fig_dir.mkdir(exist_ok=True)
    figs = plots.plot_all(headline, fig_dir)
    duration_s = headline[0].t_s[-1] + (headline[0].t_s[1] - headline[0].t_s[0])
    params = load_controller_config(VARIANTS[0].controller_file).as_dict()
    md = report.write_report_md(headline, out_dir, params, _notes(VARIANTS, wall, duration_s), figures=figs)
    extra = ["", "# Other variants", ""]
    for v in VARIANTS[1:]:
        rs = by_variant[v.label]
        extra += [f"## Variant `{v.label}`", "", v.description, "", report.format_tables(rs, markdown=True), ""]
        extra += [f"- {line}" for line in report.assess(rs)] + [""]
    with md.open("a") as fh:
        fh.write("\n".join(extra))
    for v in VARIANTS:
        print(f"\n=== variant {v.label}: {v.description}")
        print(report.format_tables(by_variant[v.label]))
    print(f"\nwall time {wall:.1f} s for {sum(len(r) for r in by_variant.values())} runs; wrote {out_dir}",
          file=sys.stderr)
    return by_variant
