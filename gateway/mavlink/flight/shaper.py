"""Setpoint shaper: smooth (p_d, v_d, a_d, yaw_d) for the controller from sparse MAVLink setpoints (pure).

``shape(target, t_s, dt_s)``, called once per control tick (``tick.py``), moves the reference's motion of a
``target.Target`` (the data in the flight state that a setpoint, a command or a mode set) towards what it
aims at, and returns the reference there. What the target is, and how it is set, is ``target.py``'s.

The paper's Assumption 2 asks for a smooth, feasible desired trajectory; a ground station sends a
bare position (a "go to", a step) or a velocity. The paper leaves open how to get there; we chose a
cascade whose linear part is a triple pole at ``-c`` (``c`` = ``bandwidth_rad_s``)::

    v_cmd = sat_v(min(k1 |e|, sqrt(2 b a_max |e|)) e/|e|)   e = p_t - p, k1 = c / 3, b = 0.6
                                         (velocity mode: v_cmd = sat_v(v_t))
    a_cmd = sat_a(k2 (v_cmd - v))        k2 = c
    da/dt = k3 (a_cmd - a)               k3 = 3 c       (jerk bounded by 2 k3 a_max)
    dv/dt = a,  dp/dt = v

so ``s^3 + k3 s^2 + k3 k2 s + k3 k2 k1 = (s + c)^3``: no overshoot in the linear region, ``a`` is
continuous (bounded jerk), ``v`` and ``a`` stay within the limits (``a`` is a first-order lag of a
saturated signal; ``v`` may exceed its limit by the ~0.5 % overshoot of the inner loop, damping 0.87).
Horizontal limits act on the norm of the horizontal vector, vertical ones separately (up / down).

Full (p, v, a) setpoints are passed through, v and a saturated at the limits of their arrival
(extrapolated at constant acceleration until the next one, at most ``hold_extrapolation_s``); the reference
follows them so that a later switch to shaping is continuous (one more than
``target.PASSTHROUGH_MAX_JUMP_M`` from the reference is stored as a position target instead). Yaw slews to
its target at no more than ``yaw_rate_max_rad_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gateway.mavlink.frames import wrap_pi

MAX_SUBSTEP_S = 0.005
BRAKE_MARGIN = 0.6  # fraction of the acceleration limit planned for braking


@dataclass(frozen=True)
class ShaperLimits:
    """Shaping limits (SI). Attributes: horizontal / up / down speed [m/s], horizontal / vertical
    acceleration [m/s^2], bandwidth c [rad/s], yaw rate [rad/s], extrapolation horizon [s]."""

    v_xy_max_m_s: float = 3.0
    v_up_max_m_s: float = 2.0
    v_down_max_m_s: float = 1.0
    a_xy_max_m_s2: float = 2.0
    a_z_max_m_s2: float = 2.0
    bandwidth_rad_s: float = 2.0
    # 0.3 rad/s: the paper controller's yaw loop (K = I) lags ~1 s; a 90 deg turn at 1 rad/s while
    # translating made the vehicle diverge in our runs, at 0.2-0.3 rad/s it tracks (errors < 0.7 m)
    yaw_rate_max_rad_s: float = 0.3
    hold_extrapolation_s: float = 0.5


def _sat_xy(v: np.ndarray, vmax: float) -> None:
    n = math.hypot(v[0], v[1])
    if n > vmax:
        v[0] *= vmax / n
        v[1] *= vmax / n


def shape(tg, t_s: float, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Advance the reference of target ``tg`` (``target.Target``: its motion p, v, a, yaw) by ``dt_s`` [s]
    (sub-stepped at <= 5 ms) to time ``t_s``; returns (p, v, a, yaw)."""
    dt_s = max(0.0, min(dt_s, 0.5))
    if tg.kind == tg.PASSTHROUGH:
        p0, v0, a0 = tg.pt  # held within the limits at its arrival (``Target.pass_through``)
        tau = min(max(0.0, t_s - tg.pt_t0), tg.limits.hold_extrapolation_s)
        tg.p = p0 + v0 * tau + 0.5 * a0 * tau * tau
        tg.v = v0 + a0 * tau
        tg.a = a0.copy()
        _step_yaw(tg, dt_s)
    else:
        n = max(1, math.ceil(dt_s / MAX_SUBSTEP_S))
        h = dt_s / n
        for _ in range(n):
            _substep(tg, h)
            _step_yaw(tg, h)
    return tg.p.copy(), tg.v.copy(), tg.a.copy(), wrap_pi(tg.yaw)


def held_within(pt, lim: ShaperLimits) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A passed-through (p, v, a) with v and a within the speed / acceleration limits (as PX4 constrains
    offboard setpoints): a finite but absurd feedforward (1e38 m/s) would otherwise fly as is and be
    extrapolated into the position."""
    p, v, a = pt[0], pt[1].copy(), pt[2].copy()
    _sat_xy(v, lim.v_xy_max_m_s)
    v[2] = min(lim.v_up_max_m_s, max(-lim.v_down_max_m_s, v[2]))
    _sat_xy(a, lim.a_xy_max_m_s2)
    a[2] = min(lim.a_z_max_m_s2, max(-lim.a_z_max_m_s2, a[2]))
    return p, v, a


def _substep(tg, h: float) -> None:
    lim = tg.limits
    c = lim.bandwidth_rad_s
    k1, k2, k3 = c / 3.0, c, 3.0 * c
    if tg.kind == tg.POSITION:
        e = tg.p_target - tg.p
        v_cmd = k1 * e
        # braking-limited speed sqrt(2 a d) (with margin for the acceleration lag): no overshoot
        # when the speed limit is reached far from the target
        exy = math.hypot(e[0], e[1])
        vb = math.sqrt(2.0 * BRAKE_MARGIN * lim.a_xy_max_m_s2 * exy)
        if k1 * exy > vb:
            v_cmd[0:2] *= vb / (k1 * exy)
        vbz = math.sqrt(2.0 * BRAKE_MARGIN * lim.a_z_max_m_s2 * abs(e[2]))
        if abs(v_cmd[2]) > vbz:
            v_cmd[2] = math.copysign(vbz, e[2])
    else:
        v_cmd = tg.v_target.copy()
        if tg.xy_hold is not None:
            v_cmd[0:2] = k1 * (tg.xy_hold - tg.p[0:2])
    _sat_xy(v_cmd, lim.v_xy_max_m_s)
    down = lim.v_down_max_m_s if tg.v_down_override is None else tg.v_down_override
    v_cmd[2] = min(lim.v_up_max_m_s, max(-down, v_cmd[2]))
    a_cmd = k2 * (v_cmd - tg.v)
    _sat_xy(a_cmd, lim.a_xy_max_m_s2)
    a_cmd[2] = min(lim.a_z_max_m_s2, max(-lim.a_z_max_m_s2, a_cmd[2]))
    # exact first-order lag of a towards a_cmd over h, then exact integration of v and p
    blend = 1.0 - math.exp(-k3 * h)
    a_new = tg.a + blend * (a_cmd - tg.a)
    tg.p = tg.p + tg.v * h + (tg.a + a_new) * (h * h / 4.0)
    tg.v = tg.v + 0.5 * (tg.a + a_new) * h
    tg.a = a_new


def _step_yaw(tg, h: float) -> None:
    rmax = tg.limits.yaw_rate_max_rad_s
    if tg.yaw_rate_target is not None:
        rate = max(-rmax, min(rmax, tg.yaw_rate_target))
        tg.yaw = wrap_pi(tg.yaw + rate * h)
        tg.yaw_target = tg.yaw
        return
    err = wrap_pi(tg.yaw_target - tg.yaw)
    step = max(-rmax * h, min(rmax * h, err))
    tg.yaw = wrap_pi(tg.yaw + step)
