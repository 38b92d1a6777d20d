"""Where the paper's own law is bounded: a map over the values the paper leaves open (issue 20, item 4).

The paper fixes K = Q = I in both loops and asks only alpha > 1 (Section 3); alpha, omega (the boundary
layer of the switching term), gamma and the adaptation rates are open. ``controllers/paper.toml`` picked
alpha_p = 20, omega_p = 0.3 once, by a grid search on the no-delay rows, and every delayed row then
diverges. This module maps, on the six delayed rows of Tables 2-3 (outer-loop delay, as the paper
comparison flies), how many rows the paper's law keeps bounded at each grid point:

  - the position loop's (alpha_p, omega_p), with K_p = Q_p = I, no estimator and no predictor (the
    paper's law), flown with a fast attitude loop (the headline's K_1q = 100 I, K_2q = 10 I: with the
    literal K_q = Q_q = I even plain PD leaves the bound at zero delay, ``control-notes.md``);
  - the attitude loop's (alpha_q, omega_q) at the literal K_q = Q_q = I, with the position loop at the
    point the rule below chose (so the attitude reading is mapped on its own).

The rule (stated, not a corner that fails): the point bounded on the most delayed rows; ties go to the
smallest worst-cell ratio to the paper, then to the smallest switching gain alpha / omega. Runs are
``DURATION_S`` long (the literal file diverged within ~2 s at 0.2 s; 10 s tells bounded from not).
"""

from __future__ import annotations

import dataclasses
import math

from qdelay_sitl.config.scenarios import load_scenario, resolve_controller_config
from qdelay_sitl.control.params import load_controller_config
from qdelay_sitl.sim.runner import RunSpec, run_batch

ROWS = ("table2/0.2", "table2/0.4", "table2/variable", "table3/0.2", "table3/0.4", "table3/variable")
ALPHAS = (1.5, 3.0, 6.0, 12.0, 24.0)
OMEGAS = (0.05, 0.3, 1.0, 3.0)
DURATION_S = 10.0


def _grid(loop: str, cfg, base: dict, batch) -> dict:
    """Fly every (alpha, omega) of ``loop`` on every row; the map as lists (alpha major)."""
    specs, keys = [], []
    for a in ALPHAS:
        for w in OMEGAS:
            c = dataclasses.replace(cfg, **{loop: dataclasses.replace(getattr(cfg, loop), alpha=a, omega=w)})
            for n in ROWS:
                specs.append(RunSpec(dataclasses.replace(base[n], controller=c), "adaptive", "position"))
                keys.append((a, w))
    runs = batch(specs)
    bounded = [[0] * len(OMEGAS) for _ in ALPHAS]
    worst = [[0.0] * len(OMEGAS) for _ in ALPHAS]
    for (a, w), r in zip(keys, runs, strict=True):
        i, j = ALPHAS.index(a), OMEGAS.index(w)
        if not r.diverged:
            bounded[i][j] += 1
            worst[i][j] = max(worst[i][j], max(x / p for x, p in zip(r.rmse_m, r.paper_rmse_m, strict=True)))
    worst = [[v if bounded[i][j] else math.nan for j, v in enumerate(row)] for i, row in enumerate(worst)]
    return {"alpha": list(ALPHAS), "omega": list(OMEGAS), "bounded_rows": bounded, "worst_ratio_to_paper": worst}


def choose(grid: dict) -> dict:
    """The rule of the module docstring: the chosen (alpha, omega) and what it scored."""
    best = None
    for i, a in enumerate(grid["alpha"]):
        for j, w in enumerate(grid["omega"]):
            n, r = grid["bounded_rows"][i][j], grid["worst_ratio_to_paper"][i][j]
            key = (-n, r if math.isfinite(r) else math.inf, a / w)
            if best is None or key < best[0]:
                best = (key, {"alpha": a, "omega": w, "bounded_rows": n, "worst_ratio_to_paper": r})
    return best[1]


def literal_map(duration_s: float = DURATION_S, batch=run_batch) -> dict:
    """Both maps, the rule's choices and what they were flown with (results.json's ``literal_map``)."""
    paper = load_controller_config(resolve_controller_config("paper"))
    fast_attitude = load_controller_config(resolve_controller_config("unknown_delay")).attitude
    base = {n: load_scenario(n, overrides={"duration_s": duration_s}) for n in ROWS}
    position = _grid("position", dataclasses.replace(paper, attitude=fast_attitude), base, batch)
    chosen_p = choose(position)
    at_p = dataclasses.replace(paper.position, alpha=chosen_p["alpha"], omega=chosen_p["omega"])
    attitude = _grid("attitude", dataclasses.replace(paper, position=at_p), base, batch)
    return {
        "rows": list(ROWS), "duration_s": duration_s, "delay_on": "position", "delay_info": "none",
        "rule": "most delayed rows bounded; then the smallest worst-cell ratio to the paper; then the smallest "
                "alpha / omega",
        "position": {**position, "chosen": chosen_p,
                     "flown_with": "paper.toml's position loop (K_p = Q_p = I, rate 1) with the headline's "
                                   "attitude gains (K_1q = 100 I, K_2q = 10 I)"},
        "attitude": {**attitude, "chosen": choose(attitude),
                     "flown_with": "paper.toml's attitude loop (K_q = Q_q = I) with the position loop at the "
                                   "chosen (alpha_p, omega_p)"},
        "paper_toml": {"alpha_p": paper.position.alpha, "omega_p": paper.position.omega,
                       "alpha_q": paper.attitude.alpha, "omega_q": paper.attitude.omega},
    }


def literal_map_md(doc: dict, png: str) -> list[str]:
    """report.md's section on the literal configuration and where the paper's law holds."""
    p, q, lit = doc["position"], doc["attitude"], doc["paper_toml"]
    cp, cq = p["chosen"], q["chosen"]

    def table(g: dict) -> list[str]:
        head = "| alpha \\ omega | " + " | ".join(f"{w:g}" for w in g["omega"]) + " |"
        lines = [head, "|---" * (len(g["omega"]) + 1) + "|"]
        for i, a in enumerate(g["alpha"]):
            cells = [f"{n}/{len(doc['rows'])}" + (f" ({r:.1f}x)" if math.isfinite(r) else "")
                     for n, r in zip(g["bounded_rows"][i], g["worst_ratio_to_paper"][i], strict=True)]
            lines.append(f"| {a:g} | " + " | ".join(cells) + " |")
        return lines

    n = len(doc["rows"])
    return [
        "", "# The literal configuration: where the paper's own law holds", "",
        f"`paper.toml` flies alpha_p = {lit['alpha_p']:g}, omega_p = {lit['omega_p']:g}, alpha_q = "
        f"{lit['alpha_q']:g}, omega_q = {lit['omega_q']:g}: chosen once on the no-delay rows, they leave every "
        "delayed row. The paper leaves these values open (it asks only alpha > 1). Each cell below is the number "
        f"of the {n} delayed rows ({', '.join(doc['rows'])}; {doc['duration_s']:g} s runs, delay on the outer "
        "loop, told nothing about the delay) the paper's law keeps inside the 10 m bound, and the worst "
        "bounded cell's RMSE over the paper's (over these short runs the start transient dominates it: a "
        "ranking, not a comparison with the paper's 60 s figures; bounded for them is not bounded for 60 s).",
        "",
        f"Rule: {doc['rule']}.", "", f"![literal map]({png})", "",
        f"## Position loop ({p['flown_with']})", "", *table(p), "",
        f"Chosen: alpha_p = {cp['alpha']:g}, omega_p = {cp['omega']:g}: {cp['bounded_rows']}/{n} rows bounded.", "",
        f"## Attitude loop ({q['flown_with']})", "", *table(q), "",
        f"Chosen: alpha_q = {cq['alpha']:g}, omega_q = {cq['omega']:g}: {cq['bounded_rows']}/{n} rows bounded.", "",
    ]


def literal_map_png(doc: dict, path) -> object:
    """Two heat maps (bounded rows per grid point), the chosen points marked."""
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8.0, 3.2), dpi=110)
    fig.subplots_adjust(left=0.08, right=0.9, bottom=0.17, top=0.84, wspace=0.3)
    n = len(doc["rows"])
    for k, loop in enumerate(("position", "attitude")):
        g = doc[loop]
        ax = fig.add_subplot(1, 2, k + 1)
        grid = np.array(g["bounded_rows"], float)
        im = ax.imshow(grid, origin="lower", aspect="auto", vmin=0, vmax=n, cmap="viridis")
        ax.set_xticks(range(len(g["omega"])), [f"{w:g}" for w in g["omega"]])
        ax.set_yticks(range(len(g["alpha"])), [f"{a:g}" for a in g["alpha"]])
        for i in range(grid.shape[0]):
            for j in range(grid.shape[1]):
                ax.text(j, i, f"{int(grid[i, j])}", ha="center", va="center", fontsize=7,
                        color="white" if grid[i, j] < n / 2 else "black")
        c = g["chosen"]
        ax.scatter([g["omega"].index(c["omega"])], [g["alpha"].index(c["alpha"])], marker="s", s=220,
                   facecolors="none", edgecolors="red")
        sub = "p" if loop == "position" else "q"
        ax.set_xlabel(f"omega_{sub}", fontsize=8)
        ax.set_ylabel(f"alpha_{sub}", fontsize=8)
        ax.set_title(f"{loop} loop: delayed rows bounded (of {n})", fontsize=9)
    fig.colorbar(im, ax=fig.axes, fraction=0.03)
    fig.suptitle("The paper's law over its open values (red: the rule's choice)", fontsize=10)
    FigureCanvasAgg(fig)
    fig.savefig(path)
    return path


def literal_report(doc: dict, fig_dir) -> list[str]:
    """Write the figure into ``fig_dir`` and return report.md's section."""
    literal_map_png(doc, fig_dir / "literal_map.png")
    return literal_map_md(doc, "figures/literal_map.png")
