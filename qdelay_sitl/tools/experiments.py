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

from qdelay_sitl.config.paths import config_file
from qdelay_sitl.config.scenarios import load_scenario, paper_scenario_names
from qdelay_sitl.control.params import load_controller_config
from qdelay_sitl.sim.results import RunResult
from qdelay_sitl.sim.runner import RunSpec, run_batch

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
        "Headline. One parameter set for every row: the paper's controller with the thrust-to-acceleration mass "
        "estimate (extension of eq 5) and the deviations named in robust.toml; the delay acts on the outer "
        "loop's output (tau_p, psi_d), attitude loop and mixer onboard.",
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
    from qdelay_sitl.sim.metrics import SETTLE_S

    lines = [
        "## Setup and choices",
        "",
        f"- Run length {duration_s:g} s (the paper gives none), RK4 at 1 kHz, controller at 1 kHz. The tables",
        "  compare the RMSE over the whole run (the paper's measure); the section after them gives the RMSE",
        f"  over t >= {SETTLE_S:g} s (after the start-up transient), a window the paper does not use.",
        "- Initial state on the trajectory: p_d(0), v_d(0), level, at rest in rotation (the paper gives none).",
        "- Rows read as the paper states them. Section 4.1: row 0 is \"the quadrotor with exact dynamic",
        "  parameters and no external disturbances\"; Section 4.2: Table 2 \"is experimented on the quadrotor",
        "  model without any dynamic uncertainties and disturbances\". Those five rows (table1/0, table2/*)",
        "  fly `model = \"exact\"`: the controller's m_hat, J_hat and C_hat(w) w = w x J w are the plant's",
        "  (1.2 kg). Table 1's payload rows and Table 3 keep the paper's nominal model (m_hat = 1 kg,",
        "  J_hat = 0.01 I, C_hat = 0) against 1.2 kg + payload, with the paper's disturbance.",
        "- Vehicle: configs/vehicles/paper.toml (J scaled linearly with mass from the paper's 1.9 kg value;",
        "  C_T, C_M and rotor limits are ours).",
        "- Delay: newest-arrived command held (zero-order hold); before the first arrival the plant holds",
        "  the controller's trim (m_hat g, level). Variable delay: h(t) = 0.4 (1 - cos(2 pi t / 20)) s.",
        "- Outcomes: a run whose error leaves 10 m is out of the tables; it keeps flying, and is named",
        "  `left the bound` if it stays within 50 m for 5 s (a steady offset, e.g. a payload the baseline",
        "  does not compensate) and `diverged` if it blows up.",
        "- Baselines: `nominal` = the same controller with du = 0 (no switching term, no adaptation, no",
        "  estimator); `lee` = Lee-Leok-McClamroch SE(3) with the same nominal m_hat and J_hat.",
        "- Deviation named: `desired_rates = \"zero\"` drops eq (17)'s q_dot_d and eq (21)'s q_ddot_d (the",
        "  paper gives no way to compute them from R_d); `finite_difference` (filtered derivative of R_d) is",
        "  implemented and scored no better in the search.",
        f"- Wall time of the whole batch: {wall_s:.1f} s.",
        "",
        "## Variants",
        "",
        *(f"- `{v.label}`: {v.description} (`configs/controllers/{v.controller}.toml`)" for v in variants),
        "",
        "## The extension: thrust-to-acceleration mass estimate",
        "",
        "- Inside its boundary layer the switching term (14) is a linear gain G = alpha k_hat / omega, so a",
        "  weight deficit leaves z offset by g (m/m_hat - 1) / (K1 + G/2) (0.85 m predicted, 0.835 m measured",
        "  on table1/0 with the former headline); law (15) does not raise k_hat enough to remove it.",
        "- `laws.mass_estimate` replaces m_hat in eq (5) by the least-squares ratio of the low-passed",
        "  commanded force to the low-passed specific force (the filtered regressor of Slotine & Li's",
        "  composite adaptation, Automatica 25(4) 1989), projected on [0.5, 5] kg, passed through a 1.6 s",
        "  low-pass. `kind = \"off\"` is the paper's eq (5) exactly (tested bit for bit); with the exact model",
        "  it stays within 1 % of m (tested); it never integrates the tracking error.",
        "",
        "## Where each controller breaks, and why cells miss the paper",
        "",
        "- Literal paper gains (`paper.toml`, alpha_p = 20, omega_p = 0.3, K = Q = I): no-delay rows at or",
        "  below the paper in x/y (its switching term is a gain of ~67 inside the layer), but with K_q = I",
        "  the attitude loop is capped near 0.5 rad/s and every row with 0.2 s or more diverges.",
        "- Headline: every row bounded; x/y at or below the paper in Tables 2 and most of Table 3; x/y of",
        "  the 0.3 kg row and z of every payload row 1.7-7x above the paper (tables above).",
        "- Delay margins (constant delay, 60 s bounded, `qdelay-sitl margin`, measured 2026-12-16; see its",
        "  margin.md): outer loop, payload 0 / 0.7 kg: headline 0.46 / 0.41 s, nominal 0.72 / 0 s (with the",
        "  payload it sags out of the bound at any delay: m_hat g holds 1 kg of 1.9), Lee 0.28 / 0.36 s, the",
        "  literal paper gains 0 / 0.04 s (their inner gain of ~67 tolerates no delay). With the delay on all",
        "  loops (motor commands) every controller stays under 0.12 s: the attitude loop's crossover near",
        "  10 rad/s is what breaks. The headline misses the 0.8 s bar; the next items say why.",
        "- The conflict is structural for one parameter set. The paper's disturbance d_p = cos(0.5 t) N is",
        "  0.53 m/s^2 at 1.9 kg; Table 3's 0.13-0.2 m RMS needs |s^2 + C(s) e^{-sh}| of about 2.5 at",
        "  0.5 rad/s, i.e. a loop gain near 10 there, while a loop that stays stable with 0.8 s of delay",
        "  must cross over below about 0.9 rad/s (0.8 w_c < 45 deg of phase a PD can add): from |L| = 10",
        "  at 0.5 rad/s to 1 at 0.9 rad/s needs a slope steeper than -3 (phase < -270 deg). A PD with",
        "  a 0.85 s margin (K1 ~ 0.5, K2 ~ 1) leaves ~0.8 m RMS of disturbance error per axis (measured with",
        "  the exact model: table3/0 settings, 0.757/0.633/0.769 m).",
        "- Search evidence (in-process batched runner, 40 s runs, 9 distinct rows plus margin probes at",
        "  0.45-0.85 s; about 370 parameter sets in 9 batches: K_p, Q_p, alpha, omega, k_hat(0), both",
        "  rates, estimator filters; the scripts' results in issue 8's report): no set had both. Sets with a",
        "  thin boundary layer (omega 0.02-0.03, alpha k_hat ~1, the sliding-mode regime) reach the paper",
        "  in Table 1/3 x/y but chatter at 0.8 s peaks (table2/variable x 0.68-0.76 m, 10x); sets bounded",
        "  at 0.7-0.85 s have 3-9x the paper in every payload row. The estimator itself costs delay margin",
        "  (the loop estimate -> thrust -> delay -> acceleration -> estimate raises the gain near crossover",
        "  by ~1/(1 - G F (1 - e^{-j w h}))): a low-gain set (K1 = 0.5, K2 = 1, alpha k_hat = 0.1) stays",
        "  bounded at 0.85 s in Table 2's setting without it and leaves the bound with it, while without it",
        "  a payload sags the vehicle out of the bound; the headline's own gains bound it near 0.46 s with",
        "  or without the estimator. `benchmarks/headline_evidence.py` prints these runs.",
        "- Start-up: before the first command arrives the plant holds m_hat g, so a 1.9 kg vehicle sinks at",
        "  ~4.6 m/s^2 for h seconds; most of Table 3's z RMSE over the run is that transient (compare the",
        "  settled tables).",
    ]
    return "\n".join(lines)


def reproduce(out_dir: Path, quick: bool = False, progress: bool = True) -> dict[str, list[RunResult]]:
    """Run everything, print the tables, write results.json, report.md and figures into ``out_dir``."""
    from qdelay_sitl.tools import plots, report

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
    extra = ["", f"# Headline variant `{head}` after settling", "",
             report.format_tables(headline, markdown=True, settled=True), "", "# Other variants", ""]
    for v in VARIANTS[1:]:
        rs = by_variant[v.label]
        extra += [f"## Variant `{v.label}`", "", v.description, "", report.format_tables(rs, markdown=True), ""]
        extra += [f"- {line}" for line in report.assess(rs)] + [""]
    with md.open("a") as fh:
        fh.write("\n".join(extra))
    for v in VARIANTS:
        print(f"\n=== variant {v.label}: {v.description}")
        print(report.format_tables(by_variant[v.label]))
    print(f"\n=== variant {head} after settling (not the paper's window)")
    print(report.format_tables(headline, settled=True))
    print("\n" + "\n".join(report.assess(headline)))
    print(f"\nwall time {wall:.1f} s for {sum(len(r) for r in by_variant.values())} runs; wrote {out_dir}",
          file=sys.stderr)
    return by_variant
