"""Single-vehicle controller object for processes (the batched runner calls the kernels directly)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qdelay_sitl.control import onboard
from qdelay_sitl.control.laws import attitude_loop, full_controller, position_loop
from qdelay_sitl.control.layout import CP_MPRED_MODE, CS_DIM, CS_KP, CS_KQ, CS_TAU, CS_U1
from qdelay_sitl.control.motor_predictor import motor_echo, motor_horizon, predicted_controller
from qdelay_sitl.control.params import ControllerConfig, controller_row
from qdelay_sitl.control.predictor import delay_echo, horizon_s
from qdelay_sitl.model.airframe import VehicleParams


@dataclass(frozen=True)
class Reference:
    """Desired position, velocity, acceleration (world ENU) [m, m/s, m/s^2] and yaw [rad, ENU, from +x]."""

    p_enu: np.ndarray
    v_enu: np.ndarray
    a_enu: np.ndarray
    yaw_rad: float

    @staticmethod
    def hold(p_enu, yaw_rad: float = 0.0) -> Reference:
        z = np.zeros(3)
        return Reference(np.asarray(p_enu, np.float64), z, z.copy(), float(yaw_rad))

    def is_finite(self) -> bool:
        return bool(
            np.all(np.isfinite(self.p_enu)) and np.all(np.isfinite(self.v_enu))
            and np.all(np.isfinite(self.a_enu)) and np.isfinite(self.yaw_rad)
        )


@dataclass(frozen=True)
class OuterCommand:
    """Output of the position loop: tau_p of eq (5) (world ENU force [N]) and psi_d [rad]."""

    thrust_enu_n: np.ndarray
    yaw_rad: float


class Controller:
    """One vehicle's controller: the same numba kernels the in-process runner uses.

    Args:
        cfg: controller configuration (kind, gains, nominal model).
        vehicle_nominal: what the controller knows of the airframe (mixer geometry, rotor limits, g).
        control_dt_s: control period [s] (used by the adaptive laws' integration and s_dot).
    """

    def __init__(self, cfg: ControllerConfig, vehicle_nominal: VehicleParams, control_dt_s: float) -> None:
        self.cfg = cfg
        self.vehicle_nominal = vehicle_nominal
        self.control_dt_s = float(control_dt_s)
        self.row = controller_row(cfg, vehicle_nominal, control_dt_s)
        self.state = np.zeros(CS_DIM)

    @classmethod
    def from_config(cls, cfg: ControllerConfig, vehicle_nominal: VehicleParams, control_dt_s: float) -> Controller:
        return cls(cfg, vehicle_nominal, control_dt_s)

    def reset(self) -> None:
        """Forget adaptive gains and filter state (e.g. after a resync)."""
        self.state[:] = 0.0

    def set_config(self, cfg: ControllerConfig) -> None:
        """Live retune (MAVLink PARAM_SET): new gains, adaptive state kept."""
        self.cfg = cfg
        self.row = controller_row(cfg, self.vehicle_nominal, self.control_dt_s)

    @property
    def attitude_section(self) -> np.ndarray:
        """The attitude-loop entries of the parameter row (``onboard.section``), e.g. to send onboard."""
        return onboard.section(self.row)

    def set_attitude_section(self, values, layout_id: int = onboard.LAYOUT_ID) -> None:
        """Live retune of the attitude loop only (the plant's onboard loop in split "outer"): checked
        first (``onboard.check_section``; ``ValueError`` changes nothing), adaptive state kept. ``cfg``
        stays the configuration the controller was built from."""
        self.row = onboard.with_section(self.row, onboard.check_section(values, layout_id))

    def delay_echo(self, age_s: float) -> None:
        """The plant's delay echo [s] (age of the command in force when it took effect) for the outer
        loop's predictor (``predictor.delay_echo``; ignored unless the config turns the predictor on)."""
        delay_echo(self.state, float(age_s), self.row)

    def motor_echo(self, age_s: float) -> None:
        """The plant's echo [s] of the age of the motor command in force (split "full") for the full split's
        predictor (``motor_predictor.motor_echo``; ignored unless the config turns it on)."""
        motor_echo(self.state, float(age_s), self.row)

    @property
    def motor_horizon_s(self) -> float:
        """The full split's prediction horizon [s]: ``step`` wants the reference at t + this (0 when its
        predictor is off or has no echo yet)."""
        return motor_horizon(self.row, self.state) * self.control_dt_s

    @property
    def horizon_s(self) -> float:
        """The outer loop's prediction horizon [s]: ``position`` wants the reference at t + this (0 when
        the predictor is off or has no echo yet)."""
        return float(horizon_s(self.row, self.state))

    def position(self, t_s: float, x: np.ndarray, ref: Reference) -> OuterCommand:
        tau = position_loop(self.row, self.state, np.asarray(x, np.float64), ref.p_enu, ref.v_enu, ref.a_enu)
        return OuterCommand(tau, ref.yaw_rad)

    def attitude(self, t_s: float, x: np.ndarray, outer: OuterCommand) -> np.ndarray:
        return attitude_loop(
            self.row, self.state, np.asarray(x, np.float64), np.asarray(outer.thrust_enu_n, np.float64),
            float(outer.yaw_rad),
        )

    def step(self, t_s: float, x: np.ndarray, ref: Reference) -> np.ndarray:
        x = np.asarray(x, np.float64)
        if self.row[CP_MPRED_MODE] != 0.0:  # the full split's predictor, as the runner calls it
            d = motor_horizon(self.row, self.state)
            return predicted_controller(self.row, self.state, x, ref.p_enu, ref.v_enu, ref.a_enu,
                                        float(ref.yaw_rad), d)
        return full_controller(self.row, self.state, x, ref.p_enu, ref.v_enu, ref.a_enu, float(ref.yaw_rad))

    @property
    def gains(self) -> tuple[float, float]:
        """(k_hat_p, k_hat_q) of eqs (15), (27)."""
        return float(self.state[CS_KP]), float(self.state[CS_KQ])

    @property
    def thrust_n(self) -> float:
        return float(self.state[CS_U1])

    @property
    def torque_n_m(self) -> np.ndarray:
        return self.state[CS_TAU : CS_TAU + 3].copy()
