"""The commanded path of a test flight and how well the true position followed it (pure numpy).

A ``CommandedPath`` is a list of segments in *sim time* ``[t0, t1)``, each a position function of time
(a held setpoint is a constant one); between segments nothing is commanded and no sample counts. The
error is the paper's metric (``qdelay_sitl.sim.metrics.rmse_per_axis``: RMS position error per ENU axis)
of the true position against the commanded one, over the samples inside a segment, after ``since_s``
and outside ``settle_s`` after each segment's start (a step setpoint is a step: what the error of the
first second means is the test's choice, so it is a parameter, 0 by default).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from qdelay_sitl.sim.metrics import rmse_per_axis

PositionFn = Callable[[np.ndarray], np.ndarray]  # t (K,) [s] -> p_enu (K, 3) [m]


def constant(p_enu_m) -> PositionFn:
    p0 = np.asarray(p_enu_m, float).reshape(3)

    def f(t: np.ndarray) -> np.ndarray:
        return np.broadcast_to(p0, (len(t), 3)).copy()

    return f


@dataclass
class Segment:
    t0_s: float
    t1_s: float
    position: PositionFn
    label: str = ""


@dataclass
class CommandedPath:
    """What the test commanded, in sim time (see the module docstring)."""

    segments: list[Segment] = field(default_factory=list)
    source: str = "setpoints"

    def add(self, t0_s: float, t1_s: float, position: PositionFn, label: str = "") -> None:
        if not (math.isfinite(t0_s) and math.isfinite(t1_s) and t1_s >= t0_s):
            raise ValueError(f"segment times must be finite with t1 >= t0, got [{t0_s}, {t1_s})")
        self.segments.append(Segment(float(t0_s), float(t1_s), position, label))

    def __bool__(self) -> bool:
        return bool(self.segments)

    def sample(self, t: np.ndarray, settle_s: float = 0.0) -> np.ndarray:
        """(K, 3) commanded positions at ``t`` [s]; NaN where nothing is commanded or within ``settle_s``
        of a segment's start. A later segment wins where segments overlap."""
        t = np.asarray(t, float)
        out = np.full((len(t), 3), np.nan)
        for s in self.segments:
            m = (t >= s.t0_s + settle_s) & (t < s.t1_s)
            if m.any():
                out[m] = s.position(t[m])
        return out


@dataclass(frozen=True)
class TrackingReport:
    """Tracking error over a window. Positions ENU [m], times sim [s]."""

    rmse_m: tuple[float, float, float]
    rmse_3d_m: float
    max_error_m: float
    t_max_error_s: float
    samples: int
    t_first_s: float
    t_last_s: float
    source: str

    def describe(self) -> str:
        x, y, z = self.rmse_m
        return (f"RMSE x {x:.3f} m, y {y:.3f} m, z {z:.3f} m (3-D {self.rmse_3d_m:.3f} m; max error "
                f"{self.max_error_m:.3f} m at t = {self.t_max_error_s:.2f} s) over {self.samples} samples of "
                f"t = {self.t_first_s:.2f} .. {self.t_last_s:.2f} s against {self.source}")


def tracking_report(t: np.ndarray, p: np.ndarray, p_cmd: np.ndarray, since_s: float = 0.0,
                    source: str = "the commanded path") -> TrackingReport:
    """Error of true positions ``p`` (K, 3) against ``p_cmd`` (K, 3, NaN = not commanded) at ``t`` (K,).

    Raises:
        AssertionError: no commanded sample in the window, or a non-finite true position in it
            (a run that diverged does not track, whatever the RMSE of its other samples).
    """
    t = np.asarray(t, float)
    p = np.asarray(p, float).reshape(-1, 3)
    p_cmd = np.asarray(p_cmd, float).reshape(-1, 3)
    if not (len(t) == len(p) == len(p_cmd)):
        raise ValueError(f"t, p, p_cmd lengths differ: {len(t)}, {len(p)}, {len(p_cmd)}")
    window = np.all(np.isfinite(p_cmd), axis=1) & (t >= since_s)
    if not window.any():
        raise AssertionError(f"no ground-truth sample inside {source} after t = {since_s} s "
                             f"({len(t)} samples, t = {t[0] if len(t) else math.nan:.2f} .. "
                             f"{t[-1] if len(t) else math.nan:.2f} s)")
    bad = window & ~np.all(np.isfinite(p), axis=1)
    if bad.any():
        raise AssertionError(f"non-finite ground truth at t = {t[bad][0]:.3f} s ({int(bad.sum())} samples): "
                             "the flight diverged")
    tw, pw, cw = t[window], p[window], p_cmd[window]
    rmse = rmse_per_axis(pw, cw, tw, float(tw[0]))  # already windowed
    err = np.linalg.norm(pw - cw, axis=1)
    i = int(np.argmax(err))
    return TrackingReport(
        rmse_m=rmse, rmse_3d_m=float(np.sqrt(np.mean(err * err))), max_error_m=float(err[i]),
        t_max_error_s=float(tw[i]), samples=int(len(tw)), t_first_s=float(tw[0]), t_last_s=float(tw[-1]),
        source=source,
    )


def limits(rmse_below: float | Sequence[float]) -> tuple[float, float, float]:
    """``rmse_below`` as per-axis limits [m]: one number for every axis or three (x, y, z)."""
    if isinstance(rmse_below, int | float) and not isinstance(rmse_below, bool):
        lim = (float(rmse_below),) * 3
    else:
        lim = tuple(float(v) for v in rmse_below)
        if len(lim) != 3:
            raise ValueError(f"rmse_below must be a number or (x, y, z), got {rmse_below!r}")
    if not all(v > 0 and math.isfinite(v) for v in lim):
        raise ValueError(f"rmse_below must be positive and finite, got {rmse_below!r}")
    return lim  # type: ignore[return-value]


def check_tracks(report: TrackingReport, rmse_below: float | Sequence[float]) -> TrackingReport:
    """Raise ``AssertionError`` naming each axis over its limit; returns the report otherwise."""
    lim = limits(rmse_below)
    over = [f"{ax} {v:.3f} m >= {L:.3f} m" for ax, v, L in zip("xyz", report.rmse_m, lim, strict=True)
            if not v < L]
    if over:
        raise AssertionError(f"the vehicle did not track: {'; '.join(over)}.\n  {report.describe()}")
    return report
