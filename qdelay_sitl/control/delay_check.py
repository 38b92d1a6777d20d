"""The told motor-command age checked against the delay the body rates show (full split): our extension.

The full split's measured-delay predictor (``motor_predictor.py``) is told the plant's echo of the age of the
motor command in force. A wrong echo (scaled, biased, noisy: ``delay/measurement.py``) leaves the error in
both loops, and with the fast gains the measured variant flies, 0.05 s of it is enough to diverge. The
commands in flight are the controller's own, so the data say which delay acts: eq (2b) per axis,
``J_i w_dot_i = tau_i(t - h) - (C w)_i - d_qi``, and the torque in force is the one sent h ago.

* **The delay the rates show.** For each candidate delay ``D_c`` on a grid over ``[0, max_delay_s]`` (spacing
  ``check_step_s``), the exponentially forgotten least squares of the measured angular acceleration
  (finite difference of the measured rates) on [the torque sent D_c ago, 1] per axis (the constant takes
  d_q and offsets, the slope 1 / J, so neither J nor d_q need be known); the candidate that explains the
  most variance, summed over the axes, refined by a parabola through its neighbours, is the delay ``h_r``.
  A slope of the wrong sign explains nothing (a torque never drives the rates backwards).
* **The told age corrected.** After ``check_warmup_s``, ``h_r`` is fitted on the (filtered) told age ``h_t``
  over ``check_fit_s``: ``h_r ~ a h_t + b``, ridge towards a = 1 (a constant told age gives no scale: then
  a bias only). The controller flies ``a h_t + b`` with a within ``check_scale_band`` of 1 taken as 1 and b
  within ``check_bias_band_s`` of 0 as 0, so an echo the rates confirm is used as told, and the fit only
  answers an echo that is persistently wrong (a scale, a bias, a clock offset); white noise is filtered by
  the echo's own low-pass.
* **While the fit stands aside** (``check_steady_only``: the told age changing), ``check_while_changing =
  "landing_offset"`` flies the told age plus its offset at the first landing: the first command's age when it
  landed (a time the controller measures itself, none of the told value) minus the told age's mean over the
  warm-up, dead-banded as the bias (0 if that landing came later than h_max: then the echo was negative at
  first, and the first landing no delay). It answers a bias (a clock offset) from the start, a scale not (at a
  small first delay a scale gives no offset). Measured and dropped: the offset h_r minus the equally forgotten
  told age while changing: h_r lags the rising delay by up to 0.1-0.2 s (it stayed at 0 until 3.5 s on the
  variable profile), and the exact echo lost both variable rows.
* **The affine fit while the told age changes** (``check_while_changing = "affine_fit"``): no lagging delay
  estimate at all. The error of the echo is persistent (a scale, a bias), so each of ``DCHK_HYPOTHESES`` affine
  corrections ``h = a h_t + b`` (a in ``HYP_SCALES``, b on a ``HYP_BIAS_STEP_S`` grid around 0) says which torque
  is in force at every step however fast the delay changes; the least squares of the measured angular
  acceleration on that torque (both low-passed alike, ``HYP_SIGNAL_FILTER_S``), forgotten over ``check_fit_s``,
  scores each (as the candidates above). The one flown starts at scale 1 and the landing offset (the base), is
  replaced only by one that explains ``HYP_CONFIDENT`` more of the acceleration's variance, and falls back to
  the base unless it explains that much more than the base too. A changing told age is what tells a scale from
  a bias: the fit that stands aside on the variable rows is the one with the most to go on. Measured and
  dropped (issue 22, the two variable rows, 60 s): the unfiltered scores with echo noise sd 0.05 s put
  table2/variable's z at 4.8-6.8x the paper (a noisy told age jitters the torque index; a smaller scale jitters
  less and explained the fast part better); the told age low-passed 0.2 s instead lost both rows under every
  fault (its lag).

Where the paper is silent (it has no measurement), chosen here: the finite-difference acceleration (the
sim's state is noise free; a noisy gyro would want the band-pass of ``motor_predictor.inertia_estimate``), the
gyroscopic term neglected, an affine error model of the echo, the ridge weight ``RIDGE_S2``.
"""

from __future__ import annotations

import math

import numpy as np

from qdelay_sitl.control.layout import (
    CP_DCHK_BIAS_DB,
    CP_DCHK_FIT,
    CP_DCHK_MEMORY,
    CP_DCHK_SCALE_DB,
    CP_DCHK_STEADY,
    CP_DCHK_STEP,
    CP_DCHK_WARMUP,
    CP_DT,
    CP_MPRED_HMAX,
    CS_DCHK,
    CS_MPRED_ECHO,
    CS_MPRED_H,
    CS_MPRED_K,
    CS_MPRED_RATE,
    CS_MPRED_RING,
    DCHK_CANDIDATES,
    DCHK_HYPOTHESES,
    PRED_RING_LEN,
)
from qdelay_sitl.jit import kernel

#: Ridge weight [s^2] pulling the fitted scale to 1: (0.05 s)^2, a told age varying less than that gives a bias only.
RIDGE_S2 = 0.0025
#: The check acts on a steady told age only: its variance over the fit below RIDGE_S2 and its rate below this [s/s].
STEADY_RATE = 0.01
#: The fit takes a step's identified delay only when the data tell the delays apart: the best candidate explains
#: at least CONFIDENT of the acceleration's variance more than any candidate CONFIDENT_SPREAD_S or more away.
CONFIDENT = 0.1
CONFIDENT_SPREAD_S = 0.1
# offsets in cs[CS_DCHK:]
_W, _INIT, _T, _MY, _MYY, _HR, _WFIT, _FT, _FTT, _FH, _FTH, _A, _B = 0, 3, 4, 6, 9, 12, 13, 14, 15, 16, 17, 19, 20
_LAND, _LANDED, _TOLDF = 21, 22, 23  # _TOLDF: the told age through the identifier's forgetting (same lag)
# _LANDED: 0 none yet, 1 its own first command landed (timed: _LAND), 2 one it did not send was in force at once
_OFF, _ASIDE = 5, 18  # _OFF: the sum of the told age over the warm-up, then the offset at landing; _ASIDE: fit aside
# _LAND: # the time [s] from the first command to its landing (the first echo), and its flag
_CAND = 24  # per candidate c: mean phi (3), mean phi^2 (3), mean y phi (3)
# check_while_changing = "affine_fit": mean y (3), mean y^2 (3), the sums' weight, the hypothesis flown (-1: none),
# a spare, y low-passed (3); then per hypothesis j (scale HYP_SCALES[j // HYP_NB], bias (j % HYP_NB - HYP_NB // 2)
# HYP_BIAS_STEP_S) as _CAND and its torque low-passed (3)
_HYP = _CAND + 9 * DCHK_CANDIDATES
_HYP_CAND = _HYP + 12
#: The affine corrections h = scale * told + bias tested while the told age changes: the scales ...
HYP_SCALES = np.array([0.5, 2.0 / 3.0, 0.8, 1.0, 1.25, 1.5, 2.0])
HYP_UNIT = 3  # HYP_SCALES[HYP_UNIT] == 1.0
HYP_NB = DCHK_HYPOTHESES // len(HYP_SCALES)  # ... times this many biases, HYP_BIAS_STEP_S apart around 0
HYP_BIAS_STEP_S = 0.025
#: A hypothesis replaces the one flown when it explains this much more of the acceleration's variance, and none
#: is flown before HYP_MIN_S [s] of data from the first landing.
HYP_CONFIDENT = 0.05
HYP_MIN_S = 1.0
#: The acceleration and each hypothesis's torque are low-passed alike [s] before they are scored: a noisy told
#: age jitters a hypothesis's torque index, and unfiltered a smaller scale (jittering less) explained the
#: torque's fast part better (echo noise sd 0.05 s: table2/variable z 4.8x the paper; 0.05 s: 1.8x).
HYP_SIGNAL_FILTER_S = 0.05


@kernel
def _n_candidates(cp: np.ndarray) -> int:
    return min(DCHK_CANDIDATES, int(math.floor(cp[CP_MPRED_HMAX] / cp[CP_DCHK_STEP] + 1e-9)) + 1)


@kernel
def _deadband(v: float, band: float) -> float:
    """0 within the band, ``v`` itself outside it (a confirmed echo is used as told, a wrong one corrected in full)."""
    return v if abs(v) > band else 0.0


@kernel
def _update_candidates(cp: np.ndarray, cs: np.ndarray, y: np.ndarray, a: float) -> None:
    """One step of the forgotten averages (weight ``a``) of y, y^2 and of each candidate's phi, phi^2, y phi."""
    b = CS_DCHK
    dt = cp[CP_DT]
    k = int(cs[CS_MPRED_K])
    for i in range(3):
        cs[b + _MY + i] += a * (y[i] - cs[b + _MY + i])
        cs[b + _MYY + i] += a * (y[i] * y[i] - cs[b + _MYY + i])
    for c in range(_n_candidates(cp)):
        idx = k - 1 - int(round(c * cp[CP_DCHK_STEP] / dt))  # the command in force during the last step
        o = b + _CAND + 9 * c
        for i in range(3):
            phi = cs[CS_MPRED_RING + 4 * (idx % PRED_RING_LEN) + 1 + i] if idx >= 0 else 0.0
            cs[o + i] += a * (phi - cs[o + i])
            cs[o + 3 + i] += a * (phi * phi - cs[o + 3 + i])
            cs[o + 6 + i] += a * (y[i] * phi - cs[o + 6 + i])


@kernel
def _best_candidate(cp: np.ndarray, cs: np.ndarray) -> tuple[float, float]:
    """The delay [s] whose torque explains the most variance of the angular acceleration (parabola-refined),
    and how sharply: the variance it explains beyond any candidate ``CONFIDENT_SPREAD_S`` or more away, as a
    fraction of the acceleration's variance (0 when the data do not tell the delays apart)."""
    b = CS_DCHK
    n = _n_candidates(cp)
    score = np.zeros(n)
    var_y = 0.0
    for i in range(3):
        var_y += max(0.0, cs[b + _MYY + i] - cs[b + _MY + i] * cs[b + _MY + i])
    for c in range(n):
        o = b + _CAND + 9 * c
        for i in range(3):
            var_phi = cs[o + 3 + i] - cs[o + i] * cs[o + i]
            cov = cs[o + 6 + i] - cs[b + _MY + i] * cs[o + i]
            if var_phi > 1e-18 and cov > 0.0:
                score[c] += cov * cov / var_phi
    best = int(np.argmax(score))
    off = 0.0
    if 0 < best < n - 1:
        den = score[best - 1] - 2.0 * score[best] + score[best + 1]
        if den < 0.0:
            off = min(0.5, max(-0.5, 0.5 * (score[best - 1] - score[best + 1]) / den))
    far = 0.0
    for c in range(n):
        if abs(c - best) * cp[CP_DCHK_STEP] >= CONFIDENT_SPREAD_S - 1e-9:
            far = max(far, score[c])
    conf = (score[best] - far) / var_y if var_y > 0.0 else 0.0
    return (best + off) * cp[CP_DCHK_STEP], conf


@kernel
def _fit(cp: np.ndarray, cs: np.ndarray, h_told: float, a: float) -> None:
    """Forgotten ridge fit h_r ~ scale h_told + bias; the dead-banded scale and bias into the state."""
    b = CS_DCHK
    h_r = cs[b + _HR]
    cs[b + _WFIT] += a * (1.0 - cs[b + _WFIT])
    for j, v in ((_FT, h_told), (_FTT, h_told * h_told), (_FH, h_r), (_FTH, h_told * h_r)):
        cs[b + j] += a * (v - cs[b + j])
    wsum = cs[b + _WFIT]
    mt, mh = cs[b + _FT] / wsum, cs[b + _FH] / wsum
    var_t = cs[b + _FTT] / wsum - mt * mt
    cov = cs[b + _FTH] / wsum - mt * mh
    if cp[CP_DCHK_STEADY] != 0.0 and (var_t > RIDGE_S2 or abs(cs[CS_MPRED_RATE]) > STEADY_RATE):  # stand aside
        cs[b + _A], cs[b + _B], cs[b + _ASIDE] = 1.0, 0.0, 1.0
        return
    cs[b + _ASIDE] = 0.0
    scale = 1.0 + _deadband((cov + RIDGE_S2) / (max(var_t, 0.0) + RIDGE_S2) - 1.0, cp[CP_DCHK_SCALE_DB])
    cs[b + _A] = scale
    cs[b + _B] = _deadband(mh - scale * mt, cp[CP_DCHK_BIAS_DB])


@kernel
def _landing_offset(cp: np.ndarray, cs: np.ndarray) -> None:
    """Over the warm-up, the sum of the told age; at its end, the offset of the first command's age at landing
    from the told age's mean over the warm-up (0 if that landing is past h_max: it was no delay)."""
    b, dt = CS_DCHK, cp[CP_DT]
    t = cs[b + _T]
    if t < cp[CP_DCHK_WARMUP] + 0.5 * dt:
        cs[b + _OFF] += cs[CS_MPRED_H]
    elif t < cp[CP_DCHK_WARMUP] + 1.5 * dt:  # the warm-up's last step
        mean = cs[b + _OFF] / max(1.0, round(cp[CP_DCHK_WARMUP] / dt))
        timed = cs[b + _LANDED] == 1.0 and cs[b + _LAND] <= cp[CP_MPRED_HMAX]
        cs[b + _OFF] = cs[b + _LAND] - mean if timed else 0.0


@kernel
def _hypothesis_delay(cp: np.ndarray, j: int, h_told: float) -> float:
    """The delay [s] hypothesis ``j`` makes of the told age: scale x told + bias, clipped to [0, h_max]."""
    d = HYP_SCALES[j // HYP_NB] * h_told + (j % HYP_NB - HYP_NB // 2) * HYP_BIAS_STEP_S
    return min(cp[CP_MPRED_HMAX], max(0.0, d))


@kernel
def _update_hypotheses(cp: np.ndarray, cs: np.ndarray, y: np.ndarray) -> None:
    """One step of the forgotten (``CP_DCHK_FIT``) least squares of y on the torque in force by each affine
    hypothesis of the told age; the one flown is kept until another explains ``HYP_CONFIDENT`` more of the
    variance of y, and is the base (scale 1, the bias nearest the landing offset) unless it explains that much
    more than the base."""
    b, dt = CS_DCHK, cp[CP_DT]
    a = dt / (cp[CP_DCHK_FIT] + dt)
    k, h = int(cs[CS_MPRED_K]), cs[CS_MPRED_H]
    cs[b + _HYP + 6] += a * (1.0 - cs[b + _HYP + 6])
    wsum = cs[b + _HYP + 6]
    var_y = 0.0
    af = dt / (HYP_SIGNAL_FILTER_S + dt)
    yf = np.empty(3)
    for i in range(3):
        cs[b + _HYP + 9 + i] += af * (y[i] - cs[b + _HYP + 9 + i])
        yf[i] = cs[b + _HYP + 9 + i]
        cs[b + _HYP + i] += a * (yf[i] - cs[b + _HYP + i])
        cs[b + _HYP + 3 + i] += a * (yf[i] * yf[i] - cs[b + _HYP + 3 + i])
        var_y += max(0.0, cs[b + _HYP + 3 + i] / wsum - (cs[b + _HYP + i] / wsum) ** 2)
    score = np.zeros(DCHK_HYPOTHESES)
    for j in range(DCHK_HYPOTHESES):
        idx = k - 1 - int(round(_hypothesis_delay(cp, j, h) / dt))
        o = b + _HYP_CAND + 12 * j
        for i in range(3):
            raw = cs[CS_MPRED_RING + 4 * (idx % PRED_RING_LEN) + 1 + i] if idx >= 0 else 0.0
            cs[o + 9 + i] += af * (raw - cs[o + 9 + i])
            phi = cs[o + 9 + i]
            cs[o + i] += a * (phi - cs[o + i])
            cs[o + 3 + i] += a * (phi * phi - cs[o + 3 + i])
            cs[o + 6 + i] += a * (yf[i] * phi - cs[o + 6 + i])
            mp = cs[o + i] / wsum
            var_phi = cs[o + 3 + i] / wsum - mp * mp
            cov = cs[o + 6 + i] / wsum - cs[b + _HYP + i] / wsum * mp
            if var_phi > 1e-18 and cov > 0.0:
                score[j] += cov * cov / var_phi
    if cs[b + _T] < HYP_MIN_S or var_y <= 0.0:
        return
    now = int(cs[b + _HYP + 7])
    off = _deadband(cs[b + _OFF], cp[CP_DCHK_BIAS_DB])
    base = HYP_UNIT * HYP_NB + min(HYP_NB - 1, max(0, int(round(off / HYP_BIAS_STEP_S)) + HYP_NB // 2))
    if now < 0:
        now = base
    best = int(np.argmax(score))
    if score[best] - score[now] >= HYP_CONFIDENT * var_y:
        now = best
    cs[b + _HYP + 7] = now if score[now] - score[base] >= HYP_CONFIDENT * var_y else base


@kernel
def delay_check_update(cp: np.ndarray, cs: np.ndarray, w: np.ndarray) -> None:
    """One control step of the check (module docstring): ``w`` (3,) the measured body rates [rad/s]; call
    before the new command is pushed. Leaves the scale and bias for ``corrected_age``."""
    b = CS_DCHK
    dt = cp[CP_DT]
    if cs[b + _LANDED] == 0.0 and cs[CS_MPRED_ECHO] == 0.5:  # none of its commands landed yet: it can time one
        cs[b + _LAND] = -1.0
    if cs[b + _INIT] == 0.0:
        cs[b + _W : b + _W + 3] = w
        cs[b + _INIT] = 1.0
        cs[b + _A] = 1.0
        cs[b + _HYP + 7] = -1.0
        return
    y = (w - cs[b + _W : b + _W + 3]) / dt
    cs[b + _W : b + _W + 3] = w
    if not (math.isfinite(y[0]) and math.isfinite(y[1]) and math.isfinite(y[2])):
        return
    if cs[b + _LANDED] == 0.0 and cs[CS_MPRED_ECHO] == 1.0:  # the first command landed: its age, whatever is told
        if cs[b + _LAND] < 0.0:  # it saw none in force before: the one in force now is its own first
            cs[b + _LAND] = cs[CS_MPRED_K] * dt
            cs[b + _LANDED] = 1.0
        else:  # a command it did not send was in force from its first step (the gateway's motors-off command
            cs[b + _LANDED] = 2.0  # before a take-off): no landing to time, the told age until the fit runs
    if cs[b + _LANDED] != 0.0:
        cs[b + _T] += dt  # time since the first landing
        _landing_offset(cp, cs)
    a = dt / (cp[CP_DCHK_MEMORY] + dt)
    _update_candidates(cp, cs, y, a)
    h_r, conf = _best_candidate(cp, cs)
    cs[b + _HR] = h_r
    if cs[CS_MPRED_ECHO] == 1.0:  # the told age lagged as the identifier's sums lag the delay they show
        h_t = cs[CS_MPRED_H]
        cs[b + _TOLDF] = h_t if cs[b + _TOLDF] == 0.0 else cs[b + _TOLDF] + a * (h_t - cs[b + _TOLDF])
    if cp[CP_DCHK_STEADY] == 3.0 and cs[b + _LANDED] != 0.0 and cs[CS_MPRED_ECHO] == 1.0:
        _update_hypotheses(cp, cs, y)
    if cs[b + _T] >= cp[CP_DCHK_WARMUP] and cs[CS_MPRED_ECHO] == 1.0 and conf >= CONFIDENT:
        _fit(cp, cs, cs[b + _TOLDF], dt / (cp[CP_DCHK_FIT] + dt))


@kernel
def _hypothesis_flown(cp: np.ndarray, cs: np.ndarray) -> int:
    """The affine hypothesis flown (check_while_changing = "affine_fit", the fit aside after the warm-up), or -1."""
    b = CS_DCHK
    if cp[CP_DCHK_STEADY] != 3.0 or cs[b + _ASIDE] == 0.0 or cs[b + _T] < cp[CP_DCHK_WARMUP] + 1.5 * cp[CP_DT]:
        return -1
    return int(cs[b + _HYP + 7])


@kernel
def corrected_age(cp: np.ndarray, cs: np.ndarray, h_told: float) -> float:
    """The told age [s] as the check corrects it (the told one until the fit has run)."""
    b = CS_DCHK
    if cs[b + _WFIT] == 0.0:  # before the fit: the first command's age at landing (none of the told value)
        return cs[b + _LAND] if cs[b + _LANDED] == 1.0 else h_told
    j = _hypothesis_flown(cp, cs)
    if j >= 0:  # the fit aside: the affine hypothesis the rates confirm best
        return _hypothesis_delay(cp, j, h_told)
    if cp[CP_DCHK_STEADY] >= 2.0 and cs[b + _ASIDE] != 0.0 and cs[b + _T] >= cp[CP_DCHK_WARMUP] + 1.5 * cp[CP_DT]:
        return max(0.0, h_told + _deadband(cs[b + _OFF], cp[CP_DCHK_BIAS_DB]))  # the fit aside: the landing's offset
    return max(0.0, cs[b + _A] * h_told + cs[b + _B])


@kernel
def check_scale(cp: np.ndarray, cs: np.ndarray) -> float:
    """The fitted scale of the told age (1 until the fit has run; the affine hypothesis's while it is flown): the
    told age's rate of change scales by it."""
    if cs[CS_DCHK + _WFIT] == 0.0:
        return 1.0
    j = _hypothesis_flown(cp, cs)
    return HYP_SCALES[j // HYP_NB] if j >= 0 else cs[CS_DCHK + _A]
