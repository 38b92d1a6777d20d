"""Mission (ArduPilot AUTO): fly the plan's items in order; an RTL item flies the return inside the mode."""

from __future__ import annotations

import numpy as np

from gateway.mavlink.flight.modes.rtl import Rtl
from gateway.mavlink.flight.state import FlightState, goto_mission_item, start_mission
from gateway.mavlink.flight.types import SEV_INFO
from gateway.mavlink.modes import HOLD_MODE


class Mission:
    """Enter: restart the plan at its first item; each tick: an item reached (and held ``hold_s``) moves to
    the next, the last one holds; an RTL item's return is ``Rtl``'s tick."""

    _rtl = Rtl()

    def enter(self, s: FlightState, t_s: float) -> None:
        start_mission(s, t_s)

    def tick(self, s: FlightState, t_s: float, x: np.ndarray) -> None:
        if s.rtl.flying_in_mission:
            self._rtl.tick(s, t_s, x)
            return
        it = s.plan.current()
        if it is None or it.kind in ("land", "rtl"):
            return  # past the end, or it ends in a landing; the land detector disarms
        tg = s.target
        acc = s.settings.acceptance_radius_m
        reached = tg.arrived(acc) and float(np.linalg.norm(x[0:3] - tg.p_target)) <= acc
        if not reached or not s.plan.held(t_s, it.hold_s):
            return
        if s.plan.advance():
            goto_mission_item(s)
        else:
            s.event(SEV_INFO, "Mission finished")
            s.mode = HOLD_MODE[s.identity]
            tg.hold_here()
