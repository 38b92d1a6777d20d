"""Land: descend where the vehicle is; the touchdown detector of the control tick disarms."""

from __future__ import annotations

import numpy as np

from gateway.mavlink.flight.state import FlightState, start_land


class Land:
    """Enter: start the descent at ``land_speed_m_s``; each tick: nothing of its own (touchdown and the
    disarm after it are the control tick's, in every mode)."""

    def enter(self, s: FlightState, t_s: float) -> None:
        start_land(s)

    def tick(self, s: FlightState, t_s: float, x: np.ndarray) -> None:
        pass
