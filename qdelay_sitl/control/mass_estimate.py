"""The thrust-to-acceleration mass estimate and disturbance estimate, an extension of eq (5) beyond the paper
(numba kernel, inlined into ``laws.position_law``); see :func:`mass_estimate`."""

from __future__ import annotations

import math

import numpy as np

from qdelay_sitl.control.layout import (
    CP_DT,
    CP_EST_APPLY_TAU,
    CP_EST_MMAX,
    CP_EST_MMIN,
    CP_EST_RAMP,
    CP_EST_T0,
    CP_EST_TAU,
    CS_DOB,
    CS_EST_AF,
    CS_EST_AGE,
    CS_EST_INIT,
    CS_EST_VPREV,
    CS_MEST,
    CS_MRAW,
    CS_TF,
    CS_TPREV,
    CS_VF,
)
from qdelay_sitl.jit import kernel


@kernel
def _finite_or_zero(v: np.ndarray) -> bool:
    for i in range(v.shape[0]):
        if not math.isfinite(v[i]):
            return False
    return True


@kernel
def _filtered_acceleration(cs: np.ndarray, v: np.ndarray, a: float, dt: float, ramp: bool) -> np.ndarray:
    """One step of a_f (3,) [m/s^2] at the filter gain ``a``: d/dt LPF(v) (constant T), or LPF(dv/dt) for the
    growing filter (the two differ while T varies)."""
    acc3 = np.empty(3)
    for i in range(3):
        if ramp:
            cs[CS_EST_AF + i] += a * ((v[i] - cs[CS_EST_VPREV + i]) / dt - cs[CS_EST_AF + i])
            cs[CS_EST_VPREV + i] = v[i]
            acc3[i] = cs[CS_EST_AF + i]
        else:
            vf_new = cs[CS_VF + i] + a * (v[i] - cs[CS_VF + i])
            acc3[i] = (vf_new - cs[CS_VF + i]) / dt
            cs[CS_VF + i] = vf_new
    return acc3


@kernel
def _start(cs: np.ndarray, v: np.ndarray, m_hat: float, g: float) -> None:
    """The filters' first state: at the velocity ``v``, the trim the plant holds before the first command
    arrives, the estimate at m_hat."""
    cs[CS_VF : CS_VF + 3] = v
    cs[CS_TF : CS_TF + 3] = 0.0
    cs[CS_TF + 2] = m_hat * g
    cs[CS_TPREV : CS_TPREV + 3] = cs[CS_TF : CS_TF + 3]
    cs[CS_MEST] = m_hat
    cs[CS_MRAW] = m_hat
    cs[CS_EST_INIT] = 1.0
    cs[CS_EST_VPREV : CS_EST_VPREV + 3] = v


@kernel
def _apply(cp: np.ndarray, cs: np.ndarray, dt: float) -> None:
    """The estimate eq (5) uses: the raw one through ``1 / (T_a s + 1)`` (``apply_filter_s``; 0 = none)."""
    t_apply = cp[CP_EST_APPLY_TAU]
    if t_apply <= 0.0:
        cs[CS_MEST] = cs[CS_MRAW]
    else:
        cs[CS_MEST] += dt / (t_apply + dt) * (cs[CS_MRAW] - cs[CS_MEST])


@kernel
def mass_estimate(cp: np.ndarray, cs: np.ndarray, v: np.ndarray, m_hat: float, g: float) -> float:
    """Extension of eq (5), not in the paper: the thrust-to-acceleration estimate of the mass [kg].

    The plant's eq (2a) reads ``p_dd + g e3 = tau_p / m - d_p / m``: the specific force the vehicle shows
    is the commanded force divided by the true mass. Both sides are passed through the same first-order
    low-pass ``1 / (T s + 1)`` (the filtered regressor of Slotine & Li's composite adaptation, "Composite
    adaptive control of robot manipulators", Automatica 25(4), 1989, and Applied Nonlinear Control
    Sec. 8.8), and the least-squares ratio of the filtered signals gives 1/m:

        a_f = d/dt LPF(v),  y = a_f + g e3,  phi = LPF(tau_p sent),  m_est = |phi|^2 / (y . phi)

    clipped to ``[m_min, m_max]`` (projection; also taken when y . phi <= 0), then passed through a second
    low-pass ``1 / (T_a s + 1)`` before eq (5) uses it (``apply_filter_s``; 0 = none). Linearised about
    hover, the loop estimate -> thrust -> (delay h) -> acceleration -> estimate is stable for T_a > h
    when T is short, and for T > 2 h without T_a. Nothing here integrates the tracking error: the estimate
    follows the airframe's response to its own commands at the filter's bandwidth 1/T, below the delayed
    loop's crossover, so it removes the weight offset the switching term (14) leaves inside its boundary
    layer (``g (m/m_hat - 1) / (K1 + G/2)``) without adding loop gain at crossover. With delay h the command
    seen in ``a_f`` is the one sent h earlier; for T >> h that shifts phi by about h |d tau_p/dt| (a small
    bias while manoeuvring, none in steady flight). d_p leaks in attenuated by the filter. Updates stop
    while ``|phi| < 0.2 m_hat g`` (no information; e.g. motors idle); the estimate starts at m_hat.

    Growing filter (``filter_ramp_s`` > 0, our choice): T rises linearly from ``filter_start_s`` to T over
    the first ``filter_ramp_s`` seconds of updates (idle motors do not count), a least-squares memory that
    grows from the start, so the weight deficit is learnt while the commands in flight still sit near the
    trim (whatever the delay) and the estimate is slow, hence delay-robust, later; a_f is then LPF(dv/dt)
    (the two differ for a varying T).

    ``cs`` holds the filter state; the caller stores the command it sends in ``cs[CS_TPREV]``.
    """
    tau = cp[CP_EST_TAU]
    dt = cp[CP_DT]
    if cs[CS_EST_INIT] == 0.0:
        _start(cs, v, m_hat, g)
    if not (_finite_or_zero(v) and _finite_or_zero(cs[CS_TPREV : CS_TPREV + 3])):
        return cs[CS_MEST]
    ramp = cp[CP_EST_RAMP] > 0.0
    if ramp:  # the growing filter: T from CP_EST_T0 to CP_EST_TAU over the first CP_EST_RAMP s of estimation
        tau = cp[CP_EST_T0] + (tau - cp[CP_EST_T0]) * min(1.0, cs[CS_EST_AGE] / cp[CP_EST_RAMP])
    a = dt / (tau + dt)
    y_dot_phi = 0.0
    phi2 = 0.0
    acc3 = _filtered_acceleration(cs, v, a, dt, ramp)
    for i in range(3):
        acc = acc3[i]
        cs[CS_TF + i] += a * (cs[CS_TPREV + i] - cs[CS_TF + i])
        y = acc + (g if i == 2 else 0.0)
        y_dot_phi += y * cs[CS_TF + i]
        phi2 += cs[CS_TF + i] ** 2
    lo, hi = cp[CP_EST_MMIN], cp[CP_EST_MMAX]
    if phi2 >= (0.2 * m_hat * g) ** 2:
        m = hi if y_dot_phi <= phi2 / hi else phi2 / y_dot_phi
        cs[CS_MRAW] = min(hi, max(lo, m))
        cs[CS_EST_AGE] += dt  # the growing filter ages while it learns (not while idle on the ground)
    _apply(cp, cs, dt)
    if phi2 >= (0.2 * m_hat * g) ** 2:  # the disturbance estimate: what the mass estimate leaves unexplained
        for i in range(3):
            y = acc3[i] + (g if i == 2 else 0.0)
            cs[CS_DOB + i] = y - cs[CS_TF + i] / cs[CS_MEST]
    return cs[CS_MEST]
