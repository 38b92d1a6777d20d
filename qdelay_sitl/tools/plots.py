"""PNG figures of runs: 3-D trajectories (like the paper's Figs 3, 5, 6), the delay profile (like Fig 4),
per-axis position error, adaptive gains k_hat_p / k_hat_q (eqs (15), (27)) and rotor speeds over time.

Figures are drawn on matplotlib's Agg canvas directly (``matplotlib.figure.Figure``, no pyplot), so no
window ever opens and no global backend or figure registry is touched. Each function takes a list of
:class:`~qdelay_sitl.sim.results.RunResult` and an output directory, writes one PNG per group of runs (a
paper table and a ``delay_on``; runs outside the paper's tables form a group ``other``) and returns the
paths written. Lines are decimated to at most ``MAX_POINTS`` points (bucket min/max, so the envelope of
chattering signals such as switching gains and rotor speeds survives), figures are small (``DPI``).

Samples of a diverged run whose position error exceeds the divergence bound are not drawn (the line ends
where the run left the bound) so one runaway run does not flatten every other line; its legend entry says
"diverged".
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path

import mpl_toolkits.mplot3d  # noqa: F401  (registers the "3d" projection)
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from qdelay_sitl.sim.metrics import DIVERGENCE_BOUND_M
from qdelay_sitl.sim.results import RunResult
from qdelay_sitl.tools.tables import (
    AXES,
    PAPER_ROWS,
    controller_sort_key,
    delay_on_sort_key,
    row_sort_key,
)

DPI = 100
MAX_POINTS = 2000
#: Desired trajectory in blue as in the paper's figures; runs cycle through the other colours.
DESIRED_COLOR = "tab:blue"
_RUN_COLORS = ("tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:olive",
               "tab:cyan", "tab:gray")
_ROTOR_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red")

_Group = tuple[int, str]  # (table, delay_on); table 0 = not a paper table


# ------------------------------------------------------------------------------------------ helpers


def decimate_indices(y: np.ndarray, max_points: int = MAX_POINTS) -> np.ndarray:
    """Indices (sorted, unique, at most ``max_points``) of the samples of the 1-D series ``y`` to draw.

    The series is cut into ``max_points // 2`` buckets and the minimum and maximum of each are kept, so
    peaks and the envelope of fast oscillations survive. NaN samples are ignored when finding extremes.
    """
    y = np.asarray(y, dtype=float)
    k = y.size
    if max_points < 2:
        raise ValueError(f"max_points must be >= 2, got {max_points}")
    if k <= max_points:
        return np.arange(k)
    n_buckets = max_points // 2
    size = -(-k // n_buckets)  # ceil
    n_buckets = -(-k // size)
    padded = np.full(n_buckets * size, np.nan)
    padded[:k] = y
    buckets = padded.reshape(n_buckets, size)
    nan = np.isnan(buckets)
    lo = np.argmin(np.where(nan, np.inf, buckets), axis=1)
    hi = np.argmax(np.where(nan, -np.inf, buckets), axis=1)
    base = np.arange(n_buckets) * size
    idx = np.unique(np.concatenate([base + lo, base + hi]))
    return idx[idx < k]


def _stride(k: int, max_points: int = MAX_POINTS) -> np.ndarray:
    """Evenly spaced indices including the last sample (for smooth 3-D paths)."""
    if k <= max_points:
        return np.arange(k)
    return np.unique(np.linspace(0, k - 1, max_points).round().astype(int))


def _in_bound(r: RunResult) -> np.ndarray:
    """(K,) mask of samples to draw: finite and within the divergence bound."""
    p = np.asarray(r.p_enu_m, dtype=float)
    ref = np.asarray(r.p_ref_enu_m, dtype=float)
    with np.errstate(invalid="ignore", over="ignore"):
        err = np.linalg.norm(p - ref, axis=1)
    return np.isfinite(err) & (err <= DIVERGENCE_BOUND_M)


def _masked(y: np.ndarray, keep: np.ndarray) -> np.ndarray:
    y = np.array(y, dtype=float)
    y[~keep] = np.nan
    return y


def _label(r: RunResult) -> str:
    name = r.row if r.table in PAPER_ROWS else r.scenario
    if r.table == 1:
        name = f"payload {name} kg"
    elif r.table in (2, 3):
        name = f"delay {name}" + (" s" if name != "variable" else "")
    return name + (" (diverged)" if r.diverged else "")


def _row_key(r: RunResult) -> tuple:
    return (row_sort_key(r.table, r.row), r.scenario)


def _groups(results: Sequence[RunResult]) -> dict[_Group, list[RunResult]]:
    groups: dict[_Group, list[RunResult]] = {}
    for r in results:
        table = r.table if r.table in PAPER_ROWS else 0
        groups.setdefault((table, r.delay_on), []).append(r)
    order = sorted(groups, key=lambda g: (g[0] == 0, g[0], delay_on_sort_key(g[1])))
    return {g: sorted(groups[g], key=_row_key) for g in order}


def _group_name(g: _Group) -> str:
    table, delay_on = g
    return f"{'other' if table == 0 else f'table{table}'}_{delay_on}"


def _group_title(g: _Group) -> str:
    table, delay_on = g
    return f"{'Other runs' if table == 0 else f'Table {table}'}, delay_on = {delay_on}"


def _row_label(r: RunResult) -> str:
    """The row a run belongs to: its paper row, or its scenario for a run outside the paper's tables."""
    return r.row if r.table else r.scenario


def _row_labels(runs: Sequence[RunResult]) -> list[str]:
    """The row labels of ``runs`` in display order (``_row_key``)."""
    return [lab for _, lab in sorted({(_row_key(r), _row_label(r)) for r in runs})]


def _row_colors(runs: Sequence[RunResult]) -> dict[str, str]:
    """One colour per row label, the same in every panel of a figure."""
    return {lab: _RUN_COLORS[i % len(_RUN_COLORS)] for i, lab in enumerate(_row_labels(runs))}


def _color(colors: dict[str, str], r: RunResult) -> str:
    return colors[_row_label(r)]


def _controllers(runs: Sequence[RunResult]) -> list[str]:
    return sorted({r.controller for r in runs}, key=controller_sort_key)


def _per_group(
    results: Sequence[RunResult], out_dir: str | os.PathLike, prefix: str,
    draw: Callable[[_Group, list[RunResult]], Figure],
) -> list[Path]:
    """One figure per group (paper table x ``delay_on``): ``draw(group, runs)``, saved as
    ``<prefix>_<group>.png`` before the next is drawn. Returns the paths written."""
    out_dir = Path(out_dir)
    return [_save(draw(g, runs), out_dir, f"{prefix}_{_group_name(g)}") for g, runs in _groups(results).items()]


def _save(fig: Figure, out_dir: Path, name: str) -> Path:
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{name}.png"
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=DPI)
    return path


def _new_figure(width_in: float, height_in: float, *, top_in: float = 0.6, bottom_in: float = 0.45,
                left_in: float = 0.65, right_in: float = 0.15) -> Figure:
    """A figure with fixed margins [in]. Layout engines (constrained/tight) draw every figure twice to
    measure it; fixed margins keep saving to one draw."""
    fig = Figure(figsize=(width_in, height_in), dpi=DPI)
    fig.subplots_adjust(left=left_in / width_in, right=1.0 - right_in / width_in,
                        bottom=bottom_in / height_in, top=1.0 - top_in / height_in, wspace=0.3, hspace=0.35)
    return fig


def _suptitle(fig: Figure, text: str) -> None:
    """Figure title in the top margin, clear of the panel titles below it."""
    fig.suptitle(text, fontsize=10, y=1.0 - 0.06 / fig.get_figheight(), va="top")


def _style_2d(axes: np.ndarray) -> None:
    for ax in axes.flat:
        ax.tick_params(labelsize=7)
        ax.locator_params(nbins=4)
        ax.grid(alpha=0.3)


def _plot_series(ax, t: np.ndarray, y: np.ndarray, **kw) -> None:
    """Plot with min/max decimation to about two points per pixel column of the panel (<= MAX_POINTS):
    more points than that are invisible and only cost drawing time."""
    width_px = ax.get_position().width * ax.figure.get_figwidth() * DPI
    idx = decimate_indices(y, min(MAX_POINTS, max(200, 2 * int(width_px))))
    ax.plot(t[idx], y[idx], linewidth=0.9, **kw)


# ------------------------------------------------------------------------------------------ figures


def plot_trajectories_3d(results: Sequence[RunResult], out_dir: str | os.PathLike) -> list[Path]:
    """3-D paths like Figs 3, 5, 6: per group, one panel per controller, desired path in blue and one
    line per row. Writes ``traj3d_<group>.png``."""

    def draw(g: _Group, runs: list[RunResult]) -> Figure:
        controllers = _controllers(runs)
        colors = _row_colors(runs)
        fig = _new_figure(4.2 * len(controllers), 4.2, left_in=0.1, right_in=0.45, bottom_in=0.1, top_in=0.55)
        for j, c in enumerate(controllers):
            ax = fig.add_subplot(1, len(controllers), j + 1, projection="3d")
            mine = [r for r in runs if r.controller == c]
            longest = max(mine, key=lambda r: len(r.t_s))
            ref = np.asarray(longest.p_ref_enu_m, dtype=float)
            idx = _stride(len(ref))
            ax.plot(*ref[idx].T, color=DESIRED_COLOR, linewidth=1.6, label="desired")
            for r in mine:
                keep = _in_bound(r)
                p = np.asarray(r.p_enu_m, dtype=float)[keep]
                idx = _stride(len(p))
                ax.plot(*p[idx].T, color=_color(colors, r), linewidth=0.9, label=_label(r))
            ax.set_title(c, fontsize=9)
            ax.set_xlabel("x [m]", fontsize=8)
            ax.set_ylabel("y [m]", fontsize=8)
            ax.set_zlabel("z [m]", fontsize=8)
            ax.tick_params(labelsize=7)
            ax.legend(fontsize=6, loc="upper left")
        _suptitle(fig, f"3-D trajectory (ENU), {_group_title(g)}")
        return fig

    return _per_group(results, out_dir, "traj3d", draw)


def plot_delay_profiles(results: Sequence[RunResult], out_dir: str | os.PathLike) -> list[Path]:
    """Injected delay h(t) of the applied command vs time, like Fig 4: per ``delay_on``, one line per
    distinct delay trace among the delayed scenarios (the first controller in display order is drawn;
    scenarios with identical traces, e.g. Table 2 and 3 rows of one delay, share a line). Writes
    ``delay_<delay_on>.png``; nothing for a ``delay_on`` without delayed runs."""
    out_dir = Path(out_dir)
    paths = []
    for delay_on in sorted({r.delay_on for r in results}, key=delay_on_sort_key):
        first: dict[str, RunResult] = {}
        for r in sorted((r for r in results if r.delay_on == delay_on),
                        key=lambda r: (r.table, _row_key(r), controller_sort_key(r.controller))):
            d = np.asarray(r.delay_s, dtype=float)
            if np.any(d[np.isfinite(d)] > 0.0):
                first.setdefault(r.scenario, r)
        traces: list[tuple[list[str], RunResult]] = []
        for name, r in first.items():
            same = next((tr for tr in traces if np.array_equal(tr[1].t_s, r.t_s)
                         and np.array_equal(tr[1].delay_s, r.delay_s, equal_nan=True)), None)
            if same is None:
                traces.append(([name], r))
            else:
                same[0].append(name)
        if not traces:
            continue
        fig = _new_figure(6.4, 3.2, top_in=0.35)
        ax = fig.add_subplot()
        for i, (names, r) in enumerate(traces):
            _plot_series(ax, np.asarray(r.t_s, dtype=float), np.asarray(r.delay_s, dtype=float),
                         color=_RUN_COLORS[i % len(_RUN_COLORS)], label=", ".join(names))
        ax.set_xlabel("t [s]")
        ax.set_ylabel("delay h(t) [s]")
        ax.set_title(f"Injected delay of the applied command, delay_on = {delay_on}", fontsize=10, y=1.0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
        paths.append(_save(fig, out_dir, f"delay_{delay_on}"))
    return paths


def _grid_over_controllers(
    results: Sequence[RunResult],
    out_dir: Path,
    prefix: str,
    what: str,
    panels: Sequence[tuple[str, Callable[[RunResult, np.ndarray], np.ndarray]]],
    keep: Callable[[RunResult], bool] = lambda r: True,
) -> list[Path]:
    """Per group: a panel row per entry of ``panels`` (label, series function), a column per controller,
    one line per run."""

    def draw(g: _Group, runs: list[RunResult]) -> Figure:
        controllers = _controllers(runs)
        colors = _row_colors(runs)
        fig = _new_figure(3.6 * len(controllers) + 0.3, 1.9 * len(panels) + 0.8)
        axes = fig.subplots(len(panels), len(controllers), sharex=True, squeeze=False)
        for j, c in enumerate(controllers):
            for r in (r for r in runs if r.controller == c):
                t = np.asarray(r.t_s, dtype=float)
                mask = _in_bound(r)
                for i, (_, series) in enumerate(panels):
                    _plot_series(axes[i, j], t, series(r, mask), color=_color(colors, r), label=_label(r))
            axes[0, j].set_title(c, fontsize=9, y=1.0)
            axes[-1, j].set_xlabel("t [s]", fontsize=8)
            axes[0, j].legend(fontsize=6, loc="upper right")
        for i, (ylabel, _) in enumerate(panels):
            axes[i, 0].set_ylabel(ylabel, fontsize=8)
        _style_2d(axes)
        _suptitle(fig, f"{what}, {_group_title(g)}")
        return fig

    return _per_group([r for r in results if keep(r)], out_dir, prefix, draw)


def plot_position_errors(results: Sequence[RunResult], out_dir: str | os.PathLike) -> list[Path]:
    """Per-axis position error p - p_d [m] over time: per group, rows x/y/z, a column per controller.
    Writes ``error_<group>.png``."""

    def axis(i: int) -> Callable[[RunResult, np.ndarray], np.ndarray]:
        def error(r: RunResult, keep: np.ndarray) -> np.ndarray:
            e = np.asarray(r.p_enu_m, dtype=float)[:, i] - np.asarray(r.p_ref_enu_m, dtype=float)[:, i]
            return _masked(e, keep)

        return error

    panels = [(f"e_{a} [m]", axis(i)) for i, a in enumerate(AXES)]
    return _grid_over_controllers(results, Path(out_dir), "error", "Position error (ENU)", panels)


def plot_adaptive_gains(results: Sequence[RunResult], out_dir: str | os.PathLike) -> list[Path]:
    """Switching gains k_hat_p (eq (15)) and k_hat_q (eq (27)) over time for runs that have them (any
    non-zero gain; the baselines log zeros). Writes ``gains_<group>.png``."""

    def has_gains(r: RunResult) -> bool:
        return bool(np.any(np.asarray(r.k_hat_p) != 0.0) or np.any(np.asarray(r.k_hat_q) != 0.0))

    panels = [
        ("k_hat_p", lambda r, m: _masked(r.k_hat_p, m)),
        ("k_hat_q", lambda r, m: _masked(r.k_hat_q, m)),
    ]
    return _grid_over_controllers(results, Path(out_dir), "gains", "Adaptive gains", panels, keep=has_gains)


def plot_rotor_speeds(results: Sequence[RunResult], out_dir: str | os.PathLike) -> list[Path]:
    """Rotor speeds applied to the plant [rad/s] over time: per group, a panel per (row, controller) with
    the four rotors. Writes ``rotors_<group>.png``."""

    def draw(g: _Group, runs: list[RunResult]) -> Figure:
        controllers = _controllers(runs)
        rows = _row_labels(runs)
        fig = _new_figure(3.6 * len(controllers) + 0.3, 1.7 * len(rows) + 0.8)
        axes = fig.subplots(len(rows), len(controllers), sharex=True, sharey=True, squeeze=False)
        used = np.zeros(axes.shape, dtype=bool)
        for r in runs:
            i = rows.index(_row_label(r))
            j = controllers.index(r.controller)
            used[i, j] = True
            ax = axes[i, j]
            t = np.asarray(r.t_s, dtype=float)
            w = np.asarray(r.rotor_speed_rad_s, dtype=float)
            mask = _in_bound(r)
            for k in range(w.shape[1]):
                _plot_series(ax, t, _masked(w[:, k], mask), color=_ROTOR_COLORS[k % len(_ROTOR_COLORS)],
                             label=f"rotor {k + 1}")
            ax.set_title(f"{r.controller}, {_label(r)}", fontsize=8, y=1.0)
        _style_2d(axes)
        for i in range(len(rows)):
            axes[i, 0].set_ylabel("[rad/s]", fontsize=8)
        for j in range(len(controllers)):
            axes[-1, j].set_xlabel("t [s]", fontsize=8)
        for ax in axes[~used]:
            ax.set_visible(False)  # no run of this (row, controller)
        axes[used][0].legend(fontsize=6, ncols=2, loc="upper right")
        _suptitle(fig, f"Rotor speeds, {_group_title(g)}")
        return fig

    return _per_group(results, out_dir, "rotors", draw)


def plot_all(results: Sequence[RunResult], out_dir: str | os.PathLike) -> list[Path]:
    """Every figure of this module; returns all paths written."""
    paths: list[Path] = []
    for fn in (plot_trajectories_3d, plot_delay_profiles, plot_position_errors, plot_adaptive_gains,
               plot_rotor_speeds):
        paths += fn(results, out_dir)
    return paths
