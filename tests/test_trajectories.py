"""Reference trajectories: the paper's Section 4 trajectory and its analytic derivatives; hover setpoints."""

import numpy as np

from qdelay_sitl.trajectories import TRAJECTORIES, hover_trajectory, paper_trajectory


def test_paper_trajectory_is_section_4():
    t = np.array([0.0, 1.0, 7.5, 60.0])
    p, _, _, yaw = paper_trajectory(t)
    e = np.exp(-t)
    np.testing.assert_allclose(p[:, 0], 1.0 + np.cos(0.5 * t) - e, rtol=0, atol=1e-15)
    np.testing.assert_allclose(p[:, 1], np.sin(0.5 * t) - e, rtol=0, atol=1e-15)
    np.testing.assert_allclose(p[:, 2], 2.0 * (1.0 - e) + np.sin(0.1 * t), rtol=0, atol=1e-15)
    assert np.all(yaw == 0.0)
    np.testing.assert_allclose(p[0], [1.0, -1.0, 0.0], atol=1e-15)
    assert TRAJECTORIES["paper"] is paper_trajectory


def test_paper_trajectory_derivatives_match_central_differences():
    t = np.linspace(0.0, 60.0, 601)
    h = 1e-5
    p, v, a, _ = paper_trajectory(t)
    p_plus, v_plus, _, _ = paper_trajectory(t + h)
    p_minus, v_minus, _, _ = paper_trajectory(t - h)
    # Central differences are O(h^2) accurate (~1e-10 here); rounding adds ~eps/h ~ 1e-11.
    np.testing.assert_allclose(v, (p_plus - p_minus) / (2 * h), rtol=0, atol=1e-8)
    np.testing.assert_allclose(a, (v_plus - v_minus) / (2 * h), rtol=0, atol=1e-8)
    assert p.shape == v.shape == a.shape == (601, 3)


def test_hover_trajectory_holds_a_setpoint():
    f = hover_trajectory((1.0, 2.0, 3.0), yaw_rad=0.5)
    p, v, a, yaw = f(np.arange(5) * 0.1)
    assert np.array_equal(p, np.tile([1.0, 2.0, 3.0], (5, 1)))
    assert np.all(v == 0.0) and np.all(a == 0.0) and np.all(yaw == 0.5)
    p[0, 0] = 99.0  # results are fresh arrays, not views of the setpoint
    assert np.array_equal(f(np.zeros(1))[0], [[1.0, 2.0, 3.0]])
