"""A full (p, v, a) offboard setpoint with a finite but absurd velocity or acceleration (1e38, found by the
MAVLink fuzz of the robustness suite while hovering: the vehicle was thrown about the sky and down to
0.5 m) is flown within the shaping limits, like PX4 constrains offboard setpoints; a feasible one is
passed through unchanged."""

from __future__ import annotations

import numpy as np
import pytest

from gateway.mavlink.flight.shaper import ShaperLimits, shape
from gateway.mavlink.flight.target import Target

LIM = ShaperLimits()


@pytest.mark.parametrize("v, a", [((1e38, 0, 0), (0, 0, 0)), ((0, -1e38, 1e38), (0, 0, 0)),
                                  ((0, 0, 0), (1e38, -1e38, -1e38)), ((0, 0, -1e38), (0, 0, 1e38))])
def test_given_absurd_feedforward_when_passed_through_then_reference_within_limits(v, a):
    sh = Target(LIM, np.array([0.0, 0.0, 2.0]), 0.0)
    sh.pass_through(0.0, [0.0, 0.0, 2.0], v, a)
    for t in (0.0, 0.1, 0.5, 1.0):
        p, vv, aa, _ = shape(sh, t, 0.004)
        assert np.hypot(vv[0], vv[1]) <= LIM.v_xy_max_m_s + 1e-9 + LIM.a_xy_max_m_s2 * LIM.hold_extrapolation_s
        assert -LIM.v_down_max_m_s - LIM.a_z_max_m_s2 * 0.5 - 1e-9 <= vv[2] <= LIM.v_up_max_m_s + LIM.a_z_max_m_s2 * 0.5
        assert np.hypot(aa[0], aa[1]) <= LIM.a_xy_max_m_s2 + 1e-9 and abs(aa[2]) <= LIM.a_z_max_m_s2 + 1e-9
        assert np.linalg.norm(p - [0.0, 0.0, 2.0]) < 5.0


def test_given_feasible_trajectory_point_when_passed_through_then_unchanged():
    sh = Target(LIM, np.array([0.0, 0.0, 2.0]), 0.0)
    sh.pass_through(0.0, [1.0, 0.5, 2.0], [0.5, -0.25, 0.1], [-0.25, 0.1, 0.0])
    p, v, a, _ = shape(sh, 0.0, 0.004)
    assert np.allclose(p, [1.0, 0.5, 2.0]) and np.allclose(v, [0.5, -0.25, 0.1]) and np.allclose(a, [-0.25, 0.1, 0])


@pytest.mark.parametrize("p", [(0.0, 0.0, -1e38), (1e38, 0.0, 2.0), (0.0, -1e38, 1e38), (30.0, -40.0, 2.0)])
def test_given_a_full_setpoint_far_from_the_reference_when_passed_through_then_it_is_flown_to_shaped(p):
    """Issue 26: the fuzz's SET_POSITION_TARGET_LOCAL_NED with every field used and z = 1e38 (NED) was a
    reference 1e38 m below the vehicle for one control step: the adaptive gain wound up to -3e33 and the
    vehicle fell in Offboard. A full setpoint that is no continuation of the reference is shaped instead."""
    sh = Target(LIM, np.array([0.0, 0.0, 2.0]), 0.0)
    sh.pass_through(0.0, p, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert sh.kind == sh.POSITION
    for k in range(1, 26):
        q, vv, aa, _ = shape(sh, 0.004 * k, 0.004)
        assert np.hypot(vv[0], vv[1]) <= LIM.v_xy_max_m_s + 1e-9 and abs(aa[2]) <= LIM.a_z_max_m_s2 + 1e-9
    assert np.linalg.norm(q - [0.0, 0.0, 2.0]) < 0.1  # 0.1 s later: moving off within the limits, no jump
