"""NED/FRD <-> ENU/FLU conversions of gateway.mavlink.frames: round trips and physical meaning."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gateway.mavlink import frames as fr

finite = st.floats(-1e4, 1e4, allow_nan=False)
vec3 = st.tuples(finite, finite, finite).map(np.array)
angle = st.floats(-math.pi, math.pi, allow_nan=False)
unit_quat = (
    st.tuples(*(st.floats(-1, 1, allow_nan=False) for _ in range(4)))
    .map(np.array)
    .filter(lambda q: np.linalg.norm(q) > 0.1)
    .map(lambda q: q / np.linalg.norm(q))
)

R_NED_ENU = np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, -1]])
R_FLU_FRD = np.diag([1.0, -1, -1])


@given(vec3)
def test_vectors_round_trip(v):
    assert np.allclose(fr.enu_from_ned(fr.ned_from_enu(v)), v)
    assert np.allclose(fr.flu_from_frd(fr.frd_from_flu(v)), v)


def test_given_up_and_east_in_enu_when_converted_then_ned_says_down_negative_and_east():
    assert np.allclose(fr.ned_from_enu([0, 0, 5.0]), [0, 0, -5.0])
    assert np.allclose(fr.ned_from_enu([3.0, 0, 0]), [0, 3.0, 0])  # east
    assert np.allclose(fr.ned_from_enu([0, 2.0, 0]), [2.0, 0, 0])  # north
    assert np.allclose(fr.frd_from_flu([0, 1.0, 0]), [0, -1.0, 0])  # left is -right


@given(unit_quat)
def test_quaternion_round_trip_and_matrix_identity(q):
    q_ned = fr.quat_ned_frd_from_enu_flu(q)
    back = fr.quat_enu_flu_from_ned_frd(q_ned)
    assert np.allclose(fr.quat_to_matrix(back), fr.quat_to_matrix(q), atol=1e-9)
    # R_ned_frd = R_ned_enu R_enu_flu R_flu_frd
    expect = R_NED_ENU @ fr.quat_to_matrix(q) @ R_FLU_FRD
    assert np.allclose(fr.quat_to_matrix(q_ned), expect, atol=1e-9)
    assert q_ned[0] >= 0.0


@given(unit_quat, vec3)
def test_body_vector_maps_consistently_through_both_frame_pairs(q, v_flu):
    world_enu = fr.quat_to_matrix(q) @ v_flu
    world_ned = fr.quat_to_matrix(fr.quat_ned_frd_from_enu_flu(q)) @ fr.frd_from_flu(v_flu)
    assert np.allclose(fr.ned_from_enu(world_enu), world_ned, atol=1e-6)


@given(angle)
def test_yaw_round_trip_and_level_attitude_heading(yaw_enu):
    assert math.isclose(math.cos(fr.yaw_enu_from_ned(fr.yaw_ned_from_enu(yaw_enu)) - yaw_enu), 1.0, abs_tol=1e-12)
    q = fr.quat_from_euler(0.0, 0.0, yaw_enu)
    roll, pitch, yaw_ned = fr.euler_from_quat(fr.quat_ned_frd_from_enu_flu(q))
    assert abs(roll) < 1e-9 and abs(pitch) < 1e-9
    assert math.isclose(math.cos(yaw_ned - fr.yaw_ned_from_enu(yaw_enu)), 1.0, abs_tol=1e-9)


def test_given_nose_east_in_enu_then_ned_heading_is_90_degrees():
    assert math.isclose(fr.yaw_ned_from_enu(0.0), math.pi / 2)
    assert math.isclose(fr.yaw_ned_from_enu(math.pi / 2), 0.0, abs_tol=1e-12)  # north


def test_given_nose_down_pitch_in_flu_then_frd_pitch_is_negative():
    # FLU: positive rotation about +y (left) takes the nose down; FRD pitch is positive nose up.
    q = fr.quat_from_euler(0.0, 0.2, 0.0)
    roll, pitch, _ = fr.euler_from_quat(fr.quat_ned_frd_from_enu_flu(q))
    assert math.isclose(pitch, -0.2, abs_tol=1e-9) and abs(roll) < 1e-9


@given(st.floats(-math.pi / 2 + 0.01, math.pi / 2 - 0.01), angle, angle)
def test_euler_round_trip(pitch, roll, yaw):
    r2, p2, y2 = fr.euler_from_quat(fr.quat_from_euler(roll, pitch, yaw))
    m_back = fr.quat_to_matrix(fr.quat_from_euler(r2, p2, y2))
    assert np.allclose(m_back, fr.quat_to_matrix(fr.quat_from_euler(roll, pitch, yaw)))


@settings(max_examples=200)
@given(
    st.sampled_from(["wgs84", "flat"]),
    st.floats(-80, 80),
    st.floats(-179.9, 179.9),
    st.floats(-100, 3000),
    st.tuples(*(st.floats(-5000, 5000) for _ in range(2)), st.floats(-100, 2000)).map(np.array),
)
def test_local_global_round_trip(method, lat, lon, alt, p):
    geo = fr.GeoReference(lat, lon, alt, method)
    la, lo, al = geo.global_from_enu(p)
    assert np.allclose(geo.enu_from_global(la, lo, al), p, atol=1e-6)


def test_given_100m_north_then_latitude_grows_by_about_0_0009_degrees():
    geo = fr.GeoReference(47.397742, 8.545594, 488.0)
    la, lo, al = geo.global_from_enu([0.0, 100.0, 10.0])
    assert math.isclose(la - 47.397742, 100.0 / 111_200.0, rel_tol=5e-3)
    assert abs(lo - 8.545594) < 1e-9
    assert math.isclose(al, 498.0, abs_tol=1e-3)  # tangent-plane drop over 100 m is ~0.8 mm
    flat = fr.GeoReference(47.397742, 8.545594, 488.0, "flat")
    assert np.allclose(flat.global_from_enu([0.0, 100.0, 10.0]), (la, lo, al), atol=1e-4)


@pytest.mark.parametrize("bad", [(float("nan"), 0, 0), (95.0, 0, 0), (0, 200.0, 0), (0, 0, float("inf"))])
def test_bad_home_is_rejected(bad):
    with pytest.raises(ValueError):
        fr.GeoReference(*bad)


@given(vec3, angle)
def test_heading_rotation_keeps_length_and_forward_means_nose_direction(v, yaw):
    out = fr.rotate_yaw_enu(v, yaw)
    assert np.isclose(np.linalg.norm(out), np.linalg.norm(v), rtol=1e-9, atol=1e-9)
    fwd = fr.rotate_yaw_enu([1.0, 0, 0], yaw)
    assert np.allclose(fwd, [math.cos(yaw), math.sin(yaw), 0.0])


@settings(deadline=None)  # the first example loads the kernel from numba's cache
@given(unit_quat)
def test_given_a_quaternion_then_the_telemetry_euler_angles_are_the_models_zyx_angles(q):
    # frames.euler_from_quat is the model's quat_to_euler_zyx run as plain Python (no numba compile in the
    # MAVLink thread): the same functions, so the same numbers to the bit
    from qdelay_sitl.model.rotations import quat_to_euler_zyx

    assert np.array_equal(np.array(fr.euler_from_quat(q)).view(np.int64), quat_to_euler_zyx(q).view(np.int64))
