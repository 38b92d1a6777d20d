"""``qdelay-sitl margin``: bisection finds a known boundary; the quick study writes margin.json in the
issue's shape, margin.md and the heat map."""

import json
import subprocess
import sys

import pytest

from qdelay_sitl.tools.margin import CONTROLLERS, FULL_SPLIT_CONTROLLERS, Case, bisect_margins, monte_carlo_draws


def _cases():
    return [Case("adaptive", "robust", "position", 0.0), Case("lee", "robust", "all", 0.7)]


def test_given_a_known_boundary_when_bisecting_then_the_margin_is_the_last_bounded_grid_point():
    boundary = {"adaptive": 0.537, "lee": 0.2}
    calls = []

    def bounded(pairs):
        calls.append(len(pairs))
        return [h <= boundary[c.controller] for c, h in pairs]

    got = bisect_margins(bounded, _cases(), 0.0, 1.5, 0.01)
    assert got[_cases()[0]] == pytest.approx(0.53)
    assert got[_cases()[1]] == pytest.approx(0.20)
    assert len(calls) <= 1 + 8  # both ends at once, then one batch per bisection step (150 grid steps)


def test_given_a_case_bounded_everywhere_or_nowhere_then_the_margin_is_the_interval_end():
    c_all, c_none = _cases()
    got = bisect_margins(lambda pairs: [c is c_all for c, _ in pairs], [c_all, c_none], 0.0, 1.5, 0.01)
    assert got == {c_all: 1.5, c_none: 0.0}


def test_given_a_seed_then_the_monte_carlo_draws_are_reproducible_and_in_range():
    a, b = monte_carlo_draws(50, 3), monte_carlo_draws(50, 3)
    assert a == b
    assert all(0.0 <= d["payload_kg"] <= 0.7 for d in a)
    assert all(d["delay"]["kind"] in ("constant", "paper_variable") for d in a)
    assert all(d["delay"].get("delay_s", 0.0) <= 0.8 for d in a)


@pytest.mark.timeout(600)
def test_given_quick_mode_when_running_margin_then_it_writes_the_issues_json_shape(tmp_path):
    out = subprocess.run([sys.executable, "-m", "qdelay_sitl.cli", "margin", "--quick", "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=580)
    assert out.returncode == 0, out.stderr[-2000:]
    doc = json.loads((tmp_path / "margin.json").read_text())
    assert set(doc) == {"margins", "montecarlo", "mismatch", "wall_s"}
    assert len(doc["margins"]) == len(CONTROLLERS) * 2 * 2 + len(FULL_SPLIT_CONTROLLERS) * 2
    told = {("adaptive", "unknown_delay"): "bound", ("adaptive", "robust"): "measured",
            ("adaptive", "paper"): "none", ("nominal", "robust"): "none", ("lee", "robust"): "none",
            ("adaptive", "measured_full"): "measured", ("adaptive", "unknown_delay_full"): "bound"}
    full = [m for m in doc["margins"] if (m["controller"], m["variant"]) in FULL_SPLIT_CONTROLLERS]
    assert {m["delay_on"] for m in full} == {"all"} and len(full) == len(FULL_SPLIT_CONTROLLERS) * 2
    for m in doc["margins"]:
        assert set(m) == {"controller", "variant", "delay_on", "payload_kg", "margin_s", "delay_info"}
        assert m["delay_info"] == told[m["controller"], m["variant"]]
        assert m["delay_on"] in ("position", "all") and m["payload_kg"] in (0.0, 0.7)
        assert 0.0 <= m["margin_s"] <= 1.5
    assert {(m["controller"], m["variant"]) for m in doc["montecarlo"]} == set(CONTROLLERS)
    for m in doc["montecarlo"]:
        assert set(m) == {"controller", "variant", "runs", "bounded", "rmse_3d_p50_m", "rmse_3d_p95_m",
                          "delay_info"}
        assert m["runs"] == 6 and 0 <= m["bounded"] <= 6
    kinds = {"scale": 1.0, "bias_s": 0.0, "noise_s": 0.0, "offset_s": 0.0}
    assert {m["kind"] for m in doc["mismatch"]} == set(kinds)
    for m in doc["mismatch"]:
        assert set(m) == {"controller", "variant", "delay_s", "kind", "low", "high", "delay_info"}
        assert m["delay_info"] == "measured" and m["low"] <= kinds[m["kind"]] <= m["high"]
    assert doc["wall_s"] > 0.0
    assert (tmp_path / "margin_map.png").stat().st_size > 1000
    md = (tmp_path / "margin.md").read_text()
    assert "## Margins" in md and "Monte Carlo" in md and "## Mismatch" in md
    assert "wall time" in out.stdout
