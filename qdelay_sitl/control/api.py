"""Single-vehicle controller object for processes (the batched runner calls the kernels directly)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qdelay_sitl.control import onboard
from qdelay_sitl.control.laws import attitude_loop
from qdelay_sitl.control.layout import CS_DIM, CS_KP, CS_KQ, CS_TAU, CS_U1
from qdelay_sitl.control.params import ControllerConfig, controller_row
from qdelay_sitl.control.step import command, horizon, tell_echo
from qdelay_sitl.delay.site import MOTORS_DELAYED, POSITION_DELAYED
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

    def tell(self, code: int, told_s: float) -> int:
        """Step 1 of a control step (``control/step.py``): the delay echo ``told_s`` [s] the controller is told
        (-1: none yet) to placement ``code``'s predictor (``delay/site.py``: 0 motor commands delayed, split
        "full"; 1 the position loop's output, split "outer"); returns the horizon d [control steps]: the
        command wants the reference at t + d * control_dt_s."""
        return tell_echo(code, self.row, self.state, float(told_s))

    def command(self, code: int, x: np.ndarray, ref: Reference, d: int) -> np.ndarray:
        """Step 2: placement ``code``'s command (4,) for state ``x`` and the reference at t + d dt: rotor speeds
        [rad/s] (code 0) or (tau_p [N], psi_d [rad]) (code 1)."""
        out = np.empty(4)
        command(code, self.row, self.state, np.asarray(x, np.float64), ref.p_enu, ref.v_enu, ref.a_enu,
                float(ref.yaw_rad), d, out)
        return out

    def delay_echo(self, age_s: float) -> None:
        """The plant's delay echo [s] for the outer loop's predictor: ``tell`` in split "outer"."""
        self.tell(POSITION_DELAYED, age_s)

    def motor_echo(self, age_s: float) -> None:
        """The plant's echo [s] of the motor command's age for the full split's predictor: ``tell`` in split
        "full"."""
        self.tell(MOTORS_DELAYED, age_s)

    @property
    def motor_horizon_s(self) -> float:
        """The full split's prediction horizon [s]: ``step`` wants the reference at t + this (0 when its
        predictor is off or has no echo yet)."""
        return horizon(MOTORS_DELAYED, self.row, self.state) * self.control_dt_s

    @property
    def horizon_s(self) -> float:
        """The outer loop's prediction horizon [s]: ``position`` wants the reference at t + this (0 when
        the predictor is off or has no echo yet)."""
        return horizon(POSITION_DELAYED, self.row, self.state) * self.control_dt_s

    def position(self, t_s: float, x: np.ndarray, ref: Reference) -> OuterCommand:
        """The outer split's command (``command`` code 1) as (tau_p, psi_d)."""
        out = self.command(POSITION_DELAYED, x, ref, 0)  # d: the full split's predictor's only
        return OuterCommand(out[0:3], float(out[3]))

    def attitude(self, t_s: float, x: np.ndarray, outer: OuterCommand) -> np.ndarray:
        return attitude_loop(
            self.row, self.state, np.asarray(x, np.float64), np.asarray(outer.thrust_enu_n, np.float64),
            float(outer.yaw_rad),
        )

    def step(self, t_s: float, x: np.ndarray, ref: Reference) -> np.ndarray:
        """The full split's command (``command`` code 0): rotor speeds (4,) [rad/s]."""
        return self.command(MOTORS_DELAYED, x, ref, horizon(MOTORS_DELAYED, self.row, self.state))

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
