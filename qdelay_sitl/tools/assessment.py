"""The computed checks of issue 2 (and issue 8's Table 3 z bound) over the adaptive runs of Tables 1-3.

Nothing is hard-coded about outcomes: every statement of :func:`assess` is computed from the results it
is given; one that cannot be computed says "not assessable" and why.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

from qdelay_sitl.sim.results import RunResult
from qdelay_sitl.tools.tables import (
    AXES,
    PAPER_ROWS,
    _fmt,
    _fmt_ratio,
    check_unique,
    delay_on_sort_key,
    row_name,
    row_sort_key,
)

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
    """The statements for the adaptive runs of one ``delay_on``, in the order :func:`assess` documents."""
    prefix = f"adaptive, delay_on={delay_on}"
    ad = {(r.table, r.row): r for r in runs if r.controller == "adaptive"}
    keys = sorted(ad, key=lambda k: (k[0], row_sort_key(*k)))
    div = [row_name(ad[k]) for k in keys if _bad(ad[k])]
    out = [f"{prefix}: rows diverged: {len(div)}/{len(keys)}" + (f" ({_names(div)})" if div else "")]
    out += _assess_cells(prefix, ad, keys)
    out += _assess_growth(prefix, ad)
    out += _assess_beats(prefix, ad, keys, runs)
    out += _assess_table3(prefix, ad, keys)
    return out


def _assess_cells(prefix: str, ad: dict, keys: list) -> list[str]:
    """How many cells are within the band of the paper (or below it), which are above, which diverged."""
    out: list[str] = []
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
    return out


def _assess_growth(prefix: str, ad: dict) -> list[str]:
    """Whether RMSE grows with payload (Table 1) and with delay (Tables 2-3), per axis and in 3-D."""
    out: list[str] = []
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
    return out


def _assess_beats(prefix: str, ad: dict, keys: list, runs: Sequence[RunResult]) -> list[str]:
    """Whether adaptive beats nominal and Lee in every stressed row (payload or delay >= 0.2)."""
    out: list[str] = []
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
    return out


def _assess_table3(prefix: str, ad: dict, keys: list) -> list[str]:
    """Issue 8's Table 3 z bound, and the rows that left the bound through a steady offset."""
    out: list[str] = []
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
    check_unique(results)
    paper_runs = [r for r in results if r.table in PAPER_ROWS]
    groups = sorted({r.delay_on for r in paper_runs if r.controller == "adaptive"}, key=delay_on_sort_key)
    if not groups:
        return ["adaptive: no runs of the paper's Tables 1-3 in these results, nothing to assess"]
    out: list[str] = []
    for delay_on in groups:
        out += _assess_group(delay_on, [r for r in paper_runs if r.delay_on == delay_on])
    return out
