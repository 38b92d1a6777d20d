"""Tracking metrics of one run: per-axis position RMSE (Tables 1-3 of the paper) and the divergence test.

Pure numpy, no I/O. Positions are ENU [m], times in seconds.

What the paper leaves open: Section 4 reports "RMS position error" per axis but states neither the run
duration nor the averaging window (whether the initial transient from the start state onto
``p_d(0)`` is included). We choose the whole run by default (``t_start_s = 0``); a later window can be
asked for explicitly and must then be stated beside the numbers it produced.
"""

from __future__ import annotations

import numpy as np

#: Position error norm [m] beyond which a run counts as diverged. The Section 4 trajectory stays within
#: about 3 m of the origin, so a 10 m error is far outside any bounded (UUB) tracking behaviour.
DIVERGENCE_BOUND_M = 10.0


def _positions(p: np.ndarray, p_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(p, dtype=float)
    p_ref = np.asarray(p_ref, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"p must have shape (K, 3), got {p.shape}")
    if p_ref.shape != p.shape:
        raise ValueError(f"p_ref must have the shape of p {p.shape}, got {p_ref.shape}")
    return p, p_ref


def rmse_per_axis(
    p: np.ndarray, p_ref: np.ndarray, t: np.ndarray, t_start_s: float = 0.0
) -> tuple[float, float, float]:
    """Root-mean-square position error per ENU axis [m] over the samples with ``t >= t_start_s``.

    Args:
        p: (K, 3) actual position [m].
        p_ref: (K, 3) desired position [m].
        t: (K,) sample times [s]; samples are weighted equally (uniform log rate assumed).
        t_start_s: start of the averaging window [s]. The paper does not state its window; the default
            (0) averages over the whole run.

    Returns:
        ``(rmse_x, rmse_y, rmse_z)`` [m]. Non-finite positions propagate (NaN/inf), they are not dropped:
        use :func:`diverged` to classify such runs.

    Raises:
        ValueError: on mismatched shapes, non-finite ``t_start_s`` or an empty window.
    """
    p, p_ref = _positions(p, p_ref)
    t = np.asarray(t, dtype=float)
    if t.shape != (p.shape[0],):
        raise ValueError(f"t must have shape ({p.shape[0]},), got {t.shape}")
    if not np.isfinite(t_start_s):
        raise ValueError(f"t_start_s must be finite, got {t_start_s}")
    window = t >= t_start_s
    if not window.any():
        raise ValueError(f"no samples with t >= t_start_s = {t_start_s} s (run has {t.size} samples)")
    err = p[window] - p_ref[window]
    rmse = np.sqrt(np.mean(err * err, axis=0))
    return float(rmse[0]), float(rmse[1]), float(rmse[2])


def diverged(p: np.ndarray, p_ref: np.ndarray, bound_m: float = DIVERGENCE_BOUND_M) -> bool:
    """True if the run left the bounded regime.

    A run diverged if any position sample (actual or desired) is non-finite, or if the position error
    norm ``||p - p_ref||`` exceeds ``bound_m`` [m] at any sample.

    Raises:
        ValueError: on mismatched shapes or a bound that is not a positive finite number.
    """
    p, p_ref = _positions(p, p_ref)
    if not (np.isfinite(bound_m) and bound_m > 0.0):
        raise ValueError(f"bound_m must be a positive finite number, got {bound_m}")
    if not (np.isfinite(p).all() and np.isfinite(p_ref).all()):
        return True
    err_norm = np.linalg.norm(p - p_ref, axis=1)
    return bool(np.any(err_norm > bound_m))



#: Settling time [s] of the second RMSE the reports give beside the whole-run one (the paper's RMSE, and
#: what the tables compare, is over the whole run).
SETTLE_S = 10.0
