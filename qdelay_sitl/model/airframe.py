"""Vehicle model parameters and the rotor mixer of eq (4), shared by plant and controller.

Rotor layout ("+" configuration, FLU body): rotor 1 front (+x), 2 left (+y), 3 back (-x), 4 right (-y).
Rotors 1 and 3 spin counter-clockwise seen from above (reaction torque -C_T C_M w^2 about +z),
rotors 2 and 4 clockwise, which is the sign pattern of the fourth row of eq (4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from qdelay_sitl.jit import kernel

GRAVITY_M_S2 = 9.81


@dataclass(frozen=True)
class VehicleParams:
    """Physical parameters of one quadrotor (true values, as the plant simulates them).

    Attributes:
        name: identifier, e.g. ``"paper"``.
        mass_kg: total mass including payload [kg].
        inertia_kg_m2: diagonal of the body inertia J about the centre of mass (FLU) [kg m^2].
        arm_length_m: centre-to-rotor distance l [m].
        thrust_coeff: C_T, rotor thrust per squared rotor speed [N s^2 / rad^2].
        moment_coeff_m: C_M, rotor drag torque per unit thrust [m] (eq 4 uses C_T C_M).
        rotor_speed_min_rad_s / rotor_speed_max_rad_s: rotor speed saturation [rad/s].
        rotor_time_constant_s: first-order rotor lag; 0 disables it (the paper's runs).
        gravity_m_s2: gravitational acceleration [m/s^2].
    """

    name: str
    mass_kg: float
    inertia_kg_m2: tuple[float, float, float]
    arm_length_m: float
    thrust_coeff: float
    moment_coeff_m: float
    rotor_speed_min_rad_s: float
    rotor_speed_max_rad_s: float
    rotor_time_constant_s: float = 0.0
    gravity_m_s2: float = GRAVITY_M_S2

    def with_payload(self, payload_kg: float, reference_mass_kg: float, reference_inertia) -> VehicleParams:
        """This vehicle with ``payload_kg`` added at the centre of mass.

        The paper gives J only at its heaviest configuration (1.9 kg). We scale J linearly with mass,
        ``J(m) = J_ref * m / m_ref`` (a uniformly denser body of the same shape): our choice, the
        paper leaves it open.
        """
        mass = self.mass_kg + payload_kg
        scale = mass / reference_mass_kg
        inertia = tuple(float(j) * scale for j in reference_inertia)
        return replace(self, mass_kg=mass, inertia_kg_m2=inertia)

    @property
    def hover_rotor_speed_rad_s(self) -> float:
        """Rotor speed at which four rotors carry the weight [rad/s]."""
        return math.sqrt(self.mass_kg * self.gravity_m_s2 / (4.0 * self.thrust_coeff))

    @property
    def max_thrust_n(self) -> float:
        """Total thrust at full rotor speed [N]."""
        return 4.0 * self.thrust_coeff * self.rotor_speed_max_rad_s**2


def mixer_matrix(arm_length_m: float, thrust_coeff: float, moment_coeff_m: float) -> np.ndarray:
    """eq (4): the 4x4 matrix M with ``[u1, u2, u3, u4] = M @ w**2``.

    u1 is total thrust [N] along body +z, u2..u4 the roll, pitch, yaw torques [N m] about FLU axes.
    """
    ct, l, cm = thrust_coeff, arm_length_m, moment_coeff_m
    return np.array(
        [
            [ct, ct, ct, ct],
            [0.0, l * ct, 0.0, -l * ct],
            [-l * ct, 0.0, l * ct, 0.0],
            [-ct * cm, ct * cm, -ct * cm, ct * cm],
        ]
    )


def vehicle_mixer(v: VehicleParams) -> np.ndarray:
    """eq (4) for vehicle ``v``."""
    return mixer_matrix(v.arm_length_m, v.thrust_coeff, v.moment_coeff_m)


@kernel
def wrench_from_rotor_speeds(mixer: np.ndarray, rotor_speeds_rad_s: np.ndarray) -> np.ndarray:
    """eq (4) forward: rotor speeds [rad/s] -> (u1 [N], u2, u3, u4 [N m])."""
    return mixer @ (rotor_speeds_rad_s * rotor_speeds_rad_s)


@kernel
def rotor_speeds_from_wrench(
    mixer_inv: np.ndarray, wrench: np.ndarray, speed_min_rad_s: float, speed_max_rad_s: float
) -> np.ndarray:
    """eq (4) inverted, with saturation: (u1, u2, u3, u4) -> rotor speeds [rad/s].

    Each squared speed is clipped to [min^2, max^2] independently (the paper does not say how to
    saturate; per-rotor clipping is what a motor driver does). A non-finite wrench gives the
    minimum speed on every rotor: a NaN never reaches the motors.
    """
    w2 = mixer_inv @ wrench
    out = np.empty(4)
    lo = speed_min_rad_s * speed_min_rad_s
    hi = speed_max_rad_s * speed_max_rad_s
    for i in range(4):
        v = w2[i]
        if not math.isfinite(v):
            v = lo
        out[i] = math.sqrt(min(hi, max(lo, v)))
    return out
