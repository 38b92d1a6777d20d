"""PX4 Offboard: fly the setpoint stream; ``COM_OF_LOSS_T`` without a setpoint switches to Hold."""

from __future__ import annotations

import numpy as np

from gateway.mavlink.flight.state import FlightState, apply_setpoint
from gateway.mavlink.flight.types import SEV_WARNING
from gateway.mavlink.modes import HOLD_MODE


class Offboard:
    """Enter: fly the last setpoint (if any); each tick: a stream silent for ``offboard_loss_timeout_s``
    holds here (PX4's loss action without RC)."""

    def enter(self, s: FlightState, t_s: float) -> None:
        if s.last_sp is not None:
            apply_setpoint(s, t_s, s.last_sp)

    def tick(self, s: FlightState, t_s: float, x: np.ndarray) -> None:
        if t_s - s.last_sp_t > s.settings.offboard_loss_timeout_s:
            s.mode = HOLD_MODE[s.identity]
            s.target.hold_here()
            s.event(SEV_WARNING, "Offboard lost: holding")
