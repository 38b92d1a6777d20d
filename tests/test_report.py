"""results.json, tables beside the paper, computed checks and report.md (qdelay_sitl.tools.report)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from qdelay_sitl.sim.results import RunResult
from qdelay_sitl.tools.report import assess, format_tables, write_report_md, write_results_json

# The paper's Tables 1-3 (Section 4), as the scenarios hand them to the runner.
PAPER = {
    (1, "0"): (0.0267, 0.0388, 0.0325),
    (1, "0.3"): (0.0800, 0.0801, 0.0606),
    (1, "0.7"): (0.1278, 0.1242, 0.1423),
    (2, "0"): (0.0267, 0.0388, 0.0325),
    (2, "0.2"): (0.0570, 0.0829, 0.0844),
    (2, "0.4"): (0.0732, 0.1060, 0.1115),
    (2, "variable"): (0.0701, 0.1122, 0.1228),
    (3, "0"): (0.1278, 0.1242, 0.1423),
    (3, "0.2"): (0.1547, 0.1478, 0.1857),
    (3, "0.4"): (0.2007, 0.1905, 0.2114),
    (3, "variable"): (0.1999, 0.1918, 0.2091),
}
CONTROLLERS = ("adaptive", "nominal", "lee")
# nominal and lee worse than adaptive by a fixed factor in these synthetic runs
FACTOR = {"adaptive": 1.0, "nominal": 1.5, "lee": 2.0}


def make_result(table: int, row: str, controller: str = "adaptive", delay_on: str = "all",
                rmse=None, diverged: bool = False, k: int = 5) -> RunResult:
    t = np.linspace(0.0, 1.0, k)
    p_ref = np.column_stack([1.0 + np.cos(0.5 * t), np.sin(0.5 * t), 2.0 * (1.0 - np.exp(-t))])
    paper = PAPER.get((table, row))
    if rmse is None:
        rmse = tuple(FACTOR[controller] * v for v in paper)
    return RunResult(
        scenario=f"table{table}/{row}", table=table, row=row, controller=controller, delay_on=delay_on,
        t_s=t, p_enu_m=p_ref + 0.01, p_ref_enu_m=p_ref, yaw_rad=np.zeros(k), yaw_ref_rad=np.zeros(k),
        k_hat_p=np.linspace(0.0, 1.0, k), k_hat_q=np.linspace(0.0, 0.5, k),
        rotor_speed_rad_s=np.full((k, 4), 600.0), delay_s=np.full(k, 0.2),
        rmse_m=tuple(float(v) for v in rmse), paper_rmse_m=paper, diverged=diverged,
    )


def full_set(delay_on: str = "all") -> list[RunResult]:
    return [make_result(tb, row, c, delay_on) for (tb, row) in PAPER for c in CONTROLLERS]


def replace(results: list[RunResult], table: int, row: str, controller: str, **kw) -> list[RunResult]:
    out = []
    for r in results:
        if (r.table, r.row, r.controller) == (table, row, controller):
            r = make_result(table, row, controller, r.delay_on, **kw)
        out.append(r)
    return out


# ------------------------------------------------------------------------------------------- json


def test_results_json_has_all_11_rows_by_3_controllers_with_the_summary_shape(tmp_path):
    results = full_set()
    path = write_results_json(results, tmp_path / "sub" / "results.json")
    doc = json.loads(path.read_text())
    assert list(doc) == ["runs"]
    runs = doc["runs"]
    assert len(runs) == 33
    assert runs == [r.summary() for r in results]  # exactly the summaries, in the given order
    assert {(e["table"], e["row"], e["controller"]) for e in runs} == {
        (tb, row, c) for (tb, row) in PAPER for c in CONTROLLERS
    }
    for e in runs:
        assert set(e) == {"scenario", "table", "row", "controller", "delay_on", "rmse_m", "paper_rmse_m",
                          "diverged", "outcome", "rmse_settled_m", "settle_s"}
        assert isinstance(e["scenario"], str) and isinstance(e["row"], str)
        assert isinstance(e["table"], int) and isinstance(e["diverged"], bool)
        assert len(e["rmse_m"]) == 3 and all(isinstance(v, float) for v in e["rmse_m"])
        assert len(e["paper_rmse_m"]) == 3 and all(isinstance(v, float) for v in e["paper_rmse_m"])


def test_results_json_writes_non_finite_rmse_of_a_diverged_run_as_null(tmp_path):
    r = make_result(2, "0.4", rmse=(math.nan, math.inf, 1.0), diverged=True)
    text = write_results_json([r], tmp_path / "results.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    entry = json.loads(text)["runs"][0]
    assert entry["rmse_m"] == [None, None, 1.0] and entry["diverged"] is True


def test_results_json_is_stable_across_writes(tmp_path):
    results = full_set()
    a = write_results_json(results, tmp_path / "a.json").read_text()
    b = write_results_json(results, tmp_path / "b.json").read_text()
    assert a == b and a.endswith("\n")


# ----------------------------------------------------------------------------------------- tables


def test_format_tables_shows_paper_values_beside_ours_with_ratio():
    results = replace(full_set(), 3, "0.4", "adaptive", rmse=(0.4014, 0.1905, 0.2114))
    text = format_tables(results)
    for (_, _), values in PAPER.items():
        for v in values:
            assert f"{v:.4f}" in text
    for table in (1, 2, 3):
        assert f"Table {table}" in text
    assert "0.4014 (2.00)" in text  # ours (ours/paper) for table 3, 0.4 s, x
    # nominal is 1.5x the paper in these runs
    assert "0.1200 (1.50)" in text  # table1/0.3 nominal x = 1.5 * 0.0800


def test_format_tables_one_table_per_delay_on_and_rows_in_paper_order():
    results = full_set("all") + full_set("position")
    text = format_tables(results)
    assert text.count("delay_on = all") == 3 and text.count("delay_on = position") == 3
    block = text.split("Table 2")[1].split("Table 3")[0]
    lines = [ln.split()[0] for ln in block.splitlines()[3:] if ln.strip()]
    assert lines == ["0", "0.2", "0.4", "variable"]


def test_format_tables_marks_a_diverged_run():
    results = replace(full_set(), 2, "0.2", "lee", rmse=(math.nan, math.nan, math.nan), diverged=True)
    text = format_tables(results)
    table2 = text.split("Table 2")[1].split("Table 3")[0].splitlines()
    row = next(ln for ln in table2 if ln.startswith("0.2 "))
    assert row.split()[-1] == "lee" and "nan (-)" in row
    others = [ln for ln in table2[3:] if ln.strip() and not ln.startswith("0.2 ")]
    assert others and all(ln.split()[-1] == "-" for ln in others)


def test_format_tables_markdown_renders_pipe_tables():
    md = format_tables(full_set(), markdown=True)
    assert "### Table 1" in md
    assert "| row | paper x | paper y | paper z | adaptive x |" in md


def test_duplicate_run_is_rejected_with_a_clear_error():
    results = full_set() + [make_result(1, "0")]
    with pytest.raises(ValueError, match="duplicate run 'table1/0'"):
        format_tables(results)


# ----------------------------------------------------------------------------------------- assess


def test_assess_on_runs_matching_the_paper_passes_every_check():
    checks = assess(full_set())
    text = "\n".join(checks)
    assert "adaptive, delay_on=all: rows diverged: 0/11" in checks
    assert "adaptive, delay_on=all: cells within +/-25% of the paper or below it: 33/33" in text
    assert "adaptive, delay_on=all: cells more than 25% above the paper: 0/33" in checks
    assert "table 1 RMSE grows with payload (0 < 0.3 < 0.7): yes in x, y and z" in text
    assert "table 2 RMSE grows with delay (0 < 0.2 < 0.4): yes in x, y and z" in text
    assert "table 3 RMSE grows with delay (0 < 0.2 < 0.4): yes in x, y and z" in text
    # stressed rows: table1 0.3, 0.7; table2 0.2, 0.4, variable; all four of table 3
    assert any("beats nominal" in s and ": yes (9/9 rows by norm, 9/9 by sum" in s for s in checks)


def test_assess_flags_a_divergent_row_and_a_cell_above_25_percent():
    results = replace(full_set(), 2, "0.4", "adaptive", rmse=(math.nan, math.nan, math.nan), diverged=True)
    # table1/0.7 z at 1.3x the paper: above the band; x at 1.2x: inside it
    results = replace(results, 1, "0.7", "adaptive", rmse=(1.2 * 0.1278, 0.1242, 1.3 * 0.1423))
    checks = assess(results)
    text = "\n".join(checks)
    assert "adaptive, delay_on=all: rows diverged: 1/11 (table2/0.4)" in checks
    assert "cells within +/-25% of the paper or below it: 29/33" in text
    above = next(s for s in checks if "more than 25% above" in s)
    assert above.startswith("adaptive, delay_on=all: cells more than 25% above the paper: 1/33")
    assert "table1/0.7 z 0.1850 vs 0.1423 (x1.30)" in above
    assert "cells in diverged or non-finite runs: 3/33" in text
    assert "table 2 RMSE grows with delay (0 < 0.2 < 0.4): not assessable, row(s) diverged: 0.4" in text
    beats = next(s for s in checks if "beats nominal" in s)
    assert ": no (8/9 rows by norm" in beats and "table2/0.4 (adaptive inf vs nominal" in beats


def test_assess_detects_rmse_not_growing_with_payload_and_adaptive_losing_to_nominal():
    results = replace(full_set(), 1, "0.3", "adaptive", rmse=(0.0800, 0.0300, 0.0606))  # y below row 0
    results = replace(results, 3, "0.2", "nominal", rmse=(0.01, 0.01, 0.01))
    checks = assess(results)
    growth = next(s for s in checks if "table 1 RMSE grows" in s)
    assert ": no (grows in x, z; not in y: 0.0388, 0.0300, 0.1242" in growth
    beats = next(s for s in checks if "beats nominal" in s)
    assert ": no (8/9 rows by norm, 8/9 by sum" in beats and "not in table3/0.2" in beats


def test_assess_reports_each_delay_on_separately_and_is_not_hard_coded():
    results = full_set("all") + replace(full_set("position"), 3, "variable", "adaptive",
                                        rmse=(0.5, 0.5, 0.5))
    checks = assess(results)
    assert "adaptive, delay_on=all: cells more than 25% above the paper: 0/33" in checks
    pos = next(s for s in checks if s.startswith("adaptive, delay_on=position: cells more than 25% above"))
    assert pos.split(":")[2].strip().startswith("3/33")


def test_assess_without_nominal_or_rows_says_not_assessable():
    results = [make_result(1, "0"), make_result(1, "0.7")]
    checks = assess(results)
    assert any("not assessable, missing row(s) 0.3" in s for s in checks)
    assert any("beats nominal" in s and "not assessable, no nominal runs" in s for s in checks)
    assert assess([]) == ["adaptive: no runs of the paper's Tables 1-3 in these results, nothing to assess"]


# -------------------------------------------------------------------------------------- report.md


def test_report_md_has_params_tables_checks_figures_and_notes(tmp_path):
    results = replace(full_set(), 2, "0.4", "adaptive", rmse=(1.0, 1.0, 1.0), diverged=True)
    (tmp_path / "fig").mkdir()
    (tmp_path / "fig" / "traj3d_table1_all.png").write_bytes(b"\x89PNG")
    params = {"controller": {"alpha": 2.0, "omega": 0.05}, "physics_dt_s": 0.001, "Q": [1, 1, 1]}
    path = write_report_md(results, tmp_path, params, "The lead's analysis | with a pipe.")
    md = path.read_text()
    assert path == tmp_path / "report.md"
    assert "| controller.alpha | 2.0 |" in md and "| controller.omega | 0.05 |" in md
    assert "| Q | [1, 1, 1] |" in md
    assert "### Table 3" in md and "0.2114" in md
    for s in assess(results):
        assert f"- {s}\n" in md  # verbatim
    assert "![traj3d_table1_all](fig/traj3d_table1_all.png)" in md
    assert md.rstrip().endswith("The lead's analysis | with a pipe.")


def test_report_md_rejects_bad_params_and_writes_nothing(tmp_path):
    with pytest.raises(TypeError, match="params"):
        write_report_md(full_set(), tmp_path, [("alpha", 1.0)], "")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="duplicate"):
        write_report_md(full_set() + [make_result(1, "0")], tmp_path, {}, "")
    assert not (tmp_path / "report.md").exists()


def test_runs_outside_the_paper_tables_get_their_own_table_and_no_checks():
    r = make_result(0, "", rmse=(0.1, 0.2, 0.3))
    r.scenario = "my_hover"
    text = format_tables([r])
    assert "Other runs" in text and "my_hover" in text and "0.3000" in text
    assert "Table 1" not in text
    assert assess([r]) == ["adaptive: no runs of the paper's Tables 1-3 in these results, nothing to assess"]
