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
        "unknown_delay/position", "unknown_delay", "position",
        "Headline, the paper comparison. Told only the delay's bound h_max = 0.8 s, as the paper: the paper's "
        "controller with the thrust-to-acceleration mass estimate (regressor delayed by a fixed h_max / 2 = "
        "0.4 s, a filter growing from 0.15 s to 0.5 s over the first 3 s), a filtered disturbance estimate and "
        "the predictor at a fixed 0.3 s horizon, and a feedback reduction toward delay-robust floor gains driven "
        "by the sliding variable's ringing, all fixed from the "
        "bound, never from a measurement (results are bit for bit the same whatever the plant echoes); the "
        "delay acts on the outer loop's output.",
    ),
    Variant(
        "measured/position", "measured", "position",
        "Extension, MEASURED delay, fault tolerant: the headline's law and estimators with the predictor's "
        "horizon from the plant's delay echo, clipped to the bound and blended half and half with the fixed "
        "0.3 s horizon (bounded on every row with the echo x0.5, x1.5, +-0.1 s or noisy: "
        "benchmarks/delay_faults.py); the delay acts on the outer loop's output.",
    ),
    Variant(
        "robust/position", "robust", "position",
        "Extension, MEASURED delay (the SITL scenarios' default): the same law with the predictor and the "
        "estimator's regressor fed the "
        "plant's per-sample delay echo (which only our plant gives), and the deviations named in robust.toml; "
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
    Variant(
        "measured_full/all", "measured_full", "all",
        "Extension, MEASURED delay, full split: eq (2) as written (the motor commands delayed). Told the plant's "
        "echo of the age of the motor command in force (clipped to h_max = 0.8 s): both loops close on the "
        "rigid-body state predicted at the time the new command takes effect, integrated over the motor "
        "commands in flight on the nominal model (mixer (4), eq (2b) with an estimated J, eq (2a) with the "
        "mass estimate); the reference at t + h. The told age is checked against the delay the body rates "
        "show, a persistently wrong one corrected (control/delay_check.py).",
    ),
    Variant(
        "unknown_delay_full/all", "unknown_delay_full", "all",
        "Full split told only the bound h_max = 0.8 s: the same predictor at a FIXED horizon from the bound, "
        "no measurement reaches it; eq (2) as written (the motor commands delayed).",
    ),
)


def variant_info(variants: tuple[Variant, ...]) -> dict[str, dict]:
    """What each variant's controllers were told about the delay (results.json ``variant_info``)."""
    out = {}
    for v in variants:
        cfg = load_controller_config(v.controller_file)
        told = {c: cfg.with_kind(c).delay_info for c in CONTROLLERS}
        out[v.label] = {"delay_info": told["adaptive"], "delay_info_by_controller": told, "h_max_s": cfg.h_max_s,
                        "controller_file": f"controllers/{v.controller}.toml", "delay_on": v.delay_on}
    return out


def run_variants(
    variants: tuple[Variant, ...] = VARIANTS,
    scenario_names: list[str] | None = None,
    controllers: tuple[str, ...] = CONTROLLERS,
    duration_s: float | None = None,
    progress: bool = False,
    batch=run_batch,
) -> dict[str, list[RunResult]]:
    """Run every (variant, scenario, controller) in one batch (``batch``: the runner's, or the campaign
    engine's on Dask, ``qdelay_sitl.sweep.engine``); results grouped by variant label."""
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
    results = batch(specs, progress=progress)
    out: dict[str, list[RunResult]] = {v.label: [] for v in variants}
    for label, r in zip(labels, results, strict=True):
        r.meta["variant"] = label
        out[label].append(r)
    return out


#: The report's notes after the variants: the extensions beyond the paper and where each controller breaks.
_EXTENSION_NOTES = (
    "## Extension A: thrust-to-acceleration mass estimate",
    "",
    "- Inside its boundary layer the switching term (14) is a linear gain G = alpha k_hat / omega, so a",
    "  weight deficit leaves z offset by g (m/m_hat - 1) / (K1 + G/2) (0.85 m predicted, 0.835 m measured",
    "  on table1/0 with an earlier headline); law (15) does not raise k_hat enough to remove it.",
    "- `laws.mass_estimate` replaces m_hat in eq (5) by the least-squares ratio of the low-passed",
    "  commanded force to the low-passed specific force (the filtered regressor of Slotine & Li's",
    "  composite adaptation, Automatica 25(4) 1989), projected on [0.5, 5] kg, passed through a 0.2 s",
    "  low-pass. With the predictor on, its regressor is the command in force (known from the delay echo),",
    "  not the one just sent, so the delay does not bias it and it can be fast. `kind = \"off\"` is the",
    "  paper's eq (5) exactly (tested bit for bit); it never integrates the tracking error.",
    "",
    "## The headline told only the bound (`unknown_delay.toml`)",
    "",
    "- The paper's premise: h(t) unknown, its bound h_max known. No measured delay reaches this",
    "  controller (tests/test_unknown_delay.py: bit for bit the same flight whatever the plant echoes,",
    "  exact, scaled, biased, noisy or absent). Its delay-dependent parts use one fixed delay taken from",
    "  the bound: the mass estimate's regressor is the command sent h_max / 2 = 0.4 s ago (the worst",
    "  mismatch over [0, h_max] is then 0.4 s, below its 0.5 s filter), the predictor (Extension B) runs",
    "  at a fixed 0.3 s horizon with the fixed gain factor 1 / (1 + (0.3 / 0.6)^2) = 0.8. The rule that",
    "  chose them is in unknown_delay.toml (one parameter at a time, every row bounded, most cells).",
    "- Its mass estimate's filter grows from 0.15 s to 0.5 s over the first 3 s (`filter_start_s`,",
    "  `filter_ramp_s`; the paper has no estimator, so the choice is ours): a least-squares memory that",
    "  grows from the start, so the unknown payload's weight is learnt in about a second, while the",
    "  commands in flight still sit near the trim m_hat g and the unknown delay hardly matters; afterwards",
    "  the estimate is as slow, hence as delay-robust, as with the constant 0.5 s filter it replaced.",
    "  Table 3 z over the whole run fell from 0.25-0.31 m to 0.18-0.23 m (alpha_p 4 -> 3 with it); it is",
    "  0.21-0.25 m with the 0.2 s low-pass before eq (5) that lets Extension D hold every Monte Carlo draw.",
    "- Extension C (not in the paper): a filtered disturbance estimate, the specific force the mass",
    "  estimate leaves unexplained (same filters, same fixed-delay regressor), cancelled in eq (5) within",
    "  1 m/s^2 per axis: the paper's d_p = cos(0.5 t) N is what the fixed-horizon prediction cannot see.",
    "",
    "## Extension B (ours, beyond the paper): delay-compensating predictor on the outer loop",
    "",
    "- The paper treats h(t) as unknown. We measure it: the plant echoes in every state sample the age of",
    "  the command in force when it took effect (wire STATE, version 2; shared SITL clock; a real",
    "  deployment needs synchronised clocks or RTT/2). The in-process runner feeds the law exactly that",
    "  echo, never the delay profile.",
    "- `control/predictor.py` (Smith 1959; Manitius & Olbrot 1979 finite spectrum assignment; Artstein",
    "  1982; Krstic 2009 predictor feedback) predicts p(t+h), v(t+h) from the measured state and the",
    "  commands already sent and not yet in force, on the model p_dd = tau_p / m_est - g e3 (the onboard",
    "  attitude loop is fast, K_1q = 100), and the law compares that with the reference at t + h. With an",
    "  exact model the delay leaves the loop (exact on a double integrator, tested). Before the first",
    "  command lands every command sent is taken as in flight. Its feedback is scheduled on the measured",
    "  delay, 1 / (1 + (h / 0.6 s)^2): a mass-estimate error eps puts about eps g h^2 / 2 into the",
    "  prediction and that part still sees the delay (without the schedule the headline gains kept",
    "  0.9 s bounded without payload and not 0.8 s with 0.7 kg). `kind = \"off\"` is the law without it",
    "  bit for bit (tested; also checked against the previous build's runs).",
    "- Assumptions and limits: outer loop only, adaptive controller only (nominal and Lee fly without",
    "  it); delay constant over the horizon (time-varying delay is re-measured every step); with the",
    "  headline gains the echo must be right within about 10 % at 0.8 s (25 % at 0.4 s; measured on a",
    "  point mass, tests/test_predictor.py). With the delay on all loops (motor commands) this predictor",
    "  stays idle (it predicts tau_p only): the attitude loop breaks there first, see Extension D.",
    "",
    "## Extension D (ours): the full split, predictor feedback on the motor commands in flight",
    "",
    "- `control/motor_predictor.py`: with the motor commands delayed (eq 2 as written), both loops close",
    "  on the rigid-body state predicted at the time the new command takes effect, integrated from the",
    "  measured state over the motor commands in flight (the nominal mixer (4) of the rotor speeds sent,",
    "  eq (2b) with J_hat and C_hat, eq (2a) with the mass estimate), with the reference at t + h. Under a",
    "  changing delay the commands in flight are stretched over the horizon age (1 + rate).",
    "- Two additions the full split needs: the mass estimate's regressor is the thrust in force along the",
    "  measured body z (tau_p's direction is not realised while the attitude lags), and a band-passed",
    "  torque-to-angular-acceleration estimate of J (Table 3's J is 2.35x J_hat: the prediction then",
    "  over-shoots and the loop s^2 + C [1 - (1 - J_hat/J) e^{-sh} (1 + sh)] needs k_2q h (1 - J_hat/J) < ~1).",
    "- `measured_full` is told the plant's echo of the motor command's age (K_1q = 36, K_2q = 8.5; 100 / 10",
    "  diverged on the variable rows); `unknown_delay_full` only the bound: a fixed 0.4 s horizon, so up to",
    "  +-0.4 s of the delay is left in both loops and its gains are low (K_1q = 2.25, K_1p = 0.3 on x, y, no",
    "  switching terms), with an integral of e_1q in eq (21) against d_q and J_hat at the paper's J (an upper",
    "  bound); of Table 3 (payload, d_q) in the full split it holds the 0.2 s row only.",
    "- `measured_full` checks the told age against the delay the body rates show (`control/delay_check.py`,",
    "  an extension): a persistently scaled or biased echo of a steady delay is corrected from the data;",
    "  while the delay changes, the affine correction of the echo (scale, bias) the body rates confirm best",
    "  (benchmarks/delay_faults.py --delay-on all).",
    "",
    "## Where each controller breaks",
    "",
    "- Literal paper gains (`paper.toml`, alpha_p = 20, omega_p = 0.3, K = Q = I): no-delay rows at or",
    "  below the paper in x/y (its switching term is a gain of ~67 inside the layer), but with K_q = I",
    "  the attitude loop is capped near 0.5 rad/s and every row with 0.2 s or more diverges.",
    "- Delay margins: see `qdelay-sitl margin` (margin.md) and the README table for the measured values",
    "  per controller, payload and delay placement. The baselines `nominal` and `lee` share robust.toml's",
    "  position gains / model but fly without the estimator and the predictor.",
    "- Remaining misses of the headline (unknown_delay, tables above): table1/0.3 (x/y ~1.9x, z ~2.7x:",
    "  with the lighter vehicle the paper's d_p = cos(0.5 t) N moves it more, and a fixed horizon counts",
    "  commands as in flight that already acted where the true delay is 0) and table2/variable's z (the",
    "  delay's 0.8 s peaks excite the z loop). Its fixed 0.3 s horizon leaves 0.5 s of a 0.8 s delay in a",
    "  loop whose crossover is near 3 rad/s (margin 0.51 s); lower fixed gains or a 0.4 s horizon held only",
    "  0.6-0.7 s and put 5-17 cells above 1.25x. The response-driven feedback reduction",
    "  (`control/gain_adapt.py`, unknown_delay.toml point 7) keeps the tuned gains while s is calm and falls",
    "  to floor gains (K_1p 0.75, K_2p 1.5) and a 0.8 s regressor delay while s rings: margin 0.96 / 0.94 s",
    "  (0 / 0.7 kg), Monte Carlo 200/200 (threshold 0.12, the estimate's 0.2 s low-pass before eq (5)).",
    "- Start-up: before the first command arrives the plant holds m_hat g, so a 1.9 kg vehicle sinks at",
    "  ~4.6 m/s^2 for h seconds; the estimator learns the mass from that response (the trim is the",
    "  command in force), and the settled tables show what is left after 10 s.",
)


def _setup_notes(wall_s: float, duration_s: float) -> list[str]:
    """The setup and the choices the paper leaves open (run length, initial state, rows, delay, outcomes)."""
    from qdelay_sitl.sim.metrics import SETTLE_S

    return [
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
        "- What each controller is told about the delay: the headline (`unknown_delay`) only its bound",
        "  h_max = 0.8 s (the paper's premise; its fixed horizons come from it), `measured` and `robust` the",
        "  plant's measured delay echo (extensions), `paper`, `nominal` and `lee` nothing. In the full split",
        "  (`delay_on = \"all\"`): `measured_full` the plant's echo of the motor command's age (extension),",
        "  `unknown_delay_full` only the bound h_max = 0.8 s (a fixed horizon from it).",
        "- Baselines: `nominal` = the same controller with du = 0 (no switching term, no adaptation, no",
        "  estimator); `lee` = Lee-Leok-McClamroch SE(3) with the same nominal m_hat and J_hat.",
        "- Deviation named: `desired_rates = \"zero\"` drops eq (17)'s q_dot_d and eq (21)'s q_ddot_d (the",
        "  paper gives no way to compute them from R_d); `finite_difference` (filtered derivative of R_d) is",
        "  implemented and scored no better in the search.",
        f"- Wall time of the whole batch: {wall_s:.1f} s.",
        "",
    ]


def _notes(variants: tuple[Variant, ...], wall_s: float, duration_s: float) -> str:
    """report.md's notes: setup and choices, the variants, the extensions, where each controller breaks."""
    variant_lines = [
        "## Variants",
        "",
        *(f"- `{v.label}`: {v.description} (`configs/controllers/{v.controller}.toml`)" for v in variants),
        "",
    ]
    return "\n".join([*_setup_notes(wall_s, duration_s), *variant_lines, *_EXTENSION_NOTES])


def reproduce(out_dir: Path, quick: bool = False, progress: bool = True, batch=run_batch,
              literal: bool = False) -> dict[str, list[RunResult]]:
    """Run everything, print the tables, write results.json, report.md and figures into ``out_dir``
    (``literal``: also the map of where the paper's own law holds, ``tools/literal_map.py``)."""
    from qdelay_sitl.tools import plots, report
    from qdelay_sitl.tools.literal_map import literal_map, literal_report

    duration = 5.0 if quick else None
    t0 = time.perf_counter()
    # a bad config stops here, nothing written
    by_variant = run_variants(duration_s=duration, progress=progress, batch=batch)
    wall = time.perf_counter() - t0
    out_dir.mkdir(parents=True, exist_ok=True)
    head = VARIANTS[0].label
    headline = by_variant[head]
    report.write_results_json(headline, out_dir / "results.json")
    doc = json.loads((out_dir / "results.json").read_text())
    doc["headline_variant"] = head
    doc["variant_info"] = variant_info(VARIANTS)
    for entry in doc["runs"]:
        entry["delay_info"] = doc["variant_info"][head]["delay_info_by_controller"][entry["controller"]]
    doc["variants"] = {
        label: [{**r.summary(), "delay_info": doc["variant_info"][label]["delay_info_by_controller"][r.controller]}
                for r in rs]
        for label, rs in by_variant.items() if label != head
    }
    if literal:
        doc["literal_map"] = literal_map(duration_s=5.0 if quick else 10.0, batch=batch)
    doc["wall_s"] = round(wall, 2)
    (out_dir / "results.json").write_text(json.dumps(report.json_safe(doc), indent=2, sort_keys=True) + "\n")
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
    if literal:
        extra += literal_report(doc["literal_map"], fig_dir)
    with md.open("a") as fh:
        fh.write("\n".join(extra))
    info = doc["variant_info"]
    for v in VARIANTS:
        print(f"\n=== variant {v.label} [adaptive told: {info[v.label]['delay_info']}; nominal, lee told: none]: "
              f"{v.description}")
        print(report.format_tables(by_variant[v.label]))
    print(f"\n=== variant {head} after settling (not the paper's window)")
    print(report.format_tables(headline, settled=True))
    print("\n" + "\n".join(report.assess(headline)))
    print(f"\nwall time {wall:.1f} s for {sum(len(r) for r in by_variant.values())} runs",
          file=sys.stderr)
    return by_variant
