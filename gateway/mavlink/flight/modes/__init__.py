"""One small object per flight mode (as PX4's flight tasks): what an armed vehicle does on entering the mode
(``enter``, from ``FlightManager.set_mode``) and each control tick in it (``tick``, from
``flight.tick.reference``), both over the vehicle's ``FlightState`` (``flight/state.py``), which holds
everything the modes share. ``MODE_OF[mode]`` is the mode's object; the modes keep no state of their own."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from gateway.mavlink.flight.modes.guided import Guided
from gateway.mavlink.flight.modes.hold import Hold
from gateway.mavlink.flight.modes.land import Land
from gateway.mavlink.flight.modes.mission import Mission
from gateway.mavlink.flight.modes.offboard import Offboard
from gateway.mavlink.flight.modes.rtl import Rtl
from gateway.mavlink.flight.modes.takeoff import Takeoff
from gateway.mavlink.flight.state import FlightState
from gateway.mavlink.modes import Mode


class FlightMode(Protocol):
    """What a flight mode does: on entry (armed) and each tick in it (ENU [m], times [s])."""

    def enter(self, s: FlightState, t_s: float) -> None: ...

    def tick(self, s: FlightState, t_s: float, x: np.ndarray) -> None: ...


MODE_OF: dict[Mode, FlightMode] = {
    Mode.HOLD: Hold(),
    Mode.POSITION: Hold(),
    Mode.LOITER: Hold(),
    Mode.GUIDED: Guided(),
    Mode.TAKEOFF: Takeoff(),
    Mode.LAND: Land(),
    Mode.RTL: Rtl(),
    Mode.OFFBOARD: Offboard(),
    Mode.MISSION: Mission(),
}

__all__ = ["MODE_OF", "FlightMode"]
