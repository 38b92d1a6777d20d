"""Takeoff: climb to the takeoff target; PX4 then holds (mode Hold)."""

from __future__ import annotations

import numpy as np

from gateway.mavlink.flight.state import FlightState, start_takeoff
from gateway.mavlink.flight.types import SEV_INFO
from gateway.mavlink.modes import Identity, Mode


class Takeoff:
    """Enter: climb to ``takeoff_alt_m`` above home; each tick: at the target (reference arrived, height within
    the acceptance radius) say so, and a PX4 identity switches to Hold."""

    def enter(self, s: FlightState, t_s: float) -> None:
        start_takeoff(s, None)

    def tick(self, s: FlightState, t_s: float, x: np.ndarray) -> None:
        if s.takeoff_target is None:
            return
        if s.target.arrived(0.05) and abs(x[2] - s.takeoff_target[2]) < s.settings.acceptance_radius_m:
            s.event(SEV_INFO, "Takeoff complete")
            s.takeoff_target = None
            if s.identity == Identity.PX4:
                s.switch(Mode.HOLD)
