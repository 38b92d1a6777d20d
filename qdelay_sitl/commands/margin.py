"""``qdelay-sitl margin --out DIR [--quick]``: delay margins, delay x payload map and Monte Carlo of every
controller (``qdelay_sitl.tools.margin``); writes margin.json, margin.md and the heat-map PNG, prints wall time."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from qdelay_sitl.commands.sweep import add_cluster_options

# Monte-Carlo draws per controller: each is a run of the batch (its delay and applied command per step,
# 16 B a step: 2000 draws of 60 s at 1 kHz are 1.9 GB a controller)
MAX_MC_RUNS = 2000


def add_parser(sub: argparse._SubParsersAction) -> None:
    from qdelay_sitl.cli_args import integer

    p = sub.add_parser("margin", help="delay margins, delay x payload map and Monte Carlo of every controller")
    p.add_argument("--out", type=Path, default=Path("results/margin"), help="output directory")
    p.add_argument("--quick", action="store_true", help="8 s runs, coarse grids, 6 Monte-Carlo draws (smoke test)")
    p.add_argument("--mc-runs", type=integer(min=1, max=MAX_MC_RUNS),
                   help=f"Monte-Carlo draws per controller (default 200, at most {MAX_MC_RUNS})")
    p.add_argument("--seed", type=integer(min=0, max=2**63 - 1), help="Monte-Carlo seed (default 8)")
    add_cluster_options(p)
    p.set_defaults(func=_run)


def heat_map_png(maps: dict, path: Path) -> Path:
    """One panel per controller: 3-D RMSE [m] over (payload, delay), log colour scale; a cell that left
    the bound is marked ``o`` (steady offset) or ``x`` (diverged)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import LogNorm
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4.2 * len(maps), 4.2))
    FigureCanvasAgg(fig)
    finite = [v for m in maps.values() for v in np.ravel(m["rmse_3d_m"]) if math.isfinite(v)]
    norm = LogNorm(vmin=max(min(finite, default=0.01), 1e-3), vmax=max(max(finite, default=1.0), 0.02))
    im = None
    for ax_i, ((kind, variant), m) in enumerate(maps.items()):
        ax = fig.add_subplot(1, len(maps), ax_i + 1)
        grid = np.where(np.isfinite(m["rmse_3d_m"]), m["rmse_3d_m"], np.nan)
        im = ax.imshow(grid, origin="lower", aspect="auto", norm=norm, cmap="viridis",
                       extent=(-0.5, len(m["payloads_kg"]) - 0.5, -0.5, len(m["delays_s"]) - 0.5))
        for i in range(len(m["delays_s"])):
            for j in range(len(m["payloads_kg"])):
                o = m["outcome"][i][j]
                if o != "bounded":
                    ax.text(j, i, "x" if o == "diverged" else "o", ha="center", va="center", color="red",
                            fontsize=11, fontweight="bold")
        ax.set_xticks(range(len(m["payloads_kg"])), [f"{p:g}" for p in m["payloads_kg"]])
        ax.set_yticks(range(len(m["delays_s"])), [f"{h:g}" for h in m["delays_s"]])
        ax.set_xlabel("payload [kg]")
        if ax_i == 0:
            ax.set_ylabel("constant delay on the outer loop [s]")
        ax.set_title(f"{kind} ({variant})")
    if im is not None:
        fig.colorbar(im, ax=fig.axes, label="3-D RMSE [m]  (x diverged, o left the 10 m bound)")
    fig.savefig(path, dpi=110)
    return path


def _told_md(doc: dict) -> list[str]:
    """What each controller is told about the delay, and the measured-delay mismatch ranges."""
    return ["", "## What each controller is told about the delay", "",
            *dict.fromkeys(f"- {m['controller']} ({m['variant']}): {m['delay_info']}"
                           for m in doc["margins"]), "",
            "## Mismatch: the bounded range of the delay a measured-delay controller is told", "",
            "Constant delay on the outer loop, Table 3's setting (0.7 kg unknown, the paper's disturbance); "
            "told = scale * echo + bias_s + offset_s + noise (sd noise_s); low/high bisected on each side of exact.",
            "", "| controller | variant | delay [s] | kind | low | high |", "|---|---|---:|---|---:|---:|",
            *(f"| {m['controller']} | {m['variant']} | {m['delay_s']:g} | {m['kind']} | {m['low']:g} | "
              f"{m['high']:g} |" for m in doc.get("mismatch", []))]


def _map_md(out: dict, png: str) -> list[str]:
    """The delay x payload map: the figure and one 3-D RMSE table per controller."""
    lines = ["", "## Delay x payload map (delay on the outer loop)", "", f"![heat map]({png})", ""]
    for (kind, variant), m in out["map"].items():
        lines += [f"### {kind} ({variant}): 3-D RMSE [m]", "",
                  "| delay [s] \\ payload [kg] | " + " | ".join(f"{p:g}" for p in m["payloads_kg"]) + " |",
                  "|---|" + "---:|" * len(m["payloads_kg"])]
        for i, h in enumerate(m["delays_s"]):
            cells = []
            for j in range(len(m["payloads_kg"])):
                o, v = m["outcome"][i][j], m["rmse_3d_m"][i, j]
                cells.append(f"{v:.3f}" if o == "bounded" else ("left" if o == "left the bound" else "div"))
            lines.append(f"| {h:g} | " + " | ".join(cells) + " |")
        lines.append("")
    return lines


def margin_md(out: dict, png: str) -> str:
    doc = out["margin_json"]
    s = out["settings"]
    lines = [
        "# Delay margins (beyond the paper)",
        "",
        f"Margins: payload 0 in Table 2's setting (exact model, no disturbance), payload 0.7 kg in Table 3's "
        f"(payload unknown to the controller, m_hat = 1 kg, the paper's disturbance); map and Monte Carlo in "
        f"Section 4.3's setting with the payload varied (m_hat = 1 kg against 1.2 kg + payload, disturbance). "
        f"Section 4 trajectory, {s.duration_s:g} s runs at 1 kHz, in-process batched runner. Bounded = "
        f"position error within 10 m for the whole run. Margin = largest constant delay bounded, by "
        f"bisection on [{s.lo_s:g}, {s.hi_s:g}] s to {1e3 * s.resolution_s:g} ms.",
        f"{out['runs']} runs, wall time {doc['wall_s']:.1f} s.",
        "",
        "## Margins [s]",
        "",
        "| controller | variant | delay on | payload 0 kg | payload 0.7 kg |",
        "|---|---|---|---:|---:|",
    ]
    by = {(m["controller"], m["variant"], m["delay_on"], m["payload_kg"]): m["margin_s"] for m in doc["margins"]}
    for kind, variant, delay_on in dict.fromkeys((m[0], m[1], m[2]) for m in by):
        label = "outer loop (position)" if delay_on == "position" else "all loops (motor commands)"
        lines.append(f"| {kind} | {variant} | {label} | {by[kind, variant, delay_on, 0.0]:.2f} | "
                     f"{by[kind, variant, delay_on, 0.7]:.2f} |")
    lines += [
        "",
        f"## Monte Carlo ({s.mc_runs} seeded draws per controller, seed {s.seed}, delay on the outer loop)",
        "",
        "Payload uniform 0-0.7 kg; half the draws a constant delay uniform 0-0.8 s, half the paper's "
        "time-varying profile (0-0.8 s) with a period uniform 10-30 s; disturbance phase uniform. Percentiles "
        "over the bounded runs.",
        "",
        "| controller | variant | runs | bounded | left the bound | diverged | 3-D RMSE p50 [m] | p95 [m] |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for m in doc["montecarlo"]:
        d = out["mc_detail"][f"{m['controller']}/{m['variant']}"]
        f = lambda v: "-" if v is None else f"{v:.3f}"  # noqa: E731
        lines.append(f"| {m['controller']} | {m['variant']} | {m['runs']} | {m['bounded']} | "
                     f"{d['left_the_bound']} | {d['diverged']} | {f(m['rmse_3d_p50_m'])} | {f(m['rmse_3d_p95_m'])} |")
    lines += _told_md(doc)
    lines += _map_md(out, png)
    return "\n".join(lines)


def _run(args: argparse.Namespace) -> int:
    import dataclasses

    from qdelay_sitl.output import check_out_dir, staged
    from qdelay_sitl.tools.margin import Settings, run_study

    settings = Settings.quick() if args.quick else Settings()
    if args.mc_runs is not None:
        settings = dataclasses.replace(settings, mc_runs=args.mc_runs)
    if args.seed is not None:
        settings = dataclasses.replace(settings, seed=args.seed)
    files = ("margin.json", "margin.md", "margin_map.png")
    out_dir = check_out_dir(args.out, "--out", files=files)
    from qdelay_sitl.sweep.engine import batches

    with staged(out_dir, "--out", owned=files) as tmp, batches(args.scheduler, args.workers) as batch:
        out = run_study(settings, progress=lambda msg: print(msg, file=sys.stderr), batch=batch)
        doc = out["margin_json"]
        (tmp / "margin.json").write_text(json.dumps(doc, indent=2) + "\n")
        png = heat_map_png(out["map"], tmp / "margin_map.png")
        (tmp / "margin.md").write_text(margin_md(out, png.name) + "\n")
    for m in doc["margins"]:
        print(f"margin {m['controller']:8s} {m['variant']:13s} [{m['delay_info']}] delay_on={m['delay_on']:8s} "
              f"payload={m['payload_kg']:.1f} kg: {m['margin_s']:.2f} s")
    for m in doc["montecarlo"]:
        print(f"montecarlo {m['controller']:8s} {m['variant']:13s} [{m['delay_info']}]: "
              f"{m['bounded']}/{m['runs']} bounded, "
              f"3-D RMSE p50 {m['rmse_3d_p50_m']} m, p95 {m['rmse_3d_p95_m']} m")
    for m in doc.get("mismatch", []):
        print(f"mismatch {m['controller']:8s} {m['variant']:6s} delay={m['delay_s']:.1f} s {m['kind']:8s}: "
              f"bounded {m['low']:g} .. {m['high']:g}")
    print(f"wall time {doc['wall_s']:.1f} s for {out['runs']} runs; wrote {out_dir}")
    return 0
