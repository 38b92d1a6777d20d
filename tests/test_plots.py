"""PNG figures of runs (qdelay_sitl.tools.plots), on tiny synthetic RunResults."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from qdelay_sitl.sim.results import RunResult
from qdelay_sitl.tools import plots

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def make_result(table: int, row: str, controller: str, delay_on: str = "all", k: int = 50,
                delay: float = 0.0, diverge: bool = False) -> RunResult:
    t = np.linspace(0.0, 5.0, k)
    p_ref = np.column_stack([1.0 + np.cos(0.5 * t) - np.exp(-t), np.sin(0.5 * t) - np.exp(-t),
                             2.0 * (1.0 - np.exp(-t)) + np.sin(0.1 * t)])
    p = p_ref + 0.02 * np.sin(3.0 * t)[:, None]
    if diverge:
        p[k // 2:] += np.logspace(0, 6, k - k // 2)[:, None]
        p[-1] = np.nan
    gains = controller == "adaptive"
    delay_s = np.full(k, delay) if row != "variable" else 0.4 + 0.4 * np.sin(t)
    delay_s[0] = np.nan  # nothing arrived yet
    return RunResult(
        scenario=f"table{table}/{row}" if table else "hover", table=table, row=row, controller=controller,
        delay_on=delay_on, t_s=t, p_enu_m=p, p_ref_enu_m=p_ref, yaw_rad=np.zeros(k), yaw_ref_rad=np.zeros(k),
        k_hat_p=np.linspace(0.0, 1.0, k) * gains, k_hat_q=np.linspace(0.0, 0.2, k) * gains,
        rotor_speed_rad_s=600.0 + 20.0 * np.sin(np.outer(t, [1.0, 2.0, 3.0, 4.0])), delay_s=delay_s,
        rmse_m=(0.02, 0.02, 0.02), paper_rmse_m=None, diverged=diverge,
    )


def sample_results() -> list[RunResult]:
    return [
        make_result(1, "0", "adaptive"),
        make_result(1, "0.7", "adaptive"),
        make_result(1, "0.7", "nominal", diverge=True),
        make_result(3, "0.2", "adaptive", delay=0.2),
        make_result(3, "variable", "lee", delay_on="position"),
        make_result(0, "", "adaptive"),
    ]


@pytest.fixture(scope="module")
def drawn(tmp_path_factory):
    """Every figure of sample_results(), drawn once for the module (matplotlib is the slow part)."""
    out = tmp_path_factory.mktemp("figs")
    return out, plots.plot_all(sample_results(), out)


def test_plot_all_returns_exactly_the_pngs_it_wrote(drawn):
    out, paths = drawn
    assert sorted(paths) == sorted(out.glob("*.png"))
    for p in paths:
        data = p.read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 1000


def test_one_figure_per_group_and_kind(drawn):
    _, paths = drawn
    names = {p.name for p in paths}
    # groups: (table 1, all), (table 3, all), (table 3, position), (other runs, all)
    groups = {"table1_all", "table3_all", "table3_position", "other_all"}
    for kind in ("traj3d", "error", "rotors"):
        assert {n for n in names if n.startswith(kind + "_")} == {f"{kind}_{g}.png" for g in groups}
    # the lee-only group has no adaptive gains to show
    assert {n for n in names if n.startswith("gains_")} == {
        f"gains_{g}.png" for g in groups - {"table3_position"}
    }
    assert {n for n in names if n.startswith("delay_")} == {"delay_all.png", "delay_position.png"}


def test_given_no_delayed_run_then_no_delay_figure(tmp_path):
    assert plots.plot_delay_profiles([make_result(1, "0", "adaptive")], tmp_path) == []
    assert list(tmp_path.iterdir()) == []


def test_long_series_are_decimated_to_at_most_max_points_keeping_extremes():
    rng = np.random.default_rng(1)
    y = rng.normal(size=100_000)
    y[12_345] = 50.0
    y[77_777] = -50.0
    y[:10] = np.nan
    idx = plots.decimate_indices(y, plots.MAX_POINTS)
    assert len(idx) <= plots.MAX_POINTS
    assert np.all(np.diff(idx) > 0) and idx[0] >= 0 and idx[-1] < y.size
    assert 12_345 in idx and 77_777 in idx


@settings(max_examples=40, deadline=None)
@given(k=st.integers(1, 5000), max_points=st.integers(2, 3000))
def test_decimation_never_exceeds_the_point_budget(k, max_points):
    y = np.sin(np.arange(k) * 0.37)
    idx = plots.decimate_indices(y, max_points)
    assert min(k, 2) <= len(idx) <= max_points
    assert np.all(np.diff(idx) > 0) and idx[-1] < k
    assert y.argmax() in idx and y.argmin() in idx


def test_plots_module_never_imports_pyplot():
    code = ("import sys, qdelay_sitl.tools.plots; "
            "sys.exit(1 if 'matplotlib.pyplot' in sys.modules else 0)")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
