"""The MAVLink vehicle's seam to the rest of the gateway, as data: ``BackendSnapshot`` (the status
``vehicle.tick(now, status) -> reference`` is driven with) and ``LiveTuning`` (the controller parameter
set the QD_* parameters tune live, shared by the vehicle and whoever builds the controller).

The issue-3 gateway process drives the vehicle over Zenoh (``gateway/mavlink_adapter.py``);
``qdelay_sitl.testing.mavlink_backend.InProcessBackend`` in-process for tests. All quantities ENU/FLU, SI.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from qdelay_sitl.control.api import Controller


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


class LiveTuning:
    """The live controller parameter set and the controller it tunes (one object, handed to both sides).

    Whoever runs the controller builds it with ``new_controller`` (a gateway resync builds a fresh one:
    it starts on the live set, so retunes survive); the MAVLink vehicle's QD_* parameters read
    ``config`` and write through ``set``. Both run under the one lock of the vehicle's driver.

    Args:
        cfg: the parameter set to start from (a ``ControllerConfig``).
        build: ``cfg -> Controller`` (e.g. ``Controller.from_config`` on the nominal airframe and period).
    """

    def __init__(self, cfg, build: Callable[[object], Controller]) -> None:
        self._cfg = cfg
        self._build = build
        self._live: Controller | None = None

    @property
    def config(self):
        """The live ``ControllerConfig``."""
        return self._cfg

    def new_controller(self) -> Controller:
        """A fresh controller on the live set; later retunes reach it (and no older one)."""
        self._live = self._build(self._cfg)
        return self._live

    def set(self, cfg) -> None:
        """Retune live: the controller built last gets ``cfg`` at once (adaptive state kept); a
        ``ValueError`` from it refuses the change."""
        if self._live is not None:
            self._live.set_config(cfg)
        self._cfg = cfg
