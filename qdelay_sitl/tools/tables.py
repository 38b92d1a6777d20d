"""The paper's Tables 1-3 beside our RMSE (text or markdown) and the display order of controllers, delay
placements and rows; used by the report, the plots and the experiments.

The paper's values come from each result's ``paper_rmse_m`` (filled by the scenario), so this module holds
only the paper's table *structure* (which rows exist and what they mean).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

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


# --------------------------------------------------------------------------------------------------- order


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


def check_unique(results: Sequence[RunResult]) -> None:
    seen: set[tuple] = set()
    for r in results:
        key = (r.scenario, r.table, r.row, r.controller, r.delay_on)
        if key in seen:
            raise ValueError(
                f"duplicate run {r.scenario!r} controller={r.controller!r} delay_on={r.delay_on!r}: "
                "each (scenario, controller, delay_on) may appear once"
            )
        seen.add(key)


# -------------------------------------------------------------------------------------------------- tables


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
    check_unique(results)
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
