"""Geofence (pure): a cylinder about home (radius, max height), breached once per excursion.

Setpoints or targets outside it are rejected by the flight manager; a breach by the vehicle triggers the
configured ``GF_ACTION`` once (warn, hold, RTL or land) until the vehicle is back inside.
"""

from __future__ import annotations

import math

import numpy as np

from gateway.mavlink.flight.types import FlightSettings


class Geofence:
    """The fence of one vehicle; reads the live ``settings`` (radius, height, action) each call.

    Args:
        settings: the flight settings the parameter store writes (``fence_radius_m``,
            ``fence_alt_max_m``, ``fence_action``); 0 disables a limit.
    """

    def __init__(self, settings: FlightSettings) -> None:
        self.settings = settings
        self.breached = False

    def inside(self, home_enu: np.ndarray, p_enu) -> bool:
        """True when ``p_enu`` [m] is inside the cylinder about ``home_enu`` (or the fence is off)."""
        s = self.settings
        d = np.asarray(p_enu, dtype=float) - home_enu
        if s.fence_radius_m > 0.0 and math.hypot(d[0], d[1]) > s.fence_radius_m:
            return False
        return not (s.fence_alt_max_m > 0.0 and d[2] > s.fence_alt_max_m)

    def new_breach(self, home_enu: np.ndarray, p_enu, in_air: bool) -> bool:
        """True once when the vehicle at ``p_enu`` leaves the fence in the air; re-armed once inside."""
        inside = self.inside(home_enu, p_enu)
        if not in_air or inside:
            if inside:
                self.breached = False
            return False
        if self.breached:
            return False
        self.breached = True
        return True

    def clamp(self, home_enu: np.ndarray, p_enu: np.ndarray) -> np.ndarray:
        """``p_enu`` [m] moved 1 m inside the fence (horizontally towards home, below the ceiling)."""
        s = self.settings
        d = p_enu - home_enu
        r = math.hypot(d[0], d[1])
        lim = max(0.0, s.fence_radius_m - 1.0)
        if r > lim:
            d[0] *= lim / r
            d[1] *= lim / r
        d[2] = min(d[2], s.fence_alt_max_m - 1.0)
        return home_enu + d
