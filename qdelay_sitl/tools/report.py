"""Turn :class:`~qdelay_sitl.sim.results.RunResult` lists into artefacts: results.json and report.md (the
parameters, the tables of ``tables.py``, the checks of ``assessment.py``, the figures, the notes).

No simulation here and nothing hard-coded about outcomes. ``format_tables`` and ``assess`` are importable
from here too (the report's two computed sections).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from pathlib import Path

from qdelay_sitl.sim.results import RunResult
from qdelay_sitl.tools.assessment import assess
from qdelay_sitl.tools.tables import _md_cell, controller_sort_key, delay_on_sort_key, format_tables

__all__ = ["assess", "format_tables", "json_safe", "write_report_md", "write_results_json"]



# -------------------------------------------------------------------------------------------- results.json


def json_safe(value: object) -> object:
    """JSON has no NaN/inf: map non-finite floats (a diverged run's RMSE) to null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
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
    doc = {"runs": [json_safe(r.summary()) for r in results]}
    _write_atomic(path, json.dumps(doc, indent=2, sort_keys=True, allow_nan=False) + "\n")
    return path


# ----------------------------------------------------------------------------------------------- report.md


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


def _figure_lines(figs: Sequence[Path], out_dir: Path) -> list[str]:
    """Markdown image links, relative to ``out_dir`` where the figure is inside it."""
    if not figs:
        return ["(none)", ""]
    lines: list[str] = []
    for f in figs:
        try:
            rel = f.resolve().relative_to(out_dir.resolve()).as_posix()
        except ValueError:
            rel = f.resolve().as_posix()
        lines += [f"![{f.stem}]({rel})", ""]
    return lines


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
    lines += _figure_lines(figs, out_dir)
    lines += ["## Notes", "", notes.rstrip() or "(none)", ""]
    path = out_dir / "report.md"
    _write_atomic(path, "\n".join(lines))
    return path
