"""Control laws as numba kernels on flat rows (see ``layout.py``): the paper's adaptive robust
controller (eqs 5-27), its ``nominal`` baseline (du = 0) and the Lee SE(3) baseline.

Split into a position loop (outer: state + reference -> tau_p (world ENU force) and psi_d) and an
attitude loop (inner: state + tau_p + psi_d -> u1, tau_q -> rotor speeds through the inverse mixer (4)).
Both loops are pure functions of (parameter row, state row, inputs); the state row is updated in place.

Interpretation choices (the paper leaves these open or is ambiguous):
* e_1q sign. Eq (16) as printed, ``vee(R_d^T R - R^T R_d)``, is "actual relative to desired"; with the
  "+K" feedback of eq (21) it would be positive feedback. We use ``e_1q = vee(R^T R_d - R_d^T R)``
  (desired minus actual, like e_1p = p_d - p) and ``e_1q_dot = R^T R_d w_d - w`` (eq 17 negated).
  No factor 1/2, as printed.
* s_dot in the sign test of (15)/(27): backward difference over one control period,
  ``s^T s_dot ~ s_k . (s_k - s_{k-1}) / dt`` (only the sign is used). First step: s_dot = 0.
* k_hat integration: explicit Euler over the control period; ``rate`` multiplies the +/-|s| branches
  (extension named in the paper's Section 5; rate = 1 is eq 15/27 exactly); the gamma floor branch is
  the paper's ``k_hat_dot = gamma``.
* u1 from tau_p: projection on the current body z axis (``CP_THRUST_MODE`` 0, default) or the norm.
* q_dd^d and w_d: zero, or a low-pass-filtered finite difference of R_d (``CP_RATES_MODE``).
* C_hat (eq 19): a constant matrix (the paper's Section 4 uses 0) or, for the rows the paper flies with
  "exact dynamic parameters", the rigid-body term C_hat(w) w = w x (J_hat w) of the plant's eq (2b).
* Extension, named ``thrust-to-acceleration mass estimate`` (not in the paper; off = the paper's law):
  see :func:`mass_estimate`.
* Extension, named ``delay-compensating predictor`` (not in the paper; off = the law above): the
  outer loop closes on the state predicted at the time its command takes effect, from a measured
  delay echo; see ``predictor.py``. The caller passes the reference at t + ``predictor.horizon_s``.
* Extension, named ``response-driven feedback reduction`` (not in the paper; off = the law above): the
  outer feedback moves between the tuned gains and a delay-robust floor by a weight adapted from the
  sliding variable's ringing, no delay information; see ``gain_adapt.py``.
* ||tau_p|| = 0 (Assumption 3): keep the previous z_B, as the paper says; likewise x_B when
  y_A x z_B vanishes.
"""

from __future__ import annotations

import math

import numpy as np

from qdelay_sitl.control.desired_attitude import desired_attitude, desired_rates
from qdelay_sitl.control.gain_adapt import regressor_delay_s, with_switching_term
from qdelay_sitl.control.layout import (
    CP_ALPHA_P,
    CP_ALPHA_Q,
    CP_BTPP,
    CP_BTPQ,
    CP_CHAT,
    CP_CHAT_MODE,
    CP_DOB_GAIN,
    CP_DOB_MAX,
    CP_DT,
    CP_EST_DELAY,
    CP_EST_MODE,
    CP_G,
    CP_GAMMA_P,
    CP_GAMMA_Q,
    CP_JHAT,
    CP_K0_P,
    CP_K0_Q,
    CP_K1P,
    CP_K1Q,
    CP_K2P,
    CP_K2Q,
    CP_KI_Q,
    CP_KI_QMAX,
    CP_KIND,
    CP_KMAX_P,
    CP_KMAX_Q,
    CP_LEE_KR,
    CP_LEE_KV,
    CP_LEE_KW,
    CP_LEE_KX,
    CP_MHAT,
    CP_MIXINV,
    CP_OMEGA_P,
    CP_OMEGA_Q,
    CP_PRED_MODE,
    CP_RATE_DOWN_P,
    CP_RATE_DOWN_Q,
    CP_RATE_P,
    CP_RATE_Q,
    CP_THRUST_MODE,
    CP_WMAX,
    CP_WMIN,
    CS_DOB,
    CS_EST_INIT,
    CS_IQ,
    CS_KP,
    CS_KQ,
    CS_MEST,
    CS_P_INIT,
    CS_Q_INIT,
    CS_SP_PREV,
    CS_SQ_PREV,
    CS_TAU,
    CS_TPREV,
    CS_U1,
    CS_WD,
    CS_WD_DOT,
    KIND_ADAPTIVE,
    KIND_LEE,
    KIND_NOMINAL,
)
from qdelay_sitl.control.mass_estimate import _finite_or_zero, mass_estimate
from qdelay_sitl.control.predictor import command_in_force, fixed_steps, gain_scale, horizon_steps, predict, push
from qdelay_sitl.jit import kernel
from qdelay_sitl.model.airframe import rotor_speeds_from_wrench
from qdelay_sitl.model.rotations import hat, quat_to_matrix, vee


@kernel
def switching_term(s: np.ndarray, k_hat: float, alpha: float, omega: float) -> np.ndarray:
    """eq (14)/(26): ``alpha k_hat s/|s|`` outside the boundary layer |s| >= omega, ``alpha k_hat s/omega``
    inside it. Both branches agree at |s| = omega, so the term is continuous."""
    ns = math.sqrt(s[0] ** 2 + s[1] ** 2 + s[2] ** 2)
    den = ns if ns >= omega else omega
    return alpha * k_hat * s / den


@kernel
def adapt_gain(
    k_hat: float, s: np.ndarray, s_prev: np.ndarray, gamma: float, rate: float, dt: float, rate_down: float = -1.0,
    k_max: float = math.inf,
) -> float:
    """eq (15)/(27) integrated over one step: ``+|s|`` if s^T s_dot >= 0, ``-|s|`` if < 0 while
    k_hat > gamma; ``gamma`` when k_hat <= gamma (the floor that keeps k_hat positive).

    Extension (the "tunable parameter in the adaptive laws" of the paper's Section 5): ``rate`` scales the
    ``+|s|`` branch and ``rate_down`` the ``-|s|`` branch (``rate_down < 0`` means "same as rate").
    ``rate = rate_down = 1`` is the paper's law exactly.

    Extension (projection, not in the paper): the result never exceeds ``k_max`` (inf: the paper's law). A
    30 min ground-station soak with 20 ms + 10 ms jitter + 5 % loss drifted k_hat_p from 0.5 to 1.2 in 15 min,
    then past ~2.5, where that delay destabilises the loop, and ran away."""
    ns = math.sqrt(s[0] ** 2 + s[1] ** 2 + s[2] ** 2)
    if k_hat > gamma:
        sds = s[0] * (s[0] - s_prev[0]) + s[1] * (s[1] - s_prev[1]) + s[2] * (s[2] - s_prev[2])
        down = rate if rate_down < 0.0 else rate_down
        k_dot = rate * ns if sds >= 0.0 else -down * ns
    else:
        k_dot = gamma
    k_next = k_hat + k_dot * dt
    return k_next if k_next <= k_max else k_max


@kernel(inline="always")  # IR-inlined into both loops: no call cost over the two copies it replaced
def robust_term(
    cp: np.ndarray, cs: np.ndarray, e1: np.ndarray, e1d: np.ndarray, c_btp: int, c_k0: int, c_alpha: int,
    c_omega: int, c_gamma: int, c_rate: int, c_rate_down: int, c_kmax: int, s_khat: int, s_prev: int, s_init: int,
) -> np.ndarray:
    """The adaptive robust term of one loop, the same for both (position: eqs 13-15, attitude: 25-27).

    ``s = B^T P (e_1, e_1_dot)`` (eq 13 / 25, ``B^T P`` the 3x6 block at ``cp[c_btp]``); on the loop's
    first call (``cs[s_init] == 0``) ``k_hat = k_hat0`` and ``s_prev = s``; returns the switching term
    ``du`` of eq (14) / (26) with the current ``k_hat``, then integrates ``k_hat`` by eq (15) / (27) and
    stores ``s`` as ``s_prev`` (both skipped when ``s`` is not finite). ``c_*`` index the parameter row,
    ``s_*`` the state row.
    """
    s = np.zeros(3)
    for i in range(3):
        acc = 0.0
        for j in range(3):
            acc += cp[c_btp + 6 * i + j] * e1[j] + cp[c_btp + 6 * i + 3 + j] * e1d[j]
        s[i] = acc
    if cs[s_init] == 0.0:
        cs[s_khat] = cp[c_k0]
        cs[s_prev : s_prev + 3] = s
    k_hat = cs[s_khat]
    du = switching_term(s, k_hat, cp[c_alpha], cp[c_omega])
    if _finite_or_zero(s):
        cs[s_khat] = adapt_gain(
            k_hat, s, cs[s_prev : s_prev + 3], cp[c_gamma], cp[c_rate], cp[CP_DT], cp[c_rate_down], cp[c_kmax]
        )
        cs[s_prev : s_prev + 3] = s
    return du


@kernel
def position_loop(
    cp: np.ndarray, cs: np.ndarray, x: np.ndarray, p_d: np.ndarray, v_d: np.ndarray, a_d: np.ndarray
) -> np.ndarray:
    """Outer loop: returns tau_p (3,), the desired world-frame force [N] (eq 5; Lee: f_d).

    ``cs`` (state row) is updated in place (k_hat_p, previous s_p). With the predictor on (adaptive
    only, ``CP_PRED_MODE``), p_d, v_d, a_d must be the reference at t + ``predictor.horizon_s``.
    """
    return position_law(cp, cs, x, x, p_d, v_d, a_d)


@kernel
def position_law(
    cp: np.ndarray, cs: np.ndarray, x: np.ndarray, xe: np.ndarray, p_d: np.ndarray, v_d: np.ndarray,
    a_d: np.ndarray,
) -> np.ndarray:
    """``position_loop`` with the tracking error taken on ``xe`` (the full-split predictor's state at the
    time the command takes effect, ``motor_predictor.py``) while the mass estimate reads the measured
    ``x``; ``xe = x`` is ``position_loop``."""
    kind = int(cp[CP_KIND])
    g = cp[CP_G]
    m_hat = cp[CP_MHAT]
    pred = kind == KIND_ADAPTIVE and cp[CP_PRED_MODE] != 0.0
    d = horizon_steps(cp, cs) if pred else 0
    est = kind == KIND_ADAPTIVE and cp[CP_EST_MODE] != 0.0
    est_fixed = est and cp[CP_EST_DELAY] >= 0.0  # regressor delayed by a fixed time, not the measured one
    if est:
        de = fixed_steps(cp, regressor_delay_s(cp, cs)) if est_fixed else d  # gain_adapt.py may lengthen it
        if de > 0 and cs[CS_EST_INIT] != 0.0:
            cs[CS_TPREV : CS_TPREV + 3] = command_in_force(cp, cs, de)  # regressor: the command in force
        m_hat = mass_estimate(cp, cs, x[3:6], m_hat, g)  # extension: m_hat of eq (5) estimated
    else:
        cs[CS_MEST] = m_hat
    if pred:
        xp = predict(cp, cs, x, m_hat, d)  # extension: p(t+h), v(t+h) from the commands in flight
        e1 = p_d - xp[0:3]
        e1d = v_d - xp[3:6]
    else:
        e1 = p_d - xe[0:3]  # e_1p = p_d - p
        e1d = v_d - xe[3:6]
    tau_p = np.empty(3)
    if kind == KIND_LEE:
        kx, kv = cp[CP_LEE_KX], cp[CP_LEE_KV]
        for i in range(3):
            tau_p[i] = kx * e1[i] + kv * e1d[i] + m_hat * a_d[i]
        tau_p[2] += m_hat * g
        return tau_p
    u = np.empty(3)
    for i in range(3):
        u[i] = a_d[i] + cp[CP_K1P + i] * e1[i] + cp[CP_K2P + i] * e1d[i]  # eq (7)
    if kind != KIND_NOMINAL:
        du = robust_term(  # eqs (13)-(15), added as eq (6)
            cp, cs, e1, e1d, CP_BTPP, CP_K0_P, CP_ALPHA_P, CP_OMEGA_P, CP_GAMMA_P, CP_RATE_P, CP_RATE_DOWN_P,
            CP_KMAX_P, CS_KP, CS_SP_PREV, CS_P_INIT,
        )
        cs[CS_P_INIT] = 1.0
        u = with_switching_term(cp, cs, u, du, a_d, e1, e1d, kind == KIND_ADAPTIVE)  # u + du (gain_adapt.py)
    if pred and d > 0:
        f = gain_scale(cp, d)  # extension: feedback scheduled on the measured delay
        for i in range(3):
            u[i] = a_d[i] + f * (u[i] - a_d[i])
    if est and cp[CP_DOB_GAIN] != 0.0:  # extension: cancel the disturbance the estimator sees
        lim = cp[CP_DOB_MAX]
        for i in range(3):
            u[i] += cp[CP_DOB_GAIN] * min(lim, max(-lim, -cs[CS_DOB + i]))
    for i in range(3):
        tau_p[i] = m_hat * u[i]  # eq (5)
    tau_p[2] += m_hat * g
    cs[CS_TPREV : CS_TPREV + 3] = tau_p
    if pred or est_fixed:
        push(cp, cs, tau_p)
    return tau_p


@kernel
def attitude_integral(cp: np.ndarray, cs: np.ndarray, e1: np.ndarray, u: np.ndarray) -> None:
    """Extension (not in the paper): ``u += k_iq * int e_1q dt`` in eq (21), the integral clipped to
    ``+-CP_KI_QMAX`` per axis: rejects a constant torque disturbance d_q (eq 2b) without a high K_1q."""
    lim, ki, dt = cp[CP_KI_QMAX], cp[CP_KI_Q], cp[CP_DT]
    for i in range(3):
        cs[CS_IQ + i] = min(lim, max(-lim, cs[CS_IQ + i] + dt * e1[i]))
        u[i] += ki * cs[CS_IQ + i]


@kernel
def attitude_loop(cp: np.ndarray, cs: np.ndarray, x: np.ndarray, tau_p: np.ndarray, yaw_d: float) -> np.ndarray:
    """Inner loop: tau_p, psi_d -> rotor speeds (4,) [rad/s] through the inverse mixer (4), saturated.

    Stores u1 [N] and tau_q [N m] in the state row (telemetry).
    """
    kind = int(cp[CP_KIND])
    r = quat_to_matrix(x[6:10])
    w = x[10:13]
    rd = desired_attitude(cs, tau_p, yaw_d)
    desired_rates(cp, cs, rd)
    wd = cs[CS_WD : CS_WD + 3]
    wd_dot = cs[CS_WD_DOT : CS_WD_DOT + 3]
    rtrd = r.T @ rd
    if cp[CP_THRUST_MODE] == 0.0:
        u1 = tau_p[0] * r[0, 2] + tau_p[1] * r[1, 2] + tau_p[2] * r[2, 2]  # tau_p . (R e3)
    else:
        u1 = math.sqrt(tau_p[0] ** 2 + tau_p[1] ** 2 + tau_p[2] ** 2)
    if not math.isfinite(u1) or u1 < 0.0:
        u1 = 0.0
    jhat = cp[CP_JHAT : CP_JHAT + 3]
    tau_q = np.empty(3)
    if kind == KIND_LEE:
        e_r = 0.5 * vee(rd.T @ r - r.T @ rd)  # Lee's e_R (actual relative to desired)
        e_w = w - rtrd @ wd
        jw = jhat * w
        ff = hat(w) @ (rtrd @ wd) - rtrd @ wd_dot
        for i in range(3):
            tau_q[i] = -cp[CP_LEE_KR] * e_r[i] - cp[CP_LEE_KW] * e_w[i] - jhat[i] * ff[i]
        tau_q += np.cross(w, jw)
    else:
        e1 = vee(r.T @ rd - rd.T @ r)  # -(eq 16): desired minus actual
        e1d = rtrd @ wd - w  # -(eq 17)
        qdd_d = rtrd @ wd_dot
        u = np.empty(3)
        for i in range(3):
            u[i] = qdd_d[i] + cp[CP_K1Q + i] * e1[i] + cp[CP_K2Q + i] * e1d[i]  # eq (21)
        if cp[CP_KI_Q] != 0.0:  # extension (full split): integral action on e_1q
            attitude_integral(cp, cs, e1, u)
        if kind != KIND_NOMINAL:
            u += robust_term(  # eqs (25)-(27), added as eq (20)
                cp, cs, e1, e1d, CP_BTPQ, CP_K0_Q, CP_ALPHA_Q, CP_OMEGA_Q, CP_GAMMA_Q, CP_RATE_Q, CP_RATE_DOWN_Q,
                CP_KMAX_Q, CS_KQ, CS_SQ_PREV, CS_Q_INIT,
            )
        if cp[CP_CHAT_MODE] == 0.0:
            chat = cp[CP_CHAT : CP_CHAT + 9].copy().reshape(3, 3)
            tau_q[:] = jhat * u + chat @ w  # eq (19)
        else:
            tau_q[:] = jhat * u + np.cross(w, jhat * w)  # eq (19), C_hat(w) w = w x J_hat w
    cs[CS_Q_INIT] = 1.0
    cs[CS_U1] = u1
    cs[CS_TAU : CS_TAU + 3] = tau_q
    wrench = np.empty(4)
    wrench[0] = u1
    wrench[1:4] = tau_q
    mixinv = cp[CP_MIXINV : CP_MIXINV + 16].copy().reshape(4, 4)
    return rotor_speeds_from_wrench(mixinv, wrench, cp[CP_WMIN], cp[CP_WMAX])


@kernel
def full_controller(
    cp: np.ndarray, cs: np.ndarray, x: np.ndarray, p_d: np.ndarray, v_d: np.ndarray, a_d: np.ndarray, yaw_d: float
) -> np.ndarray:
    """Position loop then attitude loop: state + reference -> rotor speeds (4,) [rad/s]."""
    tau_p = position_loop(cp, cs, x, p_d, v_d, a_d)
    return attitude_loop(cp, cs, x, tau_p, yaw_d)
