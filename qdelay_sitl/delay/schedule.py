"""Vectorised delay-line rule: which sent sample is applied at each application time.

Rule (same as ``DelayLine``): sample k sent at t_send[k] with delay h[k] arrives at t_send[k] + h[k]
(never if lost); at time t the applied sample is the one with the highest index (= seq) among those that
have arrived by t (arrival <= t + tol_s); -1 before any has arrived.

Algorithm, O(K log K + M log K) per run: sort the arrivals, take the running maximum of the index in
arrival order, and look each application time up with ``searchsorted``.
"""

from __future__ import annotations

import numpy as np

# Arrival at exactly the application time counts as arrived; this tolerance [s] keeps decimal grids
# (t = k * 0.001, h = 0.2) from flipping by one step on float rounding. Far below any real clock's
# resolution, so it is harmless in wall time.
ARRIVAL_TOL_S = 1e-9


def schedule(
    t_send_s: np.ndarray,
    delay_s: np.ndarray,
    lost: np.ndarray | None,
    t_apply_s: np.ndarray,
    *,
    tol_s: float = ARRIVAL_TOL_S,
) -> np.ndarray:
    """Index of the applied sample at each application time, -1 where nothing has arrived yet.

    Args:
        t_send_s: (K,) send times [s] of samples seq = 0..K-1.
        delay_s: (K,) or (N, K) delay of each sample [s], finite and >= 0 (N runs sharing the send times).
        lost: bool, broadcastable to ``delay_s``; True = never arrives. None = nothing lost.
        t_apply_s: (M,) application times [s], finite (any order; usually sorted).
        tol_s: arrival tolerance [s], see ``ARRIVAL_TOL_S``.

    Returns:
        int64 array (M,) for 1-D ``delay_s`` or (N, M) for 2-D.
    """
    t_send = np.asarray(t_send_s, dtype=np.float64)
    delay = np.asarray(delay_s, dtype=np.float64)
    t_apply = np.asarray(t_apply_s, dtype=np.float64)
    if t_send.ndim != 1:
        raise ValueError(f"t_send_s must be 1-D, got shape {t_send.shape}")
    if t_apply.ndim != 1:
        raise ValueError(f"t_apply_s must be 1-D, got shape {t_apply.shape}")
    if delay.ndim not in (1, 2) or delay.shape[-1] != t_send.size:
        raise ValueError(f"delay_s must be (K,) or (N, K) with K = {t_send.size}, got {delay.shape}")
    if not (np.all(np.isfinite(t_send)) and np.all(np.isfinite(t_apply))):
        raise ValueError("t_send_s and t_apply_s must be finite")
    if not np.all(np.isfinite(delay)) or np.any(delay < 0.0):
        raise ValueError("delay_s must be finite and >= 0")
    batched = delay.ndim == 2
    delay2 = delay if batched else delay[None, :]
    arrival = t_send[None, :] + delay2
    if lost is not None:
        lost_arr = np.broadcast_to(np.asarray(lost, dtype=bool), delay.shape)
        arrival = np.where(lost_arr if batched else lost_arr[None, :], np.inf, arrival)
    order = np.argsort(arrival, axis=1, kind="stable")
    arrival_sorted = np.take_along_axis(arrival, order, axis=1)
    newest = np.maximum.accumulate(order, axis=1)  # newest seq among the first j+1 arrivals
    query = t_apply + tol_s
    out = np.full((delay2.shape[0], t_apply.size), -1, dtype=np.int64)
    for r in range(delay2.shape[0]):
        n = np.searchsorted(arrival_sorted[r], query, side="right")  # arrivals <= t (inf never)
        has = n > 0
        out[r, has] = newest[r, n[has] - 1]
    return out if batched else out[0]
