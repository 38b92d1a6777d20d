"""Rotation helpers (pure, numba-compiled). Quaternions are (w, x, y, z), Hamilton convention,
``R(q)`` maps body-frame vectors into the world frame (``R_B^W`` of the paper).
"""

import math

import numpy as np

from qdelay_sitl.jit import kernel


@kernel
def hat(v: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrix with ``hat(a) @ b == cross(a, b)``."""
    m = np.zeros((3, 3))
    m[0, 1] = -v[2]
    m[0, 2] = v[1]
    m[1, 0] = v[2]
    m[1, 2] = -v[0]
    m[2, 0] = -v[1]
    m[2, 1] = v[0]
    return m


@kernel
def vee(m: np.ndarray) -> np.ndarray:
    """Inverse of :func:`hat` for a skew-symmetric matrix (the paper's ``(.)^v`` map)."""
    out = np.empty(3)
    out[0] = m[2, 1]
    out[1] = m[0, 2]
    out[2] = m[1, 0]
    return out


@kernel
def euler_zyx_to_matrix(phi: float, theta: float, psi: float) -> np.ndarray:
    """eq (3): Z-Y-X Euler angles (roll phi, pitch theta, yaw psi) [rad] -> ``R_B^W``."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    r = np.empty((3, 3))
    r[0, 0] = cp * ct
    r[0, 1] = cp * st * sf - sp * cf
    r[0, 2] = cp * st * cf + sp * sf
    r[1, 0] = sp * ct
    r[1, 1] = sp * st * sf + cp * cf
    r[1, 2] = sp * st * cf - cp * sf
    r[2, 0] = -st
    r[2, 1] = sf * ct
    r[2, 2] = ct * cf
    return r


@kernel
def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) -> rotation matrix (body -> world)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    r = np.empty((3, 3))
    r[0, 0] = 1.0 - 2.0 * (y * y + z * z)
    r[0, 1] = 2.0 * (x * y - w * z)
    r[0, 2] = 2.0 * (x * z + w * y)
    r[1, 0] = 2.0 * (x * y + w * z)
    r[1, 1] = 1.0 - 2.0 * (x * x + z * z)
    r[1, 2] = 2.0 * (y * z - w * x)
    r[2, 0] = 2.0 * (x * z - w * y)
    r[2, 1] = 2.0 * (y * z + w * x)
    r[2, 2] = 1.0 - 2.0 * (x * x + y * y)
    return r


@kernel
def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """Rotation matrix -> unit quaternion (w, x, y, z) with w >= 0 (Shepperd's method)."""
    q = np.empty(4)
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        q[0] = 0.25 * s
        q[1] = (r[2, 1] - r[1, 2]) / s
        q[2] = (r[0, 2] - r[2, 0]) / s
        q[3] = (r[1, 0] - r[0, 1]) / s
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2.0
        q[0] = (r[2, 1] - r[1, 2]) / s
        q[1] = 0.25 * s
        q[2] = (r[0, 1] + r[1, 0]) / s
        q[3] = (r[0, 2] + r[2, 0]) / s
    elif r[1, 1] > r[2, 2]:
        s = math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2.0
        q[0] = (r[0, 2] - r[2, 0]) / s
        q[1] = (r[0, 1] + r[1, 0]) / s
        q[2] = 0.25 * s
        q[3] = (r[1, 2] + r[2, 1]) / s
    else:
        s = math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2.0
        q[0] = (r[1, 0] - r[0, 1]) / s
        q[1] = (r[0, 2] + r[2, 0]) / s
        q[2] = (r[1, 2] + r[2, 1]) / s
        q[3] = 0.25 * s
    if q[0] < 0.0:
        q = -q
    return q / math.sqrt(q[0] ** 2 + q[1] ** 2 + q[2] ** 2 + q[3] ** 2)


@kernel
def euler_zyx_from_matrix(r: np.ndarray) -> np.ndarray:
    """Rotation matrix ``R_B^W`` -> (roll phi, pitch theta, yaw psi) [rad], the inverse of eq (3) (the sine
    of the pitch clamped to [-1, 1] against rounding). The angles are those of the frame pair ``r`` maps:
    ENU/FLU inside, NED/FRD for the MAVLink edge's (``gateway/mavlink/frames.py``)."""
    out = np.empty(3)
    out[0] = math.atan2(r[2, 1], r[2, 2])
    out[1] = -math.asin(min(1.0, max(-1.0, r[2, 0])))
    out[2] = math.atan2(r[1, 0], r[0, 0])
    return out


@kernel
def quat_to_euler_zyx(q: np.ndarray) -> np.ndarray:
    """Unit quaternion -> (roll phi, pitch theta, yaw psi) [rad], the inverse of eq (3)."""
    return euler_zyx_from_matrix(quat_to_matrix(q))


def yaw_enu_of_state(x: np.ndarray) -> float:
    """Yaw [rad, ENU, from +x, counter-clockwise] of the body->world quaternion x[6:10] (w, x, y, z) of
    a state (13,): the Z-Y-X yaw of ``quat_to_euler_zyx`` written directly (plain Python, for the
    shells; one multiply-add chain, so it is the same number wherever it is used)."""
    w, qx, qy, qz = x[6], x[7], x[8], x[9]
    return math.atan2(2.0 * (w * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


@kernel
def quat_derivative(q: np.ndarray, w_body: np.ndarray) -> np.ndarray:
    """dq/dt = 0.5 * q (x) (0, w_body) for body rates ``w_body`` [rad/s]."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    p, qq, r = w_body[0], w_body[1], w_body[2]
    d = np.empty(4)
    d[0] = 0.5 * (-x * p - y * qq - z * r)
    d[1] = 0.5 * (w * p + y * r - z * qq)
    d[2] = 0.5 * (w * qq + z * p - x * r)
    d[3] = 0.5 * (w * r + x * qq - y * p)
    return d
