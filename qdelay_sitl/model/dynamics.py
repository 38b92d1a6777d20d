"""6-DoF quadrotor dynamics (pure; numba kernels plus a thin single-vehicle class).

Model, in ENU world / FLU body:

    m p_dd = R e3 u1 - m g e3 - d_p(t)                 (eq 2a, with tau_p = R U, eq 2c)
    J w_d  = tau_q - w x (J w) - d_q(t)                 (eq 2b with the rigid-body Coriolis term C(w) w = w x J w)
    q_d    = 1/2 q (x) (0, w)

(u1, tau_q) come from the rotor speeds through the mixer (4). Rotor speeds are saturated to the vehicle's
limits, optionally lagged by a first-order motor model (integrated exactly), and held constant over a
physics step (zero-order hold), which is integrated with classic fixed-step RK4. The quaternion is
renormalised after every step so that R stays orthonormal.

Disturbances follow the paper's shape ``d(t) = a * cos(w t + phi)`` per component (Section 4 uses
d_p = cos(0.5 t)[1 1 1] N and d_q = 0.01 cos(0.01 t)[1 1 1] N m); like eq (2) they enter on the
left-hand side, i.e. they oppose positive force/torque.

Ground (optional, off for the paper runs): a flat plane at ``ground_z_m``; when the vehicle touches it
with net downward force it rests there: position clamped, velocity and rates zeroed, roll and pitch
levelled (yaw kept). ``ground_z_m = NaN`` disables it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from qdelay_sitl.jit import kernel
from qdelay_sitl.model.airframe import VehicleParams, vehicle_mixer, wrench_from_rotor_speeds
from qdelay_sitl.model.rotations import quat_derivative, quat_to_euler_zyx, quat_to_matrix
from qdelay_sitl.model.state import STATE_DIM


@dataclass(frozen=True)
class Disturbance:
    """``d(t) = amplitude * cos(frequency * t + phase)``, per component.

    Attributes:
        force_amplitude_n: (3,) amplitude of d_p, world ENU [N].
        force_frequency_rad_s / force_phase_rad: angular frequency [rad/s] and phase [rad] of d_p.
        torque_amplitude_n_m: (3,) amplitude of d_q, body FLU [N m].
        torque_frequency_rad_s / torque_phase_rad: of d_q.
    """

    force_amplitude_n: tuple[float, float, float] = (0.0, 0.0, 0.0)
    force_frequency_rad_s: float = 0.0
    force_phase_rad: float = 0.0
    torque_amplitude_n_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    torque_frequency_rad_s: float = 0.0
    torque_phase_rad: float = 0.0

    @staticmethod
    def paper(phase_rad: float = 0.0) -> Disturbance:
        """Section 4: d_p = cos(0.5 t + phase)[1 1 1]^T, d_q = 0.01 cos(0.01 t + phase)[1 1 1]^T (the paper's
        phase is 0; the margin study's Monte Carlo draws it)."""
        return Disturbance((1.0, 1.0, 1.0), 0.5, phase_rad, (0.01, 0.01, 0.01), 0.01, phase_rad)


class PlantParams(NamedTuple):
    """Batched plant parameters (leading axis = run). Built by :func:`plant_params`."""

    mass: np.ndarray  # (N,) [kg]
    inertia: np.ndarray  # (N, 3) diagonal of J [kg m^2]
    mixer: np.ndarray  # (N, 4, 4) eq (4)
    speed_min: np.ndarray  # (N,) [rad/s]
    speed_max: np.ndarray  # (N,) [rad/s]
    rotor_tau: np.ndarray  # (N,) rotor time constant [s], 0 = none
    gravity: np.ndarray  # (N,) [m/s^2]
    dp_amp: np.ndarray  # (N, 3) [N]
    dp_freq: np.ndarray  # (N,)
    dp_phase: np.ndarray  # (N,)
    dq_amp: np.ndarray  # (N, 3) [N m]
    dq_freq: np.ndarray  # (N,)
    dq_phase: np.ndarray  # (N,)
    ground_z: np.ndarray  # (N,) [m], NaN = no ground


def plant_params(
    vehicles: list[VehicleParams], disturbances: list[Disturbance], ground_z_m: list[float] | None = None
) -> PlantParams:
    """Stack per-run vehicle and disturbance parameters into :class:`PlantParams`."""
    n = len(vehicles)
    if len(disturbances) != n:
        raise ValueError("one disturbance per vehicle")
    ground = [math.nan] * n if ground_z_m is None else list(ground_z_m)
    f = np.float64
    return PlantParams(
        mass=np.array([v.mass_kg for v in vehicles], f),
        inertia=np.array([v.inertia_kg_m2 for v in vehicles], f),
        mixer=np.array([vehicle_mixer(v) for v in vehicles], f),
        speed_min=np.array([v.rotor_speed_min_rad_s for v in vehicles], f),
        speed_max=np.array([v.rotor_speed_max_rad_s for v in vehicles], f),
        rotor_tau=np.array([v.rotor_time_constant_s for v in vehicles], f),
        gravity=np.array([v.gravity_m_s2 for v in vehicles], f),
        dp_amp=np.array([d.force_amplitude_n for d in disturbances], f),
        dp_freq=np.array([d.force_frequency_rad_s for d in disturbances], f),
        dp_phase=np.array([d.force_phase_rad for d in disturbances], f),
        dq_amp=np.array([d.torque_amplitude_n_m for d in disturbances], f),
        dq_freq=np.array([d.torque_frequency_rad_s for d in disturbances], f),
        dq_phase=np.array([d.torque_phase_rad for d in disturbances], f),
        ground_z=np.array(ground, f),
    )


@kernel
def state_derivative(x: np.ndarray, wrench: np.ndarray, t: float, pp: PlantParams, n: int) -> np.ndarray:
    """dx/dt for run ``n`` with body wrench ``(u1 [N], tau_q [N m])`` held, at time ``t`` [s]."""
    dx = np.empty(STATE_DIM)
    q = x[6:10]
    r = quat_to_matrix(q)
    m = pp.mass[n]
    cp = math.cos(pp.dp_freq[n] * t + pp.dp_phase[n])
    cq = math.cos(pp.dq_freq[n] * t + pp.dq_phase[n])
    for i in range(3):
        dx[i] = x[3 + i]
        dx[3 + i] = (r[i, 2] * wrench[0] - pp.dp_amp[n, i] * cp) / m  # eq (2a)
    dx[5] -= pp.gravity[n]
    w = x[10:13]
    jx, jy, jz = pp.inertia[n, 0], pp.inertia[n, 1], pp.inertia[n, 2]
    # eq (2b): J w_d = tau_q - w x J w - d_q
    dx[10] = (wrench[1] - (w[1] * jz * w[2] - w[2] * jy * w[1]) - pp.dq_amp[n, 0] * cq) / jx
    dx[11] = (wrench[2] - (w[2] * jx * w[0] - w[0] * jz * w[2]) - pp.dq_amp[n, 1] * cq) / jy
    dx[12] = (wrench[3] - (w[0] * jy * w[1] - w[1] * jx * w[0]) - pp.dq_amp[n, 2] * cq) / jz
    dx[6:10] = quat_derivative(q, w)
    return dx


@kernel
def rk4_step(x: np.ndarray, wrench: np.ndarray, t: float, dt: float, pp: PlantParams, n: int) -> None:
    """Advance ``x`` in place by one RK4 step of ``dt`` [s] with ``wrench`` held."""
    k1 = state_derivative(x, wrench, t, pp, n)
    k2 = state_derivative(x + 0.5 * dt * k1, wrench, t + 0.5 * dt, pp, n)
    k3 = state_derivative(x + 0.5 * dt * k2, wrench, t + 0.5 * dt, pp, n)
    k4 = state_derivative(x + dt * k3, wrench, t + dt, pp, n)
    for i in range(STATE_DIM):
        x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    qn = math.sqrt(x[6] ** 2 + x[7] ** 2 + x[8] ** 2 + x[9] ** 2)
    for i in range(6, 10):
        x[i] /= qn


@kernel
def _resolve_ground(x: np.ndarray, wrench: np.ndarray, pp: PlantParams, n: int) -> None:
    gz = pp.ground_z[n]
    if math.isnan(gz) or x[2] > gz:
        return
    r = quat_to_matrix(x[6:10])
    lift = r[2, 2] * wrench[0] - pp.mass[n] * pp.gravity[n]
    if x[5] <= 0.0 or lift <= 0.0:
        x[2] = gz
        x[3] = 0.0
        x[4] = 0.0
        x[5] = max(0.0, x[5]) if lift > 0.0 else 0.0
        x[10] = 0.0
        x[11] = 0.0
        x[12] = 0.0
        yaw = quat_to_euler_zyx(x[6:10])[2]
        x[6] = math.cos(0.5 * yaw)
        x[7] = 0.0
        x[8] = 0.0
        x[9] = math.sin(0.5 * yaw)


@kernel
def plant_step(
    x: np.ndarray, rotor: np.ndarray, rotor_cmd: np.ndarray, t: float, dt: float, pp: PlantParams, n: int
) -> None:
    """One physics step for run ``n``: saturate and lag the rotors, RK4, ground contact (all in place).

    Args:
        x: (13,) state, updated in place.
        rotor: (4,) actual rotor speeds [rad/s], updated in place (the motor model's state).
        rotor_cmd: (4,) commanded rotor speeds [rad/s]; non-finite entries are treated as the minimum.
        t / dt: current sim time and step [s].
    """
    lo, hi = pp.speed_min[n], pp.speed_max[n]
    tau = pp.rotor_tau[n]
    blend = 1.0 if tau <= 0.0 else 1.0 - math.exp(-dt / tau)
    for i in range(4):
        c = rotor_cmd[i]
        if not math.isfinite(c):
            c = lo
        c = min(hi, max(lo, c))
        rotor[i] += blend * (c - rotor[i])
    wrench = wrench_from_rotor_speeds(pp.mixer[n], rotor)  # eq (4)
    rk4_step(x, wrench, t, dt, pp, n)
    _resolve_ground(x, wrench, pp, n)


def hover_state(p_enu_m=(0.0, 0.0, 0.0), yaw_rad: float = 0.0) -> np.ndarray:
    """State at rest at ``p_enu_m`` with yaw ``yaw_rad`` (level)."""
    x = np.zeros(STATE_DIM)
    x[0:3] = p_enu_m
    x[6] = math.cos(0.5 * yaw_rad)
    x[9] = math.sin(0.5 * yaw_rad)
    return x


class Plant:
    """Single simulated vehicle (thin stateful wrapper over :func:`plant_step`).

    Args:
        vehicle: true vehicle parameters.
        disturbance: external disturbance model.
        x0: initial (13,) state.
        physics_dt_s: fixed RK4 step [s] (1 ms default).
        ground_z_m: ground height [m] or None for no ground.
    """

    def __init__(
        self,
        vehicle: VehicleParams,
        disturbance: Disturbance | None = None,
        x0: np.ndarray | None = None,
        physics_dt_s: float = 0.001,
        ground_z_m: float | None = None,
    ) -> None:
        self.vehicle = vehicle
        self.params = plant_params(
            [vehicle], [disturbance or Disturbance()], [math.nan if ground_z_m is None else ground_z_m]
        )
        self.x = (hover_state() if x0 is None else np.asarray(x0, np.float64)).copy()
        self.rotor_rad_s = np.zeros(4)
        self.dt_s = float(physics_dt_s)
        self.t_s = 0.0
        self.steps = 0

    def step(self, rotor_cmd_rad_s: np.ndarray) -> None:
        """Advance one physics step with the rotor command held."""
        plant_step(
            self.x, self.rotor_rad_s, np.asarray(rotor_cmd_rad_s, np.float64), self.t_s, self.dt_s,
            self.params, 0,
        )
        self.steps += 1
        self.t_s = self.steps * self.dt_s
