"""Reference trajectories: vectorised functions of time returning (p_d, v_d, a_d, yaw_d) in ENU."""

from __future__ import annotations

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


def reference_grid(s, extra_steps: int = 0):
    """The reference samples for scenario ``s``: the trajectory evaluated once, vectorised, over
    ``t_k = arange(K + extra_steps) * control_dt`` (evaluating it the same way keeps lockstep
    bit-identical; ``extra_steps`` past the end serve a predictor that reads the reference at t + h).

    Returns ``(t_ctrl (K,), p (K+e,3), v (K+e,3), a (K+e,3), yaw (K+e,))`` [s, m, m/s, m/s^2, rad].
    """
    k_steps = int(round(s.duration_s / s.control_dt_s))
    t_ctrl = np.arange(k_steps) * s.control_dt_s
    t_ref = np.arange(k_steps + extra_steps) * s.control_dt_s
    return (t_ctrl, *TRAJECTORIES[s.trajectory](t_ref))
