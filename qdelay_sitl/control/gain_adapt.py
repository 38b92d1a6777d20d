"""Response-driven feedback reduction of the outer loop: an adaptive-robust extension beyond the paper (numba
kernel, inlined into ``laws.position_law``); see :func:`feedback_weight`.

The paper's law (eqs 5-15) is told only the delay's bound h_max; its gains K_1p, K_2p and the switching term
(14) fix the loop's crossover, hence how much delay the loop carries (a PD loop K1 = K2 = 1 on a double
integrator keeps about 0.71 s; gains high enough to track well at small delays keep much less). The paper
adapts k_hat (eq 15) from the sliding variable s; here, in the same spirit, a second adaptive parameter, the
weight rho in [0, 1], moves the feedback between the tuned gains (rho = 1) and a delay-robust floor (rho = 0)
from what the response shows, never from a delay measurement:

    s_hp   = s - LPF_{T_h}(s)                            (the part of s faster than the reference)
    E      = LPF_{T_e}(|s_hp|^2)                         (its recent energy)
    rho_dot = -gamma_down (sqrt(E) / sigma_0 - 1)   if E > sigma_0^2   (a loop that rings: reduce)
            = +gamma_up                              otherwise          (recover slowly)
    rho in [0, 1] (projection)

    u_p = a_d + rho (K_1p e_1p + K_2p e_1p_dot + du_p) + (1 - rho) (K_1f e_1p + K_2f e_1p_dot)

(eq 7 and eq 6 with the floor's K_f beside the tuned K). A delay beyond the tuned gains' margin shows as an
oscillation of s near the loop's crossover, well above the reference's frequency, that grows: its energy
pulls rho down until the floor's gains, whose margin covers the bound, carry the loop; rho then recovers at
gamma_up, slowly, so that the loop spends little time ringing. What the paper leaves open and we chose: the
floor's gains (from a linear analysis of the predictor loop over [0, h_max], stated in the controller file),
the detector (a first-order high-pass and an energy filter) and its four constants. Off
(``CP_GA_MODE`` = 0): the paper's eq (6)-(7) bit for bit.

The same weight moves the mass estimate's fixed regressor delay (``laws.mass_estimate``, extension A) from
its tuned value at rho = 1 toward a longer one at rho = 0 (:func:`regressor_delay_s`): a ringing loop is
the sign of a delay beyond what the tuned set carries, and the estimate's loop (command -> delay ->
acceleration -> estimate) tolerates a regressor delay longer than the true one far better than a shorter one.
"""

from __future__ import annotations

import math

import numpy as np

from qdelay_sitl.control.layout import (
    CP_DT,
    CP_EST_DELAY,
    CP_GA_DOWN,
    CP_GA_EST_DELAY,
    CP_GA_K1F,
    CP_GA_K2F,
    CP_GA_MODE,
    CP_GA_RHO0,
    CP_GA_SIGMA,
    CP_GA_TE,
    CP_GA_THP,
    CP_GA_UP,
    CS_GA_E,
    CS_GA_INIT,
    CS_GA_RHO,
    CS_GA_SLP,
    CS_SP_PREV,
)
from qdelay_sitl.jit import kernel


@kernel
def feedback_weight(cp: np.ndarray, cs: np.ndarray, s: np.ndarray) -> float:
    """One step of the weight rho in [0, 1] (module docstring) from the sliding variable ``s`` (3,) of eq (13);
    returns the rho to use at this step (the one before the update). A non-finite ``s`` leaves the state as
    it was. The first call starts the low-pass at ``s``, the energy at 0 and rho at ``CP_GA_RHO0``."""
    if cs[CS_GA_INIT] == 0.0:
        cs[CS_GA_RHO] = cp[CP_GA_RHO0]
        cs[CS_GA_SLP : CS_GA_SLP + 3] = s
        cs[CS_GA_E] = 0.0
        cs[CS_GA_INIT] = 1.0
    rho = cs[CS_GA_RHO]
    if not (math.isfinite(s[0]) and math.isfinite(s[1]) and math.isfinite(s[2])):
        return rho
    dt = cp[CP_DT]
    a_h = dt / (cp[CP_GA_THP] + dt)
    a_e = dt / (cp[CP_GA_TE] + dt)
    e2 = 0.0
    for i in range(3):
        cs[CS_GA_SLP + i] += a_h * (s[i] - cs[CS_GA_SLP + i])
        e2 += (s[i] - cs[CS_GA_SLP + i]) ** 2
    cs[CS_GA_E] += a_e * (e2 - cs[CS_GA_E])
    sigma = cp[CP_GA_SIGMA]
    if cs[CS_GA_E] > sigma * sigma:
        rho_dot = -cp[CP_GA_DOWN] * (math.sqrt(cs[CS_GA_E]) / sigma - 1.0)
    else:
        rho_dot = cp[CP_GA_UP]
    cs[CS_GA_RHO] = min(1.0, max(0.0, rho + dt * rho_dot))
    return rho


@kernel(inline="always")  # IR-inlined into the position loop, as the u += du it replaces
def with_switching_term(
    cp: np.ndarray, cs: np.ndarray, u: np.ndarray, du: np.ndarray, a_d: np.ndarray, e1: np.ndarray, e1d: np.ndarray,
    adaptive: bool,
) -> np.ndarray:
    """eq (6) with eq (7)'s ``u`` (3,) and the switching term ``du`` (3,) of eq (14): ``u + du`` when the
    extension is off (``CP_GA_MODE`` 0) or the controller is not the adaptive one; else the blend of the module
    docstring, ``a_d + rho (u - a_d + du) + (1 - rho) (K_1f e1 + K_2f e1d)``, rho from :func:`feedback_weight`."""
    if not adaptive or cp[CP_GA_MODE] == 0.0:
        return u + du
    rho = feedback_weight(cp, cs, cs[CS_SP_PREV : CS_SP_PREV + 3])  # s of this step (laws.robust_term stores it)
    out = np.empty(3)
    for i in range(3):
        floor = cp[CP_GA_K1F + i] * e1[i] + cp[CP_GA_K2F + i] * e1d[i]
        out[i] = a_d[i] + rho * (u[i] - a_d[i] + du[i]) + (1.0 - rho) * floor
    return out


@kernel
def regressor_delay_s(cp: np.ndarray, cs: np.ndarray) -> float:
    """The estimator's fixed regressor delay [s]: ``CP_EST_DELAY`` at rho = 1, ``CP_GA_EST_DELAY`` at rho = 0,
    linear between, with the rho of the previous step (``CP_GA_RHO0`` before the first); ``CP_EST_DELAY`` when
    the extension is off or ``CP_GA_EST_DELAY`` < 0."""
    d1 = cp[CP_EST_DELAY]
    d0 = cp[CP_GA_EST_DELAY]
    if cp[CP_GA_MODE] == 0.0 or d0 < 0.0:
        return d1
    rho = cs[CS_GA_RHO] if cs[CS_GA_INIT] != 0.0 else cp[CP_GA_RHO0]
    return d0 + rho * (d1 - d0)
