"""The desired attitude of the inner loop (pure numba kernels on the rows of ``layout.py``): R_d from the
outer loop's force tau_p and the desired yaw (eq 18, with the paper's fallbacks of Assumption 3), and its
desired body rate and acceleration (zero, or a low-pass-filtered finite difference of R_d, ``CP_RATES_MODE``:
the paper gives no way to compute them). Called by ``laws.attitude_loop``.
"""

from __future__ import annotations

import math

import numpy as np

from qdelay_sitl.control.layout import (
    CP_DT,
    CP_RATES_MODE,
    CP_RATES_TAU,
    CS_Q_INIT,
    CS_RD_PREV,
    CS_WD,
    CS_WD_DOT,
    CS_XB_PREV,
    CS_ZB_PREV,
)
from qdelay_sitl.jit import kernel
from qdelay_sitl.model.rotations import vee


@kernel
def desired_attitude(cs: np.ndarray, tau_p: np.ndarray, yaw_d: float) -> np.ndarray:
    """eq (18): columns (x_B, y_B, z_B) of R_d from tau_p and psi_d, with the paper's fallback to the
    previous z_B when |tau_p| = 0 (or is not finite)."""
    n = math.sqrt(tau_p[0] ** 2 + tau_p[1] ** 2 + tau_p[2] ** 2)
    zb = np.empty(3)
    if n > 1e-9 and math.isfinite(n):
        zb[:] = tau_p / n  # eq (18a)
        cs[CS_ZB_PREV : CS_ZB_PREV + 3] = zb
    else:
        zb[:] = cs[CS_ZB_PREV : CS_ZB_PREV + 3]
        if zb[0] == 0.0 and zb[1] == 0.0 and zb[2] == 0.0:
            zb[2] = 1.0  # no valid z_B yet (first call): level
    ya = np.array([-math.sin(yaw_d), math.cos(yaw_d), 0.0])  # eq (18b)
    xb = np.cross(ya, zb)
    nx = math.sqrt(xb[0] ** 2 + xb[1] ** 2 + xb[2] ** 2)
    if nx > 1e-9 and math.isfinite(nx):
        xb = xb / nx  # eq (18c)
        cs[CS_XB_PREV : CS_XB_PREV + 3] = xb
    else:
        xb = cs[CS_XB_PREV : CS_XB_PREV + 3].copy()
        if xb[0] == 0.0 and xb[1] == 0.0 and xb[2] == 0.0:
            xb[0] = math.cos(yaw_d)  # no valid x_B yet (first call): the desired heading
            xb[1] = math.sin(yaw_d)
    yb = np.cross(zb, xb)  # eq (18d)
    rd = np.empty((3, 3))
    for i in range(3):
        rd[i, 0] = xb[i]
        rd[i, 1] = yb[i]
        rd[i, 2] = zb[i]
    return rd


@kernel
def desired_rates(cp: np.ndarray, cs: np.ndarray, rd: np.ndarray) -> None:
    """Update the filtered desired body rate and acceleration in ``cs`` from R_d's finite difference."""
    dt = cp[CP_DT]
    rd_prev = cs[CS_RD_PREV : CS_RD_PREV + 9].copy().reshape(3, 3)
    if cp[CP_RATES_MODE] == 0.0 or cs[CS_Q_INIT] == 0.0:
        cs[CS_WD : CS_WD + 3] = 0.0
        cs[CS_WD_DOT : CS_WD_DOT + 3] = 0.0
    else:
        d = rd_prev.T @ rd
        w_raw = vee(0.5 * (d - d.T)) / dt
        a = dt / (cp[CP_RATES_TAU] + dt)
        w_old = cs[CS_WD : CS_WD + 3].copy()
        w_new = w_old + a * (w_raw - w_old)
        acc_raw = (w_new - w_old) / dt
        cs[CS_WD_DOT : CS_WD_DOT + 3] += a * (acc_raw - cs[CS_WD_DOT : CS_WD_DOT + 3])
        cs[CS_WD : CS_WD + 3] = w_new
    cs[CS_RD_PREV : CS_RD_PREV + 9] = rd.copy().reshape(9)
