"""The MAVLink vehicle's view of the rest of the gateway: ``VehicleBackend`` (a Protocol).

The issue-3 gateway process implements it over Zenoh (``gateway/mavlink_adapter.py``);
``qdelay_sitl.testing.mavlink_backend.InProcessBackend`` implements it in-process for tests. All quantities ENU/FLU, SI.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from qdelay_sitl.control.api import Reference


@dataclass(frozen=True)
class BackendSnapshot:
    """Latest vehicle data.

    Attributes:
        t_s: sim time of the state [s].
        x: (13,) state (``qdelay_sitl.model.state``): p_enu, v_enu, q_wxyz (FLU->ENU), w_flu.
        state_age_s: how long ago (gateway clock) the state arrived [s]; ``inf`` before the first.
        plant_alive: the plant answers (e.g. a heartbeat / state within its timeout).
        rotor_rad_s: (4,) latest rotor speed command [rad/s] (rotor order of ``qdelay_sitl.model.airframe``).
        rotor_max_rad_s: rotor speed at full output [rad/s] (for SERVO_OUTPUT_RAW scaling).
        k_hat: (k_hat_p, k_hat_q), adaptive gains of eqs (15), (27) (0 for non-adaptive controllers).
        link_delay_s: measured delay of the command path [s], NaN when unknown.
    """

    t_s: float
    x: np.ndarray
    state_age_s: float
    plant_alive: bool
    rotor_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(4))
    rotor_max_rad_s: float = 1100.0
    k_hat: tuple[float, float] = (0.0, 0.0)
    link_delay_s: float = math.nan


class VehicleBackend(Protocol):
    """What ``MavlinkVehicle`` needs from the gateway."""

    def snapshot(self, now_s: float) -> BackendSnapshot | None:
        """Latest data at gateway time ``now_s`` [s] (None before anything is known)."""

    def apply_reference(self, now_s: float, ref: Reference | None) -> None:
        """The flight manager's reference for the controller this tick (None: disarmed, motors off)."""

    def controller_config(self):
        """The live ``ControllerConfig`` (None: no tunable controller on this side)."""

    def set_controller_config(self, cfg) -> None:
        """Retune the controller live (raise ``ValueError`` to refuse)."""
