"""Reference trajectories: vectorised functions of time returning (p_d, v_d, a_d, yaw_d) in ENU."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np


def paper_trajectory(t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Section 4: x = 1 + cos(0.5t) - e^-t, y = sin(0.5t) - e^-t, z = 2(1 - e^-t) + sin(0.1t), psi = 0.

    Returns (p (K,3) [m], v (K,3) [m/s], a (K,3) [m/s^2], yaw (K,) [rad]), derivatives analytic.
    """
    t = np.asarray(t_s, np.float64)
    e = np.exp(-t)
    p = np.stack([1.0 + np.cos(0.5 * t) - e, np.sin(0.5 * t) - e, 2.0 * (1.0 - e) + np.sin(0.1 * t)], axis=-1)
    v = np.stack([-0.5 * np.sin(0.5 * t) + e, 0.5 * np.cos(0.5 * t) + e, 2.0 * e + 0.1 * np.cos(0.1 * t)], axis=-1)
    a = np.stack(
        [-0.25 * np.cos(0.5 * t) - e, -0.25 * np.sin(0.5 * t) - e, -2.0 * e - 0.01 * np.sin(0.1 * t)], axis=-1
    )
    return p, v, a, np.zeros_like(t)


def hover_trajectory(p_enu_m, yaw_rad: float = 0.0):
    """A constant setpoint as a trajectory function."""
    p0 = np.asarray(p_enu_m, np.float64)

    def f(t_s: np.ndarray):
        t = np.asarray(t_s, np.float64)
        p = np.broadcast_to(p0, t.shape + (3,)).copy()
        z = np.zeros_like(p)
        return p, z, z.copy(), np.full(t.shape, float(yaw_rad))

    return f


TRAJECTORIES = {"paper": paper_trajectory}


REFERENCE_CHUNK_STEPS = 1 << 15  # control steps per chunk of a flight with no end (131 s at 250 Hz, ~2.6 MB)


def control_steps(s) -> int | None:
    """Control steps of scenario ``s``: ``round(duration_s / control_dt_s)``; None for ``duration_s = inf``
    (a ground-station session that runs until it is stopped)."""
    return None if math.isinf(s.duration_s) else int(round(s.duration_s / s.control_dt_s))


def trajectory_of(s) -> Callable[[np.ndarray], tuple]:
    """Scenario ``s``'s trajectory ``t -> (p, v, a, yaw)``: ``TRAJECTORIES[s.trajectory]``, its positions
    translated by ``s.reference_offset_enu_m`` when that is not zero (a fleet vehicle flies the pattern
    from its own start slot; the function itself, so bit-identical, otherwise)."""
    fn = TRAJECTORIES[s.trajectory]
    offset = tuple(s.reference_offset_enu_m)
    if not any(offset):
        return fn
    o = np.asarray(offset, dtype=float)

    def translated(t: np.ndarray) -> tuple:
        p, v, a, yaw = fn(t)
        return p + o, v, a, yaw

    return translated


def reference_grid(s, extra_steps: int = 0):
    """The reference samples for scenario ``s``: the trajectory evaluated once, vectorised, over
    ``t_k = arange(K + extra_steps) * control_dt`` (evaluating it the same way keeps lockstep
    bit-identical; ``extra_steps`` past the end serve a predictor that reads the reference at t + h).

    Returns ``(t_ctrl (K,), p (K+e,3), v (K+e,3), a (K+e,3), yaw (K+e,))`` [s, m, m/s, m/s^2, rad].

    Raises:
        ValueError: ``s`` has no end (``duration_s = inf``): use ``ReferenceChunks``.
    """
    k_steps = control_steps(s)
    if k_steps is None:
        raise ValueError(f"{s.name}: duration_s = inf (until stopped) has no finite reference grid")
    t_ctrl = np.arange(k_steps) * s.control_dt_s
    t_ref = np.arange(k_steps + extra_steps) * s.control_dt_s
    return (t_ctrl, *trajectory_of(s)(t_ref))


class ReferenceChunks:
    """The reference of scenario ``s`` on the control grid ``t_k = k * control_dt``, evaluated lazily one
    chunk of steps at a time, so a flight with no end (``duration_s = inf``) holds one chunk in memory.

    A flight with a duration has one chunk: ``reference_grid(s)`` itself (bit-identical, as lockstep
    needs). With no end, chunk ``c`` is the trajectory evaluated over ``arange(c n, (c + 1) n) * dt``
    (the same times, element by element). ``k_steps`` is None then, and every k >= 0 is on the grid.
    """

    def __init__(self, s, chunk_steps: int = REFERENCE_CHUNK_STEPS) -> None:
        self.k_steps = control_steps(s)
        self.dt = s.control_dt_s
        self._fn = trajectory_of(s)
        self._n = self.k_steps if self.k_steps is not None else int(chunk_steps)
        self._k0 = -1
        if self.k_steps is not None:
            _, *self._rows = reference_grid(s)
            self._k0 = 0
        else:
            self._load(0)

    def _load(self, k: int) -> None:
        k0 = (k // self._n) * self._n
        self._rows = list(self._fn(np.arange(k0, k0 + self._n) * self.dt))
        self._k0 = k0

    def on_grid(self, k: int) -> bool:
        """Whether control step ``k`` has a reference sample (0 <= k < K; any k >= 0 with no end)."""
        return k >= 0 and (self.k_steps is None or k < self.k_steps)

    def at(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """``(p (3,), v (3,), a (3,), yaw)`` at step ``k`` [m, m/s, m/s^2, rad] (``on_grid(k)`` must hold)."""
        i = k - self._k0
        if not 0 <= i < self._n:
            self._load(k)
            i = k - self._k0
        p, v, a, yaw = self._rows
        return p[i], v[i], a[i], yaw[i]

    def p(self, k: int) -> np.ndarray:
        """Reference position at step ``k`` [m, ENU] (``on_grid(k)`` must hold)."""
        i = k - self._k0
        if not 0 <= i < self._n:
            self._load(k)
            i = k - self._k0
        return self._rows[0][i]

    @property
    def p_chunk(self) -> np.ndarray:
        """The positions of the chunk in memory (K, 3) [m]: the whole grid of a flight with a duration."""
        return self._rows[0]
