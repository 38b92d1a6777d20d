"""6-DoF plant: equilibria, conservation laws, free fall, disturbance signs, ground and rotor lag."""

import math
from dataclasses import replace

import numpy as np
import pytest

from qdelay_sitl.config.scenarios import CONFIG_DIR, load_vehicle
from qdelay_sitl.model.dynamics import Disturbance, Plant, hover_state
from qdelay_sitl.model.rotations import euler_zyx_to_matrix, matrix_to_quat, quat_to_matrix

PAPER = load_vehicle(CONFIG_DIR / "vehicles" / "paper.toml", 0.0)


def _fly(plant: Plant, rotor_cmd, seconds: float) -> None:
    cmd = np.asarray(rotor_cmd, np.float64)
    for _ in range(int(round(seconds / plant.dt_s))):
        plant.step(cmd)


def test_given_hover_rotor_speed_when_level_at_rest_then_vehicle_stays_still():
    x0 = hover_state((1.0, -1.0, 2.0), yaw_rad=0.7)
    plant = Plant(PAPER, None, x0, 0.001)
    _fly(plant, np.full(4, PAPER.hover_rotor_speed_rad_s), 1.0)
    assert plant.t_s == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(plant.x[0:3], x0[0:3], rtol=0, atol=1e-12)
    np.testing.assert_allclose(plant.x[3:6], 0.0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(plant.x[6:10], x0[6:10], rtol=0, atol=1e-12)
    np.testing.assert_allclose(plant.x[10:13], 0.0, rtol=0, atol=1e-12)


def test_hover_speed_is_not_equilibrium_for_a_heavier_vehicle():
    # The equilibrium test above could pass vacuously if gravity were ignored; this one could not.
    heavy = PAPER.with_payload(0.7, 1.9, (0.02352, 0.02352, 0.02704))
    plant = Plant(heavy, None, hover_state((0.0, 0.0, 0.0)), 0.001)
    _fly(plant, np.full(4, PAPER.hover_rotor_speed_rad_s), 1.0)
    expected_dz = 0.5 * (PAPER.mass_kg / heavy.mass_kg - 1.0) * heavy.gravity_m_s2 * 1.0**2
    assert plant.x[2] == pytest.approx(expected_dz, rel=1e-9)


def _torque_free_drift(dt_s: float, duration_s: float = 10.0):
    """Relative drift of world angular momentum R J w and of 0.5 w.J w for a spinning body, no forces."""
    # Asymmetric inertia and a spin close to the intermediate axis: the body tumbles (Dzhanibekov effect),
    # so the test covers the full gyroscopic term w x J w, not a steady spin about a principal axis.
    body = replace(PAPER, gravity_m_s2=0.0, inertia_kg_m2=(0.01, 0.02, 0.03))
    j = np.array(body.inertia_kg_m2)
    x0 = hover_state((0.0, 0.0, 0.0))
    x0[6:10] = matrix_to_quat(euler_zyx_to_matrix(0.3, -0.2, 1.0))
    x0[10:13] = (0.05, 2.0, 0.05)
    plant = Plant(body, None, x0, dt_s)
    l0 = quat_to_matrix(plant.x[6:10]) @ (j * plant.x[10:13])
    e0 = 0.5 * np.sum(j * plant.x[10:13] ** 2)
    drift_l = drift_e = drift_q = 0.0
    wy_min = math.inf
    zero = np.zeros(4)  # rotors at 0 rad/s: zero wrench
    for _ in range(int(round(duration_s / dt_s))):
        plant.step(zero)
        w = plant.x[10:13]
        l = quat_to_matrix(plant.x[6:10]) @ (j * w)
        drift_l = max(drift_l, np.linalg.norm(l - l0) / np.linalg.norm(l0))
        drift_e = max(drift_e, abs(0.5 * np.sum(j * w**2) - e0) / e0)
        drift_q = max(drift_q, abs(np.linalg.norm(plant.x[6:10]) - 1.0))
        wy_min = min(wy_min, w[1])
    assert np.all(plant.x[0:6] == 0.0)  # no force: the centre of mass does not move
    return drift_l, drift_e, drift_q, wy_min, float(np.linalg.norm(x0[10:13]))


def test_torque_free_body_conserves_angular_momentum_and_energy_within_rk4_bound():
    dt, duration = 0.001, 10.0
    drift_l, drift_e, drift_q, wy_min, w_norm = _torque_free_drift(dt, duration)
    # RK4's global error is O(T h^4) with a constant set by the flow's rate, here |w| ~ 2 rad/s:
    # relative drift <~ T |w|^5 h^4 = 10 * 32 * 1e-12 = 3.2e-10. We allow 1e-9 (measured ~1e-13);
    # a first-order integrator (error ~ T |w|^2 h ~ 4e-2) or a wrong gyroscopic term (O(1)) fails it.
    bound = 3.0 * duration * w_norm**5 * dt**4
    assert bound < 1.1e-9
    assert drift_l < bound
    assert drift_e < bound
    assert drift_q < 1e-14  # renormalised every step
    assert wy_min < 0.0  # the body did tumble: the spin about y reversed


def test_torque_free_drift_shrinks_like_h_to_the_fourth():
    coarse = _torque_free_drift(0.004, 10.0)[0]
    fine = _torque_free_drift(0.002, 10.0)[0]
    # Fourth order: halving h divides the drift by ~16 (measured 16.0); anything below 8 is not RK4.
    assert coarse / fine > 8.0


def test_free_fall_matches_half_g_t_squared():
    z0 = 50.0
    plant = Plant(PAPER, None, hover_state((0.3, 0.4, z0)), 0.001)
    _fly(plant, np.zeros(4), 2.0)
    g = PAPER.gravity_m_s2
    # RK4 is exact for a quadratic in t; only rounding remains.
    assert plant.x[2] == pytest.approx(z0 - 0.5 * g * 2.0**2, abs=1e-9)
    assert plant.x[5] == pytest.approx(-g * 2.0, abs=1e-9)
    assert plant.x[0] == 0.3 and plant.x[1] == 0.4


def test_positive_force_disturbance_pushes_vehicle_towards_minus_x():
    # eq (2a): m p_dd + g + d_p = tau_p, so a constant d_p = +1 N along x accelerates the vehicle by -1/m.
    d = Disturbance(force_amplitude_n=(1.0, 0.0, 0.0), force_frequency_rad_s=0.0)
    plant = Plant(PAPER, d, hover_state((0.0, 0.0, 0.0)), 0.001)
    _fly(plant, np.full(4, PAPER.hover_rotor_speed_rad_s), 1.0)
    assert plant.x[0] == pytest.approx(-0.5 / PAPER.mass_kg * 1.0**2, rel=1e-9)
    assert abs(plant.x[1]) < 1e-12 and abs(plant.x[2]) < 1e-9


def test_positive_torque_disturbance_gives_negative_roll_acceleration():
    # eq (2b): J w_d + C w + d_q = tau_q, so d_q = +0.01 N m about x gives w_x_dot = -0.01 / J_xx.
    d = Disturbance(torque_amplitude_n_m=(0.01, 0.0, 0.0), torque_frequency_rad_s=0.0)
    plant = Plant(PAPER, d, hover_state((0.0, 0.0, 0.0)), 0.001)
    _fly(plant, np.full(4, PAPER.hover_rotor_speed_rad_s), 0.1)
    assert plant.x[10] == pytest.approx(-0.01 / PAPER.inertia_kg_m2[0] * 0.1, rel=1e-9)


def test_paper_force_disturbance_follows_cosine_of_time():
    # The force part of Disturbance.paper(), d_p = cos(0.5 t)[1 1 1] N (its torque part would tilt the
    # vehicle): with hover thrust each axis obeys p_dd = -cos(0.5 t) / m, so p(t) = -4 (1 - cos(0.5 t)) / m.
    paper = Disturbance.paper()
    d = Disturbance(paper.force_amplitude_n, paper.force_frequency_rad_s, paper.force_phase_rad)
    plant = Plant(PAPER, d, hover_state((0.0, 0.0, 0.0)), 0.001)
    _fly(plant, np.full(4, PAPER.hover_rotor_speed_rad_s), 2.0)
    expected = -4.0 * (1.0 - math.cos(0.5 * 2.0)) / PAPER.mass_kg
    np.testing.assert_allclose(plant.x[0:3], expected, rtol=1e-9)


def test_given_ground_when_rotors_below_weight_then_vehicle_rests_at_ground():
    plant = Plant(PAPER, None, hover_state((0.0, 0.0, 0.0), yaw_rad=0.4), 0.001, ground_z_m=0.0)
    _fly(plant, np.full(4, 0.5 * PAPER.hover_rotor_speed_rad_s), 1.0)
    assert plant.x[2] == 0.0
    assert np.all(plant.x[3:6] == 0.0)
    np.testing.assert_allclose(plant.x[6:10], hover_state((0, 0, 0), yaw_rad=0.4)[6:10], atol=1e-12)


def test_given_ground_when_thrust_exceeds_weight_then_vehicle_takes_off():
    plant = Plant(PAPER, None, hover_state((0.0, 0.0, 0.0)), 0.001, ground_z_m=0.0)
    w = 1.2 * PAPER.hover_rotor_speed_rad_s
    _fly(plant, np.full(4, w), 1.0)
    a = 4.0 * PAPER.thrust_coeff * w**2 / PAPER.mass_kg - PAPER.gravity_m_s2
    assert plant.x[2] == pytest.approx(0.5 * a * 1.0**2, rel=1e-9)
    assert plant.x[5] == pytest.approx(a * 1.0, rel=1e-9)


def test_given_ground_when_falling_onto_it_then_vehicle_stops_at_ground():
    plant = Plant(PAPER, None, hover_state((0.0, 0.0, 1.0)), 0.001, ground_z_m=0.0)
    _fly(plant, np.zeros(4), 1.0)  # falls 1 m in ~0.45 s
    assert plant.x[2] == 0.0 and plant.x[5] == 0.0


def test_without_ground_vehicle_falls_through_z_zero():
    plant = Plant(PAPER, None, hover_state((0.0, 0.0, 0.0)), 0.001)
    _fly(plant, np.zeros(4), 0.1)
    assert plant.x[2] < 0.0


def test_rotor_lag_is_first_order_response_to_a_step():
    tau = 0.05
    lagged = replace(PAPER, rotor_time_constant_s=tau)
    plant = Plant(lagged, None, hover_state((0.0, 0.0, 10.0)), 0.001)
    cmd = np.full(4, 800.0)
    for k in range(1, 201):
        plant.step(cmd)
        # The lag is integrated exactly over each held step: w(t) = c (1 - exp(-t / tau)).
        expected = 800.0 * (1.0 - math.exp(-k * 0.001 / tau))
        np.testing.assert_allclose(plant.rotor_rad_s, expected, rtol=1e-12)
    assert plant.rotor_rad_s[0] == pytest.approx(800.0 * (1.0 - math.exp(-4.0)), rel=1e-12)


def test_without_lag_rotor_follows_command_at_once():
    plant = Plant(PAPER, None, hover_state((0.0, 0.0, 10.0)), 0.001)
    plant.step(np.array([100.0, 200.0, 300.0, 400.0]))
    assert np.array_equal(plant.rotor_rad_s, [100.0, 200.0, 300.0, 400.0])


def test_plant_saturates_commands_and_treats_nan_as_minimum():
    floor = replace(PAPER, rotor_speed_min_rad_s=50.0)
    plant = Plant(floor, None, hover_state((0.0, 0.0, 10.0)), 0.001)
    plant.step(np.array([5000.0, -10.0, math.nan, math.inf]))
    assert np.array_equal(plant.rotor_rad_s, [PAPER.rotor_speed_max_rad_s, 50.0, 50.0, 50.0])
    assert np.all(np.isfinite(plant.x))
