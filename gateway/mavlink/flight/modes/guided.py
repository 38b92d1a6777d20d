"""ArduPilot GUIDED: a position target is held indefinitely, a velocity target times out into a stop."""

from __future__ import annotations

import numpy as np

from gateway.mavlink.flight.state import FlightState


class Guided:
    """Enter: hold here; each tick: a velocity target older than ``guided_velocity_timeout_s`` (GUID_TIMEOUT)
    stops into a hold."""

    def enter(self, s: FlightState, t_s: float) -> None:
        s.target.hold_here()

    def tick(self, s: FlightState, t_s: float, x: np.ndarray) -> None:
        tg = s.target
        if tg.kind == tg.VELOCITY and t_s - s.velocity_mode_t > s.settings.guided_velocity_timeout_s:
            tg.hold_here()
