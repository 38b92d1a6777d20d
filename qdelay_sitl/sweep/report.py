"""A campaign's summary (``summary.json``) and report (``report.md``, ``report.png``): per controller, the
fraction of runs that stayed bounded and the percentiles of the 3-D RMSE of the bounded runs, overall and
along each axis that takes more than one value. Pure but for ``write_report``."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

PERCENTILES = (10, 50, 90)


def _axis_value(axis: str, row: dict):
    if axis == "delay":
        t = json.loads(row["delay"])
        return t["delay_s"] if t.get("kind") == "constant" else row["delay"]
    return row[axis]


def _stats(rows: list[dict]) -> dict:
    ok = [r for r in rows if r["status"] == "ok"]
    bounded = [r for r in ok if r["outcome"] == "bounded"]
    out = {"runs": len(rows), "failed": len(rows) - len(ok), "bounded": len(bounded),
           "left_the_bound": sum(r["outcome"] == "left the bound" for r in ok),
           "diverged": sum(r["outcome"] == "diverged" for r in ok),
           "bounded_fraction": round(len(bounded) / len(ok), 6) if ok else None}
    for col, name in (("rmse_3d_m", "rmse_3d"), ("rmse_settled_3d_m", "rmse_settled_3d")):
        vals = np.array([r[col] for r in bounded if r[col] is not None and math.isfinite(r[col])])
        for p in PERCENTILES:
            out[f"{name}_p{p}_m"] = float(np.percentile(vals, p)) if vals.size else None
    return out


def summarise(rows: list[dict], camp, n_runs: int) -> dict:
    """Counts, and ``_stats`` per controller overall and per controller and value along each varied axis."""
    from qdelay_sitl.sweep.campaign import code_version

    labels = [c.label for c in camp.controllers]
    by_c = {c: [r for r in rows if r["controller"] == c] for c in labels}
    axes = {}
    for axis, values in camp.axes.items():
        if len(values) < 2:
            continue
        entries = []
        for c in labels:
            groups: dict = {}
            for r in by_c[c]:
                groups.setdefault(_axis_value(axis, r), []).append(r)
            entries += [{"controller": c, "value": v, **_stats(g)} for v, g in groups.items()]
        axes[axis] = entries
    return {
        "campaign": camp.name, "code_version": code_version(), "runs": n_runs, "recorded": len(rows),
        "ok": sum(r["status"] == "ok" for r in rows), "failed": sum(r["status"] == "failed" for r in rows),
        "missing": n_runs - len(rows), "controllers": {c: _stats(by_c[c]) for c in labels}, "axes": axes,
        "errors": sorted({r["error"] for r in rows if r["status"] == "failed"})[:20],
    }


def _f(v) -> str:
    return "-" if v is None else f"{v:.3f}"


def report_md(summary: dict, png: str | None) -> str:
    s = summary
    lines = [f"# Campaign `{s['campaign']}`", "",
             f"{s['recorded']}/{s['runs']} runs recorded ({s['ok']} ok, {s['failed']} failed, {s['missing']} "
             f"missing), code {s['code_version']}. Bounded = the position error stayed within the scenario's "
             "bound for the whole run; RMSE percentiles over the bounded runs.", "",
             "| controller | runs | bounded | left the bound | diverged | failed | 3-D RMSE p10 / p50 / p90 [m] |"
             " settled p50 [m] |", "|---|---:|---:|---:|---:|---:|---|---:|"]
    for c, st in s["controllers"].items():
        lines.append(f"| {c} | {st['runs']} | {st['bounded']} | {st['left_the_bound']} | {st['diverged']} | "
                     f"{st['failed']} | {_f(st['rmse_3d_p10_m'])} / {_f(st['rmse_3d_p50_m'])} / "
                     f"{_f(st['rmse_3d_p90_m'])} | {_f(st['rmse_settled_3d_p50_m'])} |")
    if png:
        lines += ["", f"![bounded fraction and RMSE along each axis]({png})"]
    for axis, entries in s["axes"].items():
        values = list(dict.fromkeys(e["value"] for e in entries))
        lines += ["", f"## Along `{axis}`: bounded fraction, 3-D RMSE p50 [m]", "",
                  f"| controller | {' | '.join(str(v) for v in values)} |", "|---|" + "---:|" * len(values)]
        for c in s["controllers"]:
            cells = {e["value"]: e for e in entries if e["controller"] == c}
            row = [f"{_f(cells[v]['bounded_fraction'])}, {_f(cells[v]['rmse_3d_p50_m'])}" if v in cells else "-"
                   for v in values]
            lines.append(f"| {c} | {' | '.join(row)} |")
    if s["errors"]:
        lines += ["", "## Errors of failed runs", "", *(f"- `{e}`" for e in s["errors"])]
    return "\n".join(lines) + "\n"


def report_png(summary: dict, path: Path) -> Path | None:
    """Per varied axis, two panels: bounded fraction and the RMSE p50 (p10-p90 band) per controller."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    axes = summary["axes"]
    if not axes:
        return None
    fig = Figure(figsize=(4.6 * len(axes), 7.0))
    FigureCanvasAgg(fig)
    for j, (axis, entries) in enumerate(axes.items()):
        values = list(dict.fromkeys(e["value"] for e in entries))
        numeric = all(isinstance(v, int | float) for v in values)
        xs = {v: (v if numeric else i) for i, v in enumerate(values)}
        top, bottom = fig.add_subplot(2, len(axes), j + 1), fig.add_subplot(2, len(axes), len(axes) + j + 1)
        for c in summary["controllers"]:
            es = sorted((e for e in entries if e["controller"] == c), key=lambda e: xs[e["value"]])
            x = [xs[e["value"]] for e in es]
            top.plot(x, [e["bounded_fraction"] if e["bounded_fraction"] is not None else np.nan for e in es], "o-",
                     label=c)
            mid = [np.nan if e["rmse_3d_p50_m"] is None else e["rmse_3d_p50_m"] for e in es]
            lo = [np.nan if e["rmse_3d_p10_m"] is None else e["rmse_3d_p10_m"] for e in es]
            hi = [np.nan if e["rmse_3d_p90_m"] is None else e["rmse_3d_p90_m"] for e in es]
            (line,) = bottom.plot(x, mid, "o-", label=c)
            bottom.fill_between(x, lo, hi, color=line.get_color(), alpha=0.15)
        for ax in (top, bottom):
            if not numeric:
                ax.set_xticks(range(len(values)), [str(v)[:18] for v in values], rotation=20)
            ax.grid(alpha=0.3)
        top.set_ylim(-0.05, 1.05)
        top.set_title(axis)
        bottom.set_xlabel(axis)
        bottom.set_yscale("log")
        if j == 0:
            top.set_ylabel("bounded fraction")
            bottom.set_ylabel("3-D RMSE of bounded runs [m]\n(p50, band p10-p90)")
            top.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    return path


def write_report(summary: dict, rows: list[dict], out: Path) -> Path:
    del rows
    png = report_png(summary, out / "report.png")
    md = out / "report.md"
    md.write_text(report_md(summary, png.name if png else None))
    return md
