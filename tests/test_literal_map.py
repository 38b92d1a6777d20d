"""Where the paper's own law holds (qdelay_sitl/tools/literal_map.py): the rule, and the map in reproduce."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from qdelay_sitl.tools.literal_map import choose

pytestmark = pytest.mark.timeout(600)


def test_given_a_grid_then_the_rule_prefers_more_bounded_rows_then_a_smaller_worst_ratio_then_a_softer_switch():
    grid = {"alpha": [1.5, 3.0], "omega": [0.3, 1.0],
            "bounded_rows": [[5, 6], [6, 6]], "worst_ratio_to_paper": [[1.0, 2.0], [2.0, 9.0]]}
    c = choose(grid)
    assert (c["alpha"], c["omega"], c["bounded_rows"]) == (1.5, 1.0, 6)  # 6 rows, ratio 2.0, alpha/omega 1.5
    grid["worst_ratio_to_paper"] = [[1.0, math.nan], [math.nan, math.nan]]
    grid["bounded_rows"] = [[6, 0], [0, 0]]
    assert choose(grid)["alpha"] == 1.5 and choose(grid)["omega"] == 0.3


def test_given_reproduce_with_the_literal_map_then_report_and_results_say_where_the_paper_law_holds(tmp_path):
    out = tmp_path / "res"
    r = subprocess.run([sys.executable, "-m", "qdelay_sitl.cli", "reproduce", "--quick", "--literal-map", "--out",
                        str(out)], capture_output=True, text=True, timeout=560)
    assert r.returncode == 0, r.stderr[-2000:]
    doc = json.loads((out / "results.json").read_text())["literal_map"]
    n = len(doc["rows"])
    for loop in ("position", "attitude"):
        g = doc[loop]
        assert len(g["bounded_rows"]) == len(g["alpha"]) and all(len(r) == len(g["omega"]) for r in g["bounded_rows"])
        assert all(0 <= v <= n for row in g["bounded_rows"] for v in row)
    # the rule's position point holds every delayed row; the paper file's alpha_p = 20 sits between grid rows
    # 12 and 24, neither of which holds them all
    assert doc["position"]["chosen"]["bounded_rows"] == n
    a = doc["position"]["alpha"]
    assert max(doc["position"]["bounded_rows"][a.index(12.0)]) < n
    assert max(doc["position"]["bounded_rows"][a.index(24.0)]) < n
    md = (out / "report.md").read_text()
    assert "where the paper's own law holds" in md and "figures/literal_map.png" in md
    assert (out / "figures" / "literal_map.png").stat().st_size > 10_000
