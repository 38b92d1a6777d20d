"""Return to launch: climb to ``rtl_alt_m``, fly above home, land (the phases: ``landing.ReturnToLaunch``)."""

from __future__ import annotations

import numpy as np

from gateway.mavlink.flight.state import FlightState, start_land
from gateway.mavlink.flight.types import LandedState


class Rtl:
    """Enter: start the return; each tick: the next phase, and the landing once above home."""

    def enter(self, s: FlightState, t_s: float) -> None:
        s.rtl.start()

    def tick(self, s: FlightState, t_s: float, x: np.ndarray) -> None:
        on_ground = s.landed_state == LandedState.ON_GROUND
        land_at = s.rtl.step(s.target, s.home_enu, s.settings, on_ground)
        if land_at is not None:
            start_land(s, land_at)
