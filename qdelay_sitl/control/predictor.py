"""Delay-compensating predictor for the outer loop: our extension beyond the paper (numba kernels).

The paper treats the input delay h(t) as unknown and leaves it to the robust term (14) and law (15).
Here the controller closes the position loop on a *prediction* of the state at the time its new
command will take effect, the classic answer to input delay: Smith's predictor (Smith, "A controller
to overcome dead time", ISA J. 6, 1959), finite spectrum assignment (Manitius & Olbrot, IEEE TAC 24(4),
1979), Artstein's reduction (IEEE TAC 27(4), 1982) and Krstic's predictor feedback ("Delay
Compensation for Nonlinear, Adaptive, and PDE Systems", Birkhauser 2009, ch. 2). What it assumes:

* The delay is *measured*, not known: the plant echoes the age of the command in force when it took
  effect (``h = t_effect - t_sent``, on the shared SITL clock; a real deployment needs synchronised
  clocks or RTT/2). :func:`delay_echo` records it. Until the first command takes effect every command
  sent is in flight (the delay is at least as long as the time since the first one), so the horizon
  covers them all; a link without an echo leaves the predictor idle (the law sees the measured state,
  as without it). The echo is clipped to ``CP_PRED_HMAX``.
* The model of the outer loop is a double integrator driven by the commands already sent: the onboard
  attitude loop is fast (K_1q = 100), so the applied acceleration is about ``tau_p / m_est - g e3``
  (eq 2a with R e3 ~ tau_p/|tau_p|, u1 ~ |tau_p|, no disturbance), with m_est the mass the controller
  uses in eq (5) (``laws.mass_estimate``, or m_hat). Commands are held per control step (zero-order
  hold), and the delay is assumed constant over the horizon (time-varying delay is re-measured
  every step).

With horizon d = ceil(h / dt) steps, step index k of the command about to be computed, and the
commands tau_i sent at steps i = k-d .. k-1 in force during steps k .. k+d-1 (exact ZOH integration)::

    v(t+h) = v(t) + dt * sum_i (tau_i / m - g e3)
    p(t+h) = p(t) + d dt v(t) + dt^2 * sum_i (k - i - 1/2) (tau_i / m - g e3)

(:func:`predict`). Both sums come from two prefix sums C1, C2 of (tau_i - trim), kept in a ring in the
controller state (``CS_PRED_RING``), so a step costs O(1) whatever h is. Indices before the first
command hold the trim m_hat g e3, which is what the plant holds before the first command lands
(``runner.initial_hold``). The law then compares this prediction with the reference at t + h (the
caller passes p_d(t+h), v_d(t+h), a_d(t+h), see :func:`horizon_s`). With an exact model and constant h
the delay leaves the characteristic equation; model error (payload) is left to the mass estimate.
Applied to the adaptive controller only (the baselines fly without it); ``CP_PRED_MODE`` 0 is the
law without a predictor, bit for bit.
"""

from __future__ import annotations

import math

import numpy as np

from qdelay_sitl.control.layout import (
    CP_DT,
    CP_G,
    CP_MHAT,
    CP_PRED_BLEND,
    CP_PRED_H0,
    CP_PRED_HFIX,
    CP_PRED_HMAX,
    CP_PRED_HTAU,
    CP_PRED_MODE,
    CS_PRED_ECHO,
    CS_PRED_H,
    CS_PRED_K,
    CS_PRED_RING,
    PRED_RING_LEN,
)
from qdelay_sitl.jit import kernel


@kernel
def delay_echo(cs: np.ndarray, age_s: float, cp: np.ndarray) -> None:
    """Record the plant's delay echo, given with every state sample (once per control step) of a link
    that echoes: the age [s] of the command in force when it took effect, or a negative value (wire
    ``NO_ECHO``) while no command has taken effect yet. NaN is ignored (the previous measurement
    stays). The first echo is taken as is; later ones pass a first-order low-pass of time constant
    ``CP_PRED_HTAU`` (one update per call), so that transport jitter in a realtime link (single ages
    of +100 ms) does not make the horizon jump; a constant echo stays exact."""
    if not math.isfinite(age_s):
        return
    if age_s >= 0.0:
        tau = cp[CP_PRED_HTAU]
        if cs[CS_PRED_ECHO] != 1.0 or tau <= 0.0:
            cs[CS_PRED_H] = age_s
        else:
            cs[CS_PRED_H] += cp[CP_DT] / (tau + cp[CP_DT]) * (age_s - cs[CS_PRED_H])
        cs[CS_PRED_ECHO] = 1.0
    elif cs[CS_PRED_ECHO] == 0.0:
        cs[CS_PRED_ECHO] = 0.5  # the link echoes, none of our commands has landed yet


@kernel
def horizon_steps(cp: np.ndarray, cs: np.ndarray) -> int:
    """Prediction horizon d [control steps]: ceil(h / dt) of the clipped measured delay; while the link
    echoes but none of the commands sent has taken effect, all of them are in flight (d = commands
    sent: the delay is at least that long); 0 when the predictor is off or the link gives no echo.
    ``CP_PRED_MODE`` 2 (``fixed_horizon``): ceil(CP_PRED_HFIX / dt) whatever the echo says (none reaches it)."""
    if cp[CP_PRED_MODE] == 2.0:
        return fixed_steps(cp, cp[CP_PRED_HFIX])
    if cp[CP_PRED_MODE] == 0.0 or cs[CS_PRED_ECHO] == 0.0:
        return 0
    if cs[CS_PRED_ECHO] == 0.5:
        h = min(cs[CS_PRED_K] * cp[CP_DT], cp[CP_PRED_HMAX])
    else:
        h = min(cs[CS_PRED_H], cp[CP_PRED_HMAX])
    w = cp[CP_PRED_BLEND]
    if w != 1.0:  # blend with the bound's fixed horizon: a wrong measurement moves the horizon by w of its error
        h = (1.0 - w) * cp[CP_PRED_HFIX] + w * h
    d = int(math.ceil(h / cp[CP_DT] - 1e-6))
    if d < 0:
        d = 0
    if d > PRED_RING_LEN - 2:
        d = PRED_RING_LEN - 2
    return d


@kernel
def fixed_steps(cp: np.ndarray, h_s: float) -> int:
    """A fixed delay h_s [s] in control steps, ceil(h_s / dt), within the ring (no measurement)."""
    d = int(math.ceil(h_s / cp[CP_DT] - 1e-6))
    if d < 0:
        return 0
    return PRED_RING_LEN - 2 if d > PRED_RING_LEN - 2 else d


@kernel
def horizon_s(cp: np.ndarray, cs: np.ndarray) -> float:
    """Prediction horizon [s] (``horizon_steps`` times the control period): the caller evaluates the
    reference at t + this."""
    return horizon_steps(cp, cs) * cp[CP_DT]


@kernel
def gain_scale(cp: np.ndarray, d: int) -> float:
    """Feedback gain factor for the horizon d: ``1 / (1 + (h / h0)^2)`` with h = d dt (1 when
    ``CP_PRED_H0`` = 0). The prediction is only as good as the model: a mass-estimate error eps puts
    about eps g h^2 / 2 of position error into it (the hover thrust integrated over the horizon), and
    that part of the loop still sees the delay, so the loop gain it may carry falls as h grows. The
    controller measures h, so it schedules its feedback on it (the feed-forward a_d is not scaled)."""
    h0 = cp[CP_PRED_H0]
    if h0 <= 0.0 or d <= 0:
        return 1.0
    r = d * cp[CP_DT] / h0
    return 1.0 / (1.0 + r * r)


@kernel
def _slot(i: int) -> int:
    return CS_PRED_RING + 6 * (((i % PRED_RING_LEN) + PRED_RING_LEN) % PRED_RING_LEN)


@kernel
def predict(cp: np.ndarray, cs: np.ndarray, x: np.ndarray, m_est: float, d: int) -> np.ndarray:
    """Predicted (p, v) (6,) [m, m/s] at d control steps ahead from the measured x (13,) and the d
    commands in flight (module docstring). d = 0 returns the measured p, v."""
    out = np.empty(6)
    out[0:3] = x[0:3]
    out[3:6] = x[3:6]
    if d <= 0:
        return out
    dt = cp[CP_DT]
    g = cp[CP_G]
    trim_z = cp[CP_MHAT] * g
    k = int(cs[CS_PRED_K])
    last = _slot(k - 1)
    first = _slot(k - d - 1)
    dd = float(d)
    tri = 0.5 * dd * (dd + 1.0)  # sum_i (k - i) over the window
    for j in range(3):
        c1_a = cs[first + j]
        s1 = cs[last + j] - c1_a  # sum_i (tau_i - trim)
        w = cs[last + 3 + j] - cs[first + 3 + j] - dd * c1_a  # sum_i (k - i) (tau_i - trim)
        if j == 2:
            s1 += dd * trim_z
            w += tri * trim_z
        sum_a = s1 / m_est - (dd * g if j == 2 else 0.0)  # sum_i a_i
        wsum_a = w / m_est - (tri * g if j == 2 else 0.0)  # sum_i (k - i) a_i
        out[3 + j] = x[3 + j] + dt * sum_a
        out[j] = x[j] + dd * dt * x[3 + j] + dt * dt * (wsum_a - 0.5 * sum_a)
    return out


@kernel
def command_in_force(cp: np.ndarray, cs: np.ndarray, d: int) -> np.ndarray:
    """tau_p [N] (3,) in force during the last control step with a d-step delay: the command sent
    d + 1 steps before the next one (the trim before the first command)."""
    i = int(cs[CS_PRED_K]) - 1 - d
    a = _slot(i)
    b = _slot(i - 1)
    out = np.empty(3)
    for j in range(3):
        out[j] = cs[a + j] - cs[b + j]
    out[2] += cp[CP_MHAT] * cp[CP_G]
    return out


@kernel
def push(cp: np.ndarray, cs: np.ndarray, tau_p: np.ndarray) -> None:
    """Append the command just sent (tau_p [N], world ENU) to the ring of prefix sums."""
    k = int(cs[CS_PRED_K])
    prev = _slot(k - 1)
    cur = _slot(k)
    trim_z = cp[CP_MHAT] * cp[CP_G]
    ok = math.isfinite(tau_p[0]) and math.isfinite(tau_p[1]) and math.isfinite(tau_p[2])
    for j in range(3):
        dev = tau_p[j] - (trim_z if j == 2 else 0.0) if ok else 0.0  # a non-finite command: the trim
        c1 = cs[prev + j] + dev
        cs[cur + j] = c1
        cs[cur + 3 + j] = cs[prev + 3 + j] + c1
    cs[CS_PRED_K] = k + 1.0
