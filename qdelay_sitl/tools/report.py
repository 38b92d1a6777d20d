"""Turn :class:`~qdelay_sitl.sim.results.RunResult` lists into artefacts: results.json, text/markdown tables
beside the paper's Tables 1-3, the computed checks of issue 2, and report.md.

No simulation here and nothing hard-coded about outcomes: every statement of :func:`assess` is computed
from the results it is given. The paper's values come from each result's ``paper_rmse_m`` (filled by the
scenario), so this module holds only the paper's table *structure* (which rows exist and what they mean).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from qdelay_sitl.sim.results import RunResult

AXES = ("x", "y", "z")

#: Controllers in display order; any other controller name follows, alphabetically.
CONTROLLER_ORDER = ("adaptive", "nominal", "lee")
#: Delay placements in display order (see issue 2: eq (2) literally, or only the outer loop delayed).
DELAY_ON_ORDER = ("all", "position")

#: Rows of the paper's tables (Section 4) in the paper's order.
PAPER_ROWS: dict[int, tuple[str, ...]] = {
    1: ("0", "0.3", "0.7"),
    2: ("0", "0.2", "0.4", "variable"),
    3: ("0", "0.2", "0.4", "variable"),
}
TABLE_TITLES: dict[int, str] = {
    1: "Table 1: robustness to modelling uncertainties (row = payload [kg], no delay)",
    2: "Table 2: robustness to time-delays (row = delay [s], no payload, no disturbance)",
    3: "Table 3: time-delays with 0.7 kg payload and disturbances (row = delay [s])",
}
#: What the row label of each paper table varies.
_ROW_MEANING = {1: "payload", 2: "delay", 3: "delay"}
#: Payload carried in every row of a table [kg] when the row label is a delay (Section 4.3: Table 3 is
#: "the third case of the first scenario", i.e. the 0.7 kg payload with disturbances).
_TABLE_PAYLOAD_KG = {2: 0.0, 3: 0.7}
#: The paper's variable delay h(t) spans 0-0.8 s with mean 0.4 s (Figure 4).
_VARIABLE_DELAY_MEAN_S = 0.4
#: The growth checks of issue 2: Table 1 over payload 0 < 0.3 < 0.7, Tables 2-3 over delay 0 < 0.2 < 0.4.
_GROWTH_ROWS = {1: ("0", "0.3", "0.7"), 2: ("0", "0.2", "0.4"), 3: ("0", "0.2", "0.4")}
#: Band of issue 2's "done when": within +/-25 % of the paper, or below it.
_BAND = 0.25
#: "payload or delay >= 0.2" rows, in which adaptive must beat nominal and Lee.
_STRESS_THRESHOLD = 0.2
#: Issue 8: Table 3's adaptive z RMSE must not exceed this [m] (the paper's 0.14-0.21 m).
_TABLE3_Z_MAX_M = 0.3


# ----------------------------------------------------------------------------------------------- order


def controller_sort_key(name: str) -> tuple[int, str]:
    """Sort key putting the paper's controller first, then the baselines, then anything else."""
    return (CONTROLLER_ORDER.index(name), "") if name in CONTROLLER_ORDER else (len(CONTROLLER_ORDER), name)


def delay_on_sort_key(name: str) -> tuple[int, str]:
    return (DELAY_ON_ORDER.index(name), "") if name in DELAY_ON_ORDER else (len(DELAY_ON_ORDER), name)


def row_sort_key(table: int, row: str) -> tuple[int, float, str]:
    """Paper order for the paper's rows; otherwise numeric labels ascending, then other labels."""
    rows = PAPER_ROWS.get(table, ())
    if row in rows:
        return (0, float(rows.index(row)), "")
    try:
        return (1, float(row), "")
    except ValueError:
        return (2, 0.0, row)


def row_name(r: RunResult) -> str:
    """``table2/0.4`` for paper rows, the scenario name otherwise."""
    return f"table{r.table}/{r.row}" if r.table in PAPER_ROWS else r.scenario


def _check_unique(results: Sequence[RunResult]) -> None:
    seen: set[tuple] = set()
    for r in results:
        key = (r.scenario, r.table, r.row, r.controller, r.delay_on)
        if key in seen:
            raise ValueError(
                f"duplicate run {r.scenario!r} controller={r.controller!r} delay_on={r.delay_on!r}: "
                "each (scenario, controller, delay_on) may appear once"
            )
        seen.add(key)


# --------------------------------------------------------------------------------------- results.json


def _json_safe(value: object) -> object:
    """JSON has no NaN/inf: map non-finite floats (a diverged run's RMSE) to null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


def _write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def write_results_json(results: Sequence[RunResult], path: str | os.PathLike) -> Path:
    """Write ``{"runs": [r.summary() for r in results]}`` to ``path`` and return the path.

    Runs keep the given order; keys are sorted and indented so that files diff stably. Non-finite numbers
    (possible only in diverged runs) are written as ``null`` because JSON has no NaN. Written atomically
    (temporary file + rename), parent directories are created.
    """
    path = Path(path)
    doc = {"runs": [_json_safe(r.summary()) for r in results]}
    _write_atomic(path, json.dumps(doc, indent=2, sort_keys=True, allow_nan=False) + "\n")
    return path


# --------------------------------------------------------------------------------------------- tables


@dataclass(frozen=True)
class _Table:
    title: str
    header: list[str]
    rows: list[list[str]]


def _fmt(v: float | None) -> str:
    if v is None:
        return "-"
    if not math.isfinite(v):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    return f"{v:.4f}" if abs(v) < 10.0 else f"{v:.4g}"


def _fmt_ratio(ours: float, paper: float | None) -> str:
    if paper is None or paper <= 0.0 or not math.isfinite(ours):
        return "-"
    q = ours / paper
    return f"{q:.2f}" if q < 100.0 else f"{q:.3g}"


def _paper_value(runs: Iterable[RunResult], where: str) -> tuple[float, float, float] | None:
    values = {tuple(float(v) for v in r.paper_rmse_m) for r in runs if r.paper_rmse_m is not None}
    if len(values) > 1:
        raise ValueError(f"{where}: runs disagree on the paper's RMSE: {sorted(values)}")
    return next(iter(values)) if values else None


LEGEND = (
    "RMSE per axis [m]; each controller cell is `ours (ours/paper)`; "
    "`diverged` names the controllers whose run left the bound of metrics.diverged."
)


def _rmse(r: RunResult, settled: bool) -> tuple[float, float, float]:
    if not settled:
        return r.rmse_m
    return r.rmse_settled_m if r.rmse_settled_m is not None else (math.nan,) * 3


def _build_tables(results: Sequence[RunResult], settled: bool = False) -> list[_Table]:
    _check_unique(results)
    tables: list[_Table] = []
    paper_runs = [r for r in results if r.table in PAPER_ROWS]
    for table in sorted({r.table for r in paper_runs}):
        for delay_on in sorted({r.delay_on for r in paper_runs if r.table == table}, key=delay_on_sort_key):
            group = [r for r in paper_runs if r.table == table and r.delay_on == delay_on]
            controllers = sorted({r.controller for r in group}, key=controller_sort_key)
            header = ["row", *(f"paper {a}" for a in AXES)]
            for c in controllers:
                header += [f"{c} {a}" for a in AXES]
            header.append("diverged")
            rows: list[list[str]] = []
            for row in sorted({r.row for r in group}, key=lambda s, t=table: row_sort_key(t, s)):
                cell = {r.controller: r for r in group if r.row == row}
                paper = _paper_value(cell.values(), f"table {table} row {row!r}")
                line = [row, *(_fmt(None if paper is None else paper[i]) for i in range(3))]
                for c in controllers:
                    r = cell.get(c)
                    if r is None:
                        line += ["-", "-", "-"]
                        continue
                    for i in range(3):
                        ours = float(_rmse(r, settled)[i])
                        ratio = _fmt_ratio(ours, None if paper is None else paper[i])
                        line.append(f"{_fmt(ours)} ({ratio})")
                line.append(", ".join(
                    c + (" (left the bound)" if cell[c].outcome == "left the bound" else "")
                    for c in controllers if c in cell and cell[c].diverged) or "-")
                rows.append(line)
            when = ""
            if settled:
                st = sorted({r.settle_s for r in group if r.settle_s is not None})
                when = f", RMSE over t >= {', '.join(f'{v:g}' for v in st) or '?'} s (not the paper's window)"
            tables.append(_Table(f"{TABLE_TITLES[table]}, delay_on = {delay_on}{when}", header, rows))
    others = [r for r in results if r.table not in PAPER_ROWS]
    if others:
        others.sort(key=lambda r: (r.scenario, controller_sort_key(r.controller),
                                   delay_on_sort_key(r.delay_on)))
        header = ["scenario", "controller", "delay_on", *(f"rmse {a}" for a in AXES), "diverged"]
        rows = [
            [r.scenario, r.controller, r.delay_on, *(_fmt(float(v)) for v in r.rmse_m),
             "yes" if r.diverged else "-"]
            for r in others
        ]
        tables.append(_Table("Other runs (not rows of the paper's tables)", header, rows))
    return tables


def _render_text(t: _Table) -> str:
    """Aligned columns: the first (row label) left-aligned, numbers right-aligned."""
    widths = [max([len(h), *(len(row[i]) for row in t.rows)]) for i, h in enumerate(t.header)]

    def line(cells: Sequence[str]) -> str:
        padded = (c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(cells, widths, strict=True)))
        return "  ".join(padded).rstrip()

    return "\n".join([t.title, line(t.header), "  ".join("-" * w for w in widths), *map(line, t.rows)])


def _md_cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _render_md(t: _Table) -> str:
    out = [f"### {t.title}", "", "| " + " | ".join(_md_cell(h) for h in t.header) + " |",
           "|" + "|".join(["---"] + ["---:"] * (len(t.header) - 1)) + "|"]
    out += ["| " + " | ".join(_md_cell(c) for c in row) + " |" for row in t.rows]
    return "\n".join(out)


def format_tables(results: Sequence[RunResult], *, markdown: bool = False, settled: bool = False) -> str:
    """The paper's Tables 1-3 with our RMSE beside the paper's, one table per (paper table, delay_on).

    Rows are the table's row labels (payload or delay); columns are the paper's x, y, z, then for each
    controller its x, y, z cells ``ours (ours/paper)``, and a ``diverged`` column naming the controllers
    whose run diverged. Runs that are not
    rows of the paper's tables follow in a table of their own. Plain text by default (for the terminal),
    GitHub markdown with ``markdown=True``.

    Raises:
        ValueError: a (scenario, controller, delay_on) appears twice, or runs of one row disagree on the
            paper's value.
    """
    tables = _build_tables(results, settled)
    if settled:
        tables = [tb for tb in tables if tb.title.startswith("Table")]
    if not tables:
        return "(no runs)"
    render = _render_md if markdown else _render_text
    return f"{LEGEND}\n\n" + "\n\n".join(render(t) for t in tables)


# --------------------------------------------------------------------------------------------- assess


def _is_stressed(table: int, row: str) -> bool:
    """Whether a paper row has a payload [kg] or a delay [s] of at least 0.2 (issue 2's criterion)."""
    if _ROW_MEANING[table] == "payload":
        try:
            return float(row) >= _STRESS_THRESHOLD
        except ValueError:
            return False
    if _TABLE_PAYLOAD_KG[table] >= _STRESS_THRESHOLD:
        return True
    try:
        return float(row) >= _STRESS_THRESHOLD
    except ValueError:  # "variable": the paper's h(t), mean 0.4 s
        return row == "variable" and _VARIABLE_DELAY_MEAN_S >= _STRESS_THRESHOLD


def _bad(r: RunResult) -> bool:
    return bool(r.diverged) or not all(math.isfinite(float(v)) for v in r.rmse_m)


def _norm(r: RunResult) -> float:
    """3-D RMSE = Euclidean norm of the per-axis RMSE vector (= sqrt(mean ||e||^2)); inf if diverged."""
    return math.inf if _bad(r) else math.sqrt(sum(float(v) ** 2 for v in r.rmse_m))


def _sum(r: RunResult) -> float:
    return math.inf if _bad(r) else sum(float(v) for v in r.rmse_m)


def _names(rows: Iterable[str]) -> str:
    return ", ".join(rows)


def _assess_group(delay_on: str, runs: Sequence[RunResult]) -> list[str]:
    prefix = f"adaptive, delay_on={delay_on}"
    ad = {(r.table, r.row): r for r in runs if r.controller == "adaptive"}
    keys = sorted(ad, key=lambda k: (k[0], row_sort_key(*k)))
    out: list[str] = []

    div = [row_name(ad[k]) for k in keys if _bad(ad[k])]
    out.append(f"{prefix}: rows diverged: {len(div)}/{len(keys)}" + (f" ({_names(div)})" if div else ""))

    n = n_ok = n_below = 0
    above: list[str] = []
    in_bad = 0
    for k in keys:
        r = ad[k]
        if r.paper_rmse_m is None:
            continue
        for i, axis in enumerate(AXES):
            n += 1
            ours, paper = float(r.rmse_m[i]), float(r.paper_rmse_m[i])
            if _bad(r):
                in_bad += 1
            elif ours <= (1.0 + _BAND) * paper:
                n_ok += 1
                n_below += ours < (1.0 - _BAND) * paper
            else:
                ratio = _fmt_ratio(ours, paper)
                above.append(f"{row_name(r)} {axis} {_fmt(ours)} vs {_fmt(paper)} (x{ratio})")
    out.append(
        f"{prefix}: cells within +/-25% of the paper or below it: {n_ok}/{n}"
        f" ({n_below} of them more than 25% below)"
    )
    out.append(f"{prefix}: cells more than 25% above the paper: {len(above)}/{n}"
               + (f" ({'; '.join(above)})" if above else ""))
    out.append(f"{prefix}: cells in diverged or non-finite runs: {in_bad}/{n}")

    for table, rows in _GROWTH_ROWS.items():
        what = _ROW_MEANING[table]
        claim = f"{prefix}: table {table} RMSE grows with {what} ({' < '.join(rows)})"
        missing = [row for row in rows if (table, row) not in ad]
        if len(missing) == len(rows):
            continue  # table not run in this group: nothing to state
        if missing:
            out.append(f"{claim}: not assessable, missing row(s) {_names(missing)}")
            continue
        bad = [row for row in rows if _bad(ad[table, row])]
        if bad:
            out.append(f"{claim}: not assessable, row(s) diverged: {_names(bad)}")
            continue
        series = [[float(ad[table, row].rmse_m[i]) for row in rows] for i in range(3)]
        grows = [all(a < b for a, b in zip(s, s[1:], strict=False)) for s in series]
        norms = [_norm(ad[table, row]) for row in rows]
        norm_grows = all(a < b for a, b in zip(norms, norms[1:], strict=False))
        if all(grows):
            out.append(f"{claim}: yes in x, y and z")
        else:
            not_axes = "; ".join(
                f"{AXES[i]}: {', '.join(_fmt(v) for v in series[i])}" for i in range(3) if not grows[i]
            )
            yes_axes = [AXES[i] for i in range(3) if grows[i]]
            out.append(
                f"{claim}: no (grows in {', '.join(yes_axes) or 'no axis'}; not in {not_axes};"
                f" 3-D RMSE {'grows' if norm_grows else 'does not grow'})"
            )

    stressed = [k for k in keys if _is_stressed(*k)]
    for base_name in ("nominal", "lee"):
        base = {(r.table, r.row): r for r in runs if r.controller == base_name}
        claim = (f"{prefix}: beats {base_name} (lower 3-D RMSE = norm of the per-axis RMSE) in every row with "
                 f"payload or delay >= {_STRESS_THRESHOLD}")
        if not stressed:
            continue
        compared = [k for k in stressed if k in base]
        missing = [row_name(ad[k]) for k in stressed if k not in base]
        lost = [k for k in compared if not _norm(ad[k]) < _norm(base[k])]
        by_sum = sum(_sum(ad[k]) < _sum(base[k]) for k in compared)
        if not compared:
            out.append(f"{claim}: not assessable, no {base_name} runs of these rows")
            continue
        verdict = "yes" if not lost and not missing else "no"
        text = (f"{claim}: {verdict} ({len(compared) - len(lost)}/{len(compared)} rows by norm,"
                f" {by_sum}/{len(compared)} by sum of per-axis RMSE)")
        if lost:
            text += "; not in " + "; ".join(
                f"{row_name(ad[k])} (adaptive {_fmt(_norm(ad[k]))} vs {base_name} {_fmt(_norm(base[k]))})"
                for k in lost
            )
        if missing:
            text += f"; no {base_name} run for {_names(missing)}"
        out.append(text)
    t3 = [k for k in keys if k[0] == 3]
    if t3:
        z = [(row_name(ad[k]), math.inf if _bad(ad[k]) else float(ad[k].rmse_m[2])) for k in t3]
        over = [f"{n} {_fmt(v)}" for n, v in z if not v <= _TABLE3_Z_MAX_M]
        out.append(f"{prefix}: Table 3 z RMSE <= {_TABLE3_Z_MAX_M} m in every row: "
                   f"{'yes' if not over else 'no'} (z: {', '.join(f'{n} {_fmt(v)}' for n, v in z)})")
    left = [row_name(ad[k]) for k in keys if ad[k].outcome == "left the bound"]
    if left:
        out.append(f"{prefix}: rows that left the bound through a steady offset (not blown up): {_names(left)}")
    return out


def assess(results: Sequence[RunResult]) -> list[str]:
    """Computed statements about the adaptive controller against issue 2's acceptance criteria.

    For each ``delay_on`` present among the adaptive runs of Tables 1-3: the rows that diverged; how many
    cells are within +/-25 % of the paper or below it, and which are above; whether RMSE grows with
    payload (Table 1: 0 < 0.3 < 0.7) and with delay (Tables 2 and 3: 0 < 0.2 < 0.4), per axis; and
    whether adaptive beats nominal in every row with payload or delay >= 0.2 (every Table 3 row carries
    0.7 kg; "variable" has mean 0.4 s), by the 3-D RMSE (norm of the per-axis RMSE, a diverged run
    counting as infinite), with the count by the sum of per-axis RMSE beside it.

    Nothing is hard-coded: a statement that cannot be computed says "not assessable" and why.
    """
    _check_unique(results)
    paper_runs = [r for r in results if r.table in PAPER_ROWS]
    groups = sorted({r.delay_on for r in paper_runs if r.controller == "adaptive"}, key=delay_on_sort_key)
    if not groups:
        return ["adaptive: no runs of the paper's Tables 1-3 in these results, nothing to assess"]
    out: list[str] = []
    for delay_on in groups:
        out += _assess_group(delay_on, [r for r in paper_runs if r.delay_on == delay_on])
    return out


# -------------------------------------------------------------------------------------------- report.md


def _flatten(d: dict, prefix: str = "") -> list[tuple[str, object]]:
    items: list[tuple[str, object]] = []
    for key, value in d.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict) and value:
            items += _flatten(value, f"{name}.")
        else:
            items.append((name, value))
    return items


def _fmt_param(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return value
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_fmt_param(v) for v in value) + "]"
    if hasattr(value, "tolist"):  # numpy arrays and scalars
        return _fmt_param(value.tolist())
    return repr(value)


def write_report_md(
    results: Sequence[RunResult],
    out_dir: str | os.PathLike,
    params: dict,
    notes: str,
    *,
    figures: Sequence[str | os.PathLike] | None = None,
) -> Path:
    """Write ``out_dir/report.md`` and return its path.

    Sections: the parameter set used (``params``, nested dicts flattened to dotted keys, as a table), the
    tables of :func:`format_tables` in markdown, the statements of :func:`assess` verbatim, the figures
    (``figures``, or every PNG under ``out_dir`` when None; linked relative to ``out_dir``), and
    ``notes`` (the analysis text, verbatim).
    """
    if not isinstance(params, dict):
        raise TypeError(f"params must be a dict, got {type(params).__name__}")
    if not isinstance(notes, str):
        raise TypeError(f"notes must be a str, got {type(notes).__name__}")
    out_dir = Path(out_dir)
    tables = format_tables(results, markdown=True)  # validates before anything is written
    checks = assess(results)
    figs = sorted(out_dir.rglob("*.png")) if figures is None else [Path(f) for f in figures]

    controllers = sorted({r.controller for r in results}, key=controller_sort_key)
    lines = [
        "# qdelay-sitl: reproduction of the paper's Tables 1-3",
        "",
        f"{len(results)} runs; controllers: {', '.join(controllers) or '-'}; "
        f"delay_on: {', '.join(sorted({r.delay_on for r in results}, key=delay_on_sort_key)) or '-'}.",
        "",
        "## Parameters",
        "",
        "| parameter | value |",
        "|---|---|",
        *(f"| {_md_cell(k)} | {_md_cell(_fmt_param(v))} |" for k, v in _flatten(params)),
        "",
        "## Results",
        "",
        tables,
        "",
        "## Checks",
        "",
        "Computed from the runs above by `qdelay_sitl.tools.report.assess`:",
        "",
        *(f"- {s}" for s in checks),
        "",
        "## Figures",
        "",
    ]
    if figs:
        for f in figs:
            try:
                rel = f.resolve().relative_to(out_dir.resolve()).as_posix()
            except ValueError:
                rel = f.resolve().as_posix()
            lines += [f"![{f.stem}]({rel})", ""]
    else:
        lines += ["(none)", ""]
    lines += ["## Notes", "", notes.rstrip() or "(none)", ""]
    path = out_dir / "report.md"
    _write_atomic(path, "\n".join(lines))
    return path
