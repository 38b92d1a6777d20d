"""Hold (PX4 Hold / Position, ArduPilot LOITER): hold where the vehicle is."""

from __future__ import annotations

import numpy as np

from gateway.mavlink.flight.state import FlightState


class Hold:
    """Enter: hold the stopping point; each tick: nothing (the target holds)."""

    def enter(self, s: FlightState, t_s: float) -> None:
        s.target.hold_here()

    def tick(self, s: FlightState, t_s: float, x: np.ndarray) -> None:
        pass
