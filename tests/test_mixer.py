"""Mixer of eq (4) and its saturating inverse (shared by plant and controller)."""

import math

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st

from qdelay_sitl.config.scenarios import CONFIG_DIR, load_vehicle
from qdelay_sitl.model.airframe import (
    mixer_matrix,
    rotor_speeds_from_wrench,
    vehicle_mixer,
    wrench_from_rotor_speeds,
)

PAPER = load_vehicle(CONFIG_DIR / "vehicles" / "paper.toml", 0.0)
M = vehicle_mixer(PAPER)
M_INV = np.linalg.inv(M)
# An idle floor makes the lower clip observable (the paper vehicle's floor is 0).
W_MIN, W_MAX = 100.0, PAPER.rotor_speed_max_rad_s

relaxed = settings(deadline=None)
speed_sq = st.floats(min_value=W_MIN**2, max_value=W_MAX**2, allow_nan=False)
any_float = st.floats(allow_nan=True, allow_infinity=True)
big = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)


def _wrench(u1, u2, u3, u4):
    return np.array([u1, u2, u3, u4], dtype=np.float64)


def test_mixer_matrix_is_eq4():
    ct, l, cm = 2.0, 0.5, 0.1
    expected = np.array(
        [
            [ct, ct, ct, ct],
            [0.0, l * ct, 0.0, -l * ct],
            [-l * ct, 0.0, l * ct, 0.0],
            [-ct * cm, ct * cm, -ct * cm, ct * cm],
        ]
    )
    assert np.array_equal(mixer_matrix(l, ct, cm), expected)


@relaxed
@given(st.tuples(speed_sq, speed_sq, speed_sq, speed_sq))
@example((W_MIN**2,) * 4)
@example((W_MAX**2,) * 4)
def test_given_wrench_reachable_within_limits_when_inverted_then_forward_mixer_gives_it_back(w2):
    # Given a wrench that some rotor speeds inside the limits produce (w^2 drawn inside [min^2, max^2]),
    wrench = M @ np.array(w2)
    # when it goes through the saturating inverse and the forward mixer again,
    speeds = rotor_speeds_from_wrench(M_INV, wrench, W_MIN, W_MAX)
    back = wrench_from_rotor_speeds(M, speeds)
    # then nothing was clipped and the wrench comes back to rounding error.
    np.testing.assert_allclose(speeds, np.sqrt(w2), rtol=1e-9, atol=1e-9)
    scale = np.abs(M).max(axis=1) * W_MAX**2
    assert np.all(np.abs(back - wrench) <= 1e-11 * scale)


@relaxed
@given(big, big, big, big)
def test_saturation_clips_every_rotor_into_its_limits(u1, u2, u3, u4):
    speeds = rotor_speeds_from_wrench(M_INV, _wrench(u1, u2, u3, u4), W_MIN, W_MAX)
    assert np.all(np.isfinite(speeds))
    assert np.all(speeds >= W_MIN) and np.all(speeds <= W_MAX)
    # Per-rotor clipping: a rotor whose unclipped square is inside the limits is untouched.
    w2 = M_INV @ _wrench(u1, u2, u3, u4)
    inside = (w2 >= W_MIN**2) & (w2 <= W_MAX**2)
    np.testing.assert_allclose(speeds[inside], np.sqrt(w2[inside]), rtol=1e-12)
    assert np.all(speeds[w2 > W_MAX**2] == W_MAX)
    assert np.all(speeds[w2 < W_MIN**2] == W_MIN)


@relaxed
@given(any_float, any_float, any_float, any_float)
@example(math.nan, 0.0, 0.0, 0.0)
@example(0.0, 0.0, 0.0, math.inf)
@example(-math.inf, 0.0, 0.0, 0.0)
def test_non_finite_wrench_never_yields_nan_speeds(u1, u2, u3, u4):
    wrench = _wrench(u1, u2, u3, u4)
    speeds = rotor_speeds_from_wrench(M_INV, wrench, W_MIN, W_MAX)
    assert np.all(np.isfinite(speeds))
    assert np.all(speeds >= W_MIN) and np.all(speeds <= W_MAX)
    if not np.all(np.isfinite(wrench)):
        # Every row of M^-1 mixes u1 (all rows) and the non-finite entry, so no rotor gets a number.
        assert np.all(speeds == W_MIN)


def _speeds_for(u2=0.0, u3=0.0, u4=0.0):
    hover_thrust = PAPER.mass_kg * PAPER.gravity_m_s2
    return rotor_speeds_from_wrench(M_INV, _wrench(hover_thrust, u2, u3, u4), W_MIN, W_MAX)


def test_positive_roll_torque_speeds_up_rotor_2_and_slows_rotor_4():
    hover = _speeds_for()
    w = _speeds_for(u2=0.05)
    assert w[1] > hover[1] and w[3] < hover[3]
    assert w[0] == hover[0] and w[2] == hover[2]


def test_positive_pitch_torque_speeds_up_rotor_3_and_slows_rotor_1():
    hover = _speeds_for()
    w = _speeds_for(u3=0.05)
    assert w[2] > hover[2] and w[0] < hover[0]
    assert w[1] == hover[1] and w[3] == hover[3]


def test_positive_yaw_torque_speeds_up_rotors_2_and_4():
    hover = _speeds_for()
    w = _speeds_for(u4=0.01)
    assert w[1] > hover[1] and w[3] > hover[3]
    assert w[0] < hover[0] and w[2] < hover[2]


def test_sign_conventions_match_rotor_positions_in_flu():
    # Torque of a rotor's thrust about the centre: r x F, with rotor 1 at +x, 2 at +y, 3 at -x, 4 at -y.
    l, ct = PAPER.arm_length_m, PAPER.thrust_coeff
    positions = [np.array([l, 0, 0]), np.array([0, l, 0]), np.array([-l, 0, 0]), np.array([0, -l, 0])]
    for i, r in enumerate(positions):
        w2 = np.zeros(4)
        w2[i] = 1.0
        wrench = M @ w2
        np.testing.assert_allclose(wrench[1:3], np.cross(r, [0.0, 0.0, ct])[0:2], rtol=1e-15, atol=0)


def test_equal_rotor_speeds_give_pure_thrust():
    w = np.full(4, 600.0)
    wrench = wrench_from_rotor_speeds(M, w)
    assert wrench[0] == 4 * PAPER.thrust_coeff * 600.0**2
    assert np.all(wrench[1:] == 0.0)
