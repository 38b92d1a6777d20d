"""Rotation helpers: hat/vee, eq (3) against the quaternion route, quaternion <-> matrix <-> ZYX Euler."""

import math

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st

from qdelay_sitl.model.rotations import (
    euler_zyx_to_matrix,
    hat,
    matrix_to_quat,
    quat_derivative,
    quat_to_euler_zyx,
    quat_to_matrix,
    vee,
)

finite = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False, allow_infinity=False)
vec3 = st.tuples(finite, finite, finite).map(lambda t: np.array(t, dtype=np.float64))
angle = st.floats(min_value=-math.pi, max_value=math.pi, allow_nan=False)
# Pitch strictly inside (-pi/2, pi/2): the ZYX parametrisation is singular (gimbal lock) at +/- pi/2.
pitch_away_from_lock = st.floats(min_value=-math.pi / 2 + 1e-3, max_value=math.pi / 2 - 1e-3, allow_nan=False)
unit = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False)
# No per-example deadline: the first call of a numba kernel loads it from cache, and the machine is shared.
relaxed = settings(deadline=None)


def _unit_quat(c):
    q = np.array(c, dtype=np.float64)
    n = np.linalg.norm(q)
    return q / n


quat = st.tuples(unit, unit, unit, unit).filter(lambda c: np.linalg.norm(c) > 0.1).map(_unit_quat)


def _qmul(a, b):
    """Hamilton product, written out independently of the code under test."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def _axis_quat(axis, a):
    q = np.zeros(4)
    q[0] = math.cos(0.5 * a)
    q[1 + axis] = math.sin(0.5 * a)
    return q


def _quat_from_zyx(phi, theta, psi):
    """Z-Y-X (yaw, then pitch, then roll about the moving axes): q = q_z(psi) q_y(theta) q_x(phi)."""
    return _qmul(_qmul(_axis_quat(2, psi), _axis_quat(1, theta)), _axis_quat(0, phi))


def _wrap(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@relaxed
@given(vec3)
def test_vee_inverts_hat_exactly(v):
    assert np.array_equal(vee(hat(v)), v)


@relaxed
@given(vec3)
def test_hat_is_skew_symmetric_and_inverted_by_vee(v):
    m = hat(v)
    assert np.array_equal(m, -m.T)
    assert np.array_equal(hat(vee(m)), m)


@relaxed
@given(vec3, vec3)
def test_hat_times_vector_is_cross_product(a, b):
    scale = 1.0 + np.linalg.norm(a) * np.linalg.norm(b)
    np.testing.assert_allclose(hat(a) @ b, np.cross(a, b), rtol=0, atol=1e-14 * scale)


@relaxed
@given(angle, pitch_away_from_lock, angle)
@example(0.0, 0.0, 0.0)
@example(0.3, -0.2, 2.5)
def test_eq3_matrix_equals_quaternion_route(phi, theta, psi):
    r_eq3 = euler_zyx_to_matrix(phi, theta, psi)
    r_quat = quat_to_matrix(_quat_from_zyx(phi, theta, psi))
    np.testing.assert_allclose(r_eq3, r_quat, rtol=0, atol=1e-14)


@relaxed
@given(angle, st.floats(min_value=-math.pi, max_value=math.pi, allow_nan=False), angle)
def test_eq3_matrix_is_a_rotation(phi, theta, psi):
    r = euler_zyx_to_matrix(phi, theta, psi)
    np.testing.assert_allclose(r.T @ r, np.eye(3), rtol=0, atol=1e-14)
    assert abs(np.linalg.det(r) - 1.0) < 1e-14


def test_eq3_small_roll_tilts_body_y_axis_up_world_z():
    # A positive roll about body x rotates body +y towards world +z (right-hand rule).
    r = euler_zyx_to_matrix(0.1, 0.0, 0.0)
    assert r[2, 1] > 0.0
    # A positive yaw rotates body +x towards world +y.
    r = euler_zyx_to_matrix(0.0, 0.0, 0.1)
    assert r[1, 0] > 0.0


@relaxed
@given(quat)
@example(np.array([0.0, 1.0, 0.0, 0.0]))  # 180 deg about x: trace -1, Shepperd's x branch
@example(np.array([0.0, 0.0, 1.0, 0.0]))  # y branch
@example(np.array([0.0, 0.0, 0.0, 1.0]))  # z branch
@example(np.array([1.0, 0.0, 0.0, 0.0]))  # identity
def test_quat_matrix_round_trip(q):
    r = quat_to_matrix(q)
    np.testing.assert_allclose(r.T @ r, np.eye(3), rtol=0, atol=1e-14)
    assert abs(np.linalg.det(r) - 1.0) < 1e-14
    q2 = matrix_to_quat(r)
    assert abs(np.linalg.norm(q2) - 1.0) < 1e-15
    assert q2[0] >= 0.0
    # q and -q are the same rotation: compare up to sign.
    err = min(np.max(np.abs(q2 - q)), np.max(np.abs(q2 + q)))
    assert err < 1e-12
    np.testing.assert_allclose(quat_to_matrix(q2), r, rtol=0, atol=1e-14)


@relaxed
@given(angle, pitch_away_from_lock, angle)
def test_quat_to_euler_inverts_eq3_away_from_gimbal_lock(phi, theta, psi):
    q = matrix_to_quat(euler_zyx_to_matrix(phi, theta, psi))
    out = quat_to_euler_zyx(q)
    # Error of roll and yaw grows like eps / cos(theta) towards the lock; 1e-3 rad away it is ~1e-13.
    assert abs(_wrap(out[0] - phi)) < 1e-9
    assert abs(out[1] - theta) < 1e-9
    assert abs(_wrap(out[2] - psi)) < 1e-9


@relaxed
@given(quat, vec3)
def test_quat_derivative_matches_half_q_times_body_rate(q, w):
    expected = 0.5 * _qmul(q, np.array([0.0, w[0], w[1], w[2]]))
    np.testing.assert_allclose(quat_derivative(q, w), expected, rtol=0, atol=1e-12 * (1.0 + np.linalg.norm(w)))
    # Tangent to the unit sphere: q . dq = 0, so |q| is preserved to first order.
    assert abs(np.dot(q, quat_derivative(q, w))) < 1e-12 * (1.0 + np.linalg.norm(w))
