"""Predictor feedback for the full split (delay on the motor commands, eq 2 as written): our extension.

With ``delay_on = "all"`` the rotor speeds the controller sends at t take effect at t + h: both tau_p and
tau_q of eq (2) are delayed, and the attitude loop (16)-(27) sees a delayed plant too. The paper leaves
the delay to its robust terms (14)/(26); measured on this project, every controller then breaks within
0.03-0.09 s. Here the controller closes both loops on a *prediction* of the rigid-body state at the time
its new command takes effect (predictor feedback, Krstic, "Delay Compensation for Nonlinear, Adaptive,
and PDE Systems", Birkhauser 2009, ch. 2 and 10; its numerical form, Karafyllis & Krstic, "Predictor
Feedback for Delay Systems", Birkhauser 2017, ch. 3): the commands still in flight are known (the
controller sent them), so it integrates the nominal model forward over them from the measured state.

The model (choices where the paper is silent, named):

* The wrench of each command is the nominal mixer (4) of the rotor speeds actually sent (after the
  saturation of ``rotor_speeds_from_wrench``): (u1, tau_q). Commands before the first one hold the trim
  (u1 = m_hat g, no torque), as the plant does (``sim.step.initial_hold``).
* Rotation: eq (2b) with the controller's J_hat and C_hat, ``J_hat w_dot = tau_q - C_hat(w) w`` (C_hat(w) w =
  w x J_hat w for ``c_hat = "rigid_body"``, else the constant C_hat w), no disturbance; attitude by the
  quaternion of the body rates. Translation: eq (2a, 2c), ``p_dd = R e3 u1 / m - g e3``, with m the mass the
  controller uses in eq (5) (the mass estimate, or m_hat). One explicit step per control period, the
  command held over it (zero-order hold, as the plant holds it); rates at the step's midpoint.
* The horizon: ``"measured"``, the plant's echo of the age of the motor command in force (the age when it
  took effect, what the outer split's predictor reads), clipped to ``max_delay_s``, low-passed and blended
  with the bound's horizon (``h = (1 - w) horizon_s + w h_told``); while the link echoes but no command has
  landed, every command sent is in flight. ``"fixed_horizon"``: ``horizon_s`` from the bound, no
  measurement reaches it (the paper's premise). The delay is taken as constant over the horizon.
* Both loops then run on the predicted state with the reference at t + h: the position loop's error on
  the predicted p, v (its mass estimate still reads the measured velocity), the attitude loop on the
  predicted R, w. With an exact model and a constant delay the delay leaves both loops.

Cost: O(d) per control step (d = h / dt steps of 13 states). ``CP_MPRED_MODE`` 0 is the law without it, bit
for bit (the runner then calls ``laws.full_controller`` as before).
"""

from __future__ import annotations

import math

import numpy as np

from qdelay_sitl.control.delay_check import check_scale, corrected_age, delay_check_update
from qdelay_sitl.control.laws import attitude_loop, position_law
from qdelay_sitl.control.layout import (
    CP_CHAT,
    CP_CHAT_MODE,
    CP_DCHK_MODE,
    CP_DT,
    CP_G,
    CP_JEST_APPLY,
    CP_JEST_FAST,
    CP_JEST_MAX,
    CP_JEST_MEMORY,
    CP_JEST_MODE,
    CP_JEST_SLOW,
    CP_JHAT,
    CP_MHAT,
    CP_MIX,
    CP_MPRED_BLEND,
    CP_MPRED_HFIX,
    CP_MPRED_HMAX,
    CP_MPRED_HTAU,
    CP_MPRED_MODE,
    CS_EST_INIT,
    CS_JEST,
    CS_MEST,
    CS_MPRED_ECHO,
    CS_MPRED_H,
    CS_MPRED_K,
    CS_MPRED_RATE,
    CS_MPRED_RING,
    CS_TPREV,
    PRED_RING_LEN,
)
from qdelay_sitl.jit import kernel


@kernel
def motor_echo(cs: np.ndarray, age_s: float, cp: np.ndarray) -> None:
    """Record the told age [s] of the motor command in force (negative: the link echoes, none landed yet;
    NaN: ignored), rounded up to the control grid (a command takes effect at a control step: the plant's
    due-minus-send age and the runner's age in steps then agree). The first is taken as is, later ones
    through a low-pass of ``CP_MPRED_HTAU``; the rate of change of the filtered age is low-passed the same
    way (``CS_MPRED_RATE``)."""
    if not math.isfinite(age_s):
        return
    if age_s >= 0.0:
        tau, dt = cp[CP_MPRED_HTAU], cp[CP_DT]
        age_s = math.ceil(age_s / dt - 1e-6) * dt  # on the control grid, where a command takes effect
        if cs[CS_MPRED_ECHO] != 1.0 or tau <= 0.0:
            rate = (age_s - cs[CS_MPRED_H]) / dt if cs[CS_MPRED_ECHO] == 1.0 else 0.0
            cs[CS_MPRED_H] = age_s
        else:
            rate = dt / (tau + dt) * (age_s - cs[CS_MPRED_H]) / dt
            cs[CS_MPRED_H] += rate * dt
        a = dt / (max(tau, 0.05) + dt)
        cs[CS_MPRED_RATE] += a * (min(0.5, max(-0.5, rate)) - cs[CS_MPRED_RATE])
        cs[CS_MPRED_ECHO] = 1.0
    elif cs[CS_MPRED_ECHO] == 0.0:
        cs[CS_MPRED_ECHO] = 0.5


@kernel
def _told_age(cp: np.ndarray, cs: np.ndarray) -> float:
    """The told age [s], clipped to ``CP_MPRED_HMAX`` and blended with the bound's horizon (mode 1); while the
    link echoes and none has landed, the time since the first command (all of them are in flight)."""
    h = cs[CS_MPRED_K] * cp[CP_DT] if cs[CS_MPRED_ECHO] == 0.5 else cs[CS_MPRED_H]
    if cp[CP_DCHK_MODE] != 0.0 and cs[CS_MPRED_ECHO] == 1.0:  # checked against the rates (delay_check.py)
        h = corrected_age(cp, cs, h)
    h = min(h, cp[CP_MPRED_HMAX])
    w = cp[CP_MPRED_BLEND]
    return (1.0 - w) * cp[CP_MPRED_HFIX] + w * h if w != 1.0 else h


@kernel
def _steps(cp: np.ndarray, h: float) -> int:
    d = int(math.ceil(h / cp[CP_DT] - 1e-6))
    return 0 if d < 0 else min(d, PRED_RING_LEN - 2)


@kernel
def motor_in_flight(cp: np.ndarray, cs: np.ndarray) -> int:
    """The number of motor commands in flight (sent after the one in force): the told age in steps (mode 1),
    the fixed horizon (mode 2), 0 while the link gives no echo or the predictor is off."""
    if cp[CP_MPRED_MODE] == 2.0:
        return _steps(cp, cp[CP_MPRED_HFIX])
    if cp[CP_MPRED_MODE] == 0.0 or cs[CS_MPRED_ECHO] == 0.0:
        return 0
    return _steps(cp, _told_age(cp, cs))


@kernel
def motor_horizon(cp: np.ndarray, cs: np.ndarray) -> int:
    """Horizon d [control steps] until the command computed now takes effect. Mode 2: the fixed horizon.
    Mode 1: the told age is the delay of a command sent one age ago, so under a delay changing at rate r the
    delay now is about ``age (1 + r)`` (plus the filter's lag ``r tau``), with r the measured rate of the age."""
    if cp[CP_MPRED_MODE] != 1.0 or cs[CS_MPRED_ECHO] != 1.0:
        return motor_in_flight(cp, cs)
    h = _told_age(cp, cs)
    r = cs[CS_MPRED_RATE] * (check_scale(cp, cs) if cp[CP_DCHK_MODE] != 0.0 else 1.0)
    return _steps(cp, min(cp[CP_MPRED_HMAX], max(0.0, h * (1.0 + r) + r * cp[CP_MPRED_HTAU])))


@kernel
def _wrench_of(cp: np.ndarray, cs: np.ndarray, i: int, out: np.ndarray) -> None:
    """Wrench (u1, tau_q) of motor command ``i`` (the trim before the first)."""
    if i < 0:
        out[0] = cp[CP_MHAT] * cp[CP_G]
        out[1] = out[2] = out[3] = 0.0
        return
    a = CS_MPRED_RING + 4 * (i % PRED_RING_LEN)
    out[:] = cs[a : a + 4]


@kernel
def predict_state(cp: np.ndarray, cs: np.ndarray, x: np.ndarray, m: float, d: int, de: int) -> np.ndarray:
    """The state (13,) d control steps ahead of the measured ``x`` under the ``de`` motor commands in flight
    (each held d / de steps: a changing delay stretches or compresses them), on the nominal model (module
    docstring); d = 0 returns a copy of ``x``."""
    out = x.copy()
    if d <= 0:
        return out
    dt, g = cp[CP_DT], cp[CP_G]
    j0, j1, j2 = cp[CP_JHAT], cp[CP_JHAT + 1], cp[CP_JHAT + 2]
    rigid = cp[CP_CHAT_MODE] != 0.0
    wr = np.empty(4)
    k = int(cs[CS_MPRED_K])
    for j in range(d):  # the de commands in flight stretched over the d steps (ZOH, in order)
        _wrench_of(cp, cs, k - de + (j * de) // d if de > 0 else k - 1, wr)
        qw, qx, qy, qz = out[6], out[7], out[8], out[9]
        wx, wy, wz = out[10], out[11], out[12]
        if rigid:  # C_hat(w) w = w x J_hat w
            c0 = wy * j2 * wz - wz * j1 * wy
            c1 = wz * j0 * wx - wx * j2 * wz
            c2 = wx * j1 * wy - wy * j0 * wx
        else:
            c0 = cp[CP_CHAT] * wx + cp[CP_CHAT + 1] * wy + cp[CP_CHAT + 2] * wz
            c1 = cp[CP_CHAT + 3] * wx + cp[CP_CHAT + 4] * wy + cp[CP_CHAT + 5] * wz
            c2 = cp[CP_CHAT + 6] * wx + cp[CP_CHAT + 7] * wy + cp[CP_CHAT + 8] * wz
        ax, ay, az = (wr[1] - c0) / j0, (wr[2] - c1) / j1, (wr[3] - c2) / j2  # eq (2b)
        f = wr[0] / m  # eq (2a, 2c): R e3 u1 / m - g e3
        bx, by, bz = 2.0 * (qx * qz + qw * qy), 2.0 * (qy * qz - qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy)
        acc = (f * bx, f * by, f * bz - g)
        for j in range(3):
            out[j] += dt * out[3 + j] + 0.5 * dt * dt * acc[j]
            out[3 + j] += dt * acc[j]
        mx, my, mz = wx + 0.5 * dt * ax, wy + 0.5 * dt * ay, wz + 0.5 * dt * az  # midpoint rates
        h = 0.5 * dt
        nw = qw - h * (qx * mx + qy * my + qz * mz)
        nx = qx + h * (qw * mx + qy * mz - qz * my)
        ny = qy + h * (qw * my + qz * mx - qx * mz)
        nz = qz + h * (qw * mz + qx * my - qy * mx)
        inv = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
        out[6], out[7], out[8], out[9] = nw * inv, nx * inv, ny * inv, nz * inv
        out[10], out[11], out[12] = wx + dt * ax, wy + dt * ay, wz + dt * az
    return out


@kernel
def push_motor(cp: np.ndarray, cs: np.ndarray, rotor: np.ndarray) -> None:
    """Append the wrench of the rotor speeds just sent (nominal mixer (4)) to the ring."""
    k = int(cs[CS_MPRED_K])
    a = CS_MPRED_RING + 4 * (k % PRED_RING_LEN)
    for r in range(4):
        acc = 0.0
        for c in range(4):
            acc += cp[CP_MIX + 4 * r + c] * rotor[c] * rotor[c]
        cs[a + r] = acc
    cs[CS_MPRED_K] = k + 1.0


@kernel
def inertia_estimate(cp: np.ndarray, cs: np.ndarray, w: np.ndarray, tau_in_force: np.ndarray) -> None:
    """Extension (not in the paper): the diagonal inertia [kg m^2] from the torque in force and the measured
    body rates, per axis, into ``cs[CS_JEST + 21 : + 24]`` (J_hat until it has data).

    eq (2b) per axis, ``J_i w_dot_i = tau_i - (C w)_i - d_qi``: both sides pass the same band-pass
    ``LPF_fast - LPF_slow`` (the slow part removes d_q, near constant in the paper, and offsets; the gyroscopic
    term is neglected), so ``y = d/dt BP(w)`` and ``phi = BP(tau in force)`` satisfy ``y = phi / J``; 1/J is
    the least-squares ratio of the sums of y phi and phi^2 with exponential forgetting, J clipped to
    [J_hat / 2, max x J_hat], then low-passed before it replaces J_hat in eq (19) and the predictor. A J_hat
    below the true J makes the predictor over-predict the response to the torques in flight; the loop
    s^2 + C(s) [1 - (1 - J_hat / J) e^{-sh} (1 + sh)] then needs k_2 h (1 - J_hat / J) < ~1."""
    b = CS_JEST
    dt = cp[CP_DT]
    af, asl = dt / (cp[CP_JEST_FAST] + dt), dt / (cp[CP_JEST_SLOW] + dt)
    am, aa = dt / (cp[CP_JEST_MEMORY] + dt), dt / (cp[CP_JEST_APPLY] + dt)
    if cs[b + 21] == 0.0:  # first call
        for i in range(3):
            cs[b + i] = cs[b + 3 + i] = tau_in_force[i]
            cs[b + 6 + i] = cs[b + 9 + i] = w[i]
            cs[b + 18 + i] = cs[b + 21 + i] = cp[CP_JHAT + i]
        return
    for i in range(3):
        wf_old, ws_old = cs[b + 6 + i], cs[b + 9 + i]
        cs[b + i] += af * (tau_in_force[i] - cs[b + i])
        cs[b + 3 + i] += asl * (tau_in_force[i] - cs[b + 3 + i])
        cs[b + 6 + i] += af * (w[i] - wf_old)
        cs[b + 9 + i] += asl * (w[i] - ws_old)
        y = ((cs[b + 6 + i] - wf_old) - (cs[b + 9 + i] - ws_old)) / dt
        phi = cs[b + i] - cs[b + 3 + i]
        if math.isfinite(y) and math.isfinite(phi):
            cs[b + 12 + i] += am * (y * phi - cs[b + 12 + i])
            cs[b + 15 + i] += am * (phi * phi - cs[b + 15 + i])
        jh = cp[CP_JHAT + i]
        if cs[b + 15 + i] > 1e-8 and cs[b + 12 + i] > 0.0:
            cs[b + 18 + i] = min(cp[CP_JEST_MAX] * jh, max(0.5 * jh, cs[b + 15 + i] / cs[b + 12 + i]))
        cs[b + 21 + i] += aa * (cs[b + 18 + i] - cs[b + 21 + i])


@kernel
def predicted_controller(
    cp: np.ndarray, cs: np.ndarray, x: np.ndarray, p_d: np.ndarray, v_d: np.ndarray, a_d: np.ndarray,
    yaw_d: float, d: int,
) -> np.ndarray:
    """Both loops on the state predicted d steps ahead (the reference must be the one at t + d dt): rotor
    speeds (4,) [rad/s]; the wrench sent goes into the ring."""
    if cp[CP_DCHK_MODE] != 0.0:  # extension: the told age checked against the rates (delay_check.py)
        delay_check_update(cp, cs, x[10:13])
    de = motor_in_flight(cp, cs)
    wr = np.empty(4)
    _wrench_of(cp, cs, int(cs[CS_MPRED_K]) - 1 - de, wr)  # in force during the last step
    if cp[CP_JEST_MODE] != 0.0:  # extension: J of eq (19) and of the predictor estimated
        inertia_estimate(cp, cs, x[10:13], wr[1:4])
        cp = cp.copy()
        cp[CP_JHAT : CP_JHAT + 3] = cs[CS_JEST + 21 : CS_JEST + 24]
    m = cs[CS_MEST] if cs[CS_EST_INIT] != 0.0 else cp[CP_MHAT]
    xp = predict_state(cp, cs, x, m, d, de)
    if cs[CS_EST_INIT] != 0.0:  # the mass estimate's regressor: the thrust in force along the measured body z
        qw, qx, qy, qz = x[6], x[7], x[8], x[9]
        cs[CS_TPREV] = wr[0] * 2.0 * (qx * qz + qw * qy)
        cs[CS_TPREV + 1] = wr[0] * 2.0 * (qy * qz - qw * qx)
        cs[CS_TPREV + 2] = wr[0] * (1.0 - 2.0 * (qx * qx + qy * qy))
    tau_p = position_law(cp, cs, x, xp, p_d, v_d, a_d)
    rotor = attitude_loop(cp, cs, xp, tau_p, yaw_d)
    push_motor(cp, cs, rotor)
    return rotor
