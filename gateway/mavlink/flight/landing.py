"""Landing and return (pure): the touchdown detector and the RTL phases of the flight manager.

Touchdown: while told to descend with the reference below the vehicle, landed when either back at the
height of the ground it took off from for ``LAND_CONTACT_TIME_S`` (touchdown on flat ground: decided
fast, because the adaptive gains wind up while the ground blocks the descent), or not moving for
``LAND_DETECT_TIME_S`` (ground at another height).

RTL (PX4's order): climb to ``RTL_RETURN_ALT`` above home (or stay higher), fly home at that height,
land there. A mission's land item with a position first approaches it at the current height.
"""

from __future__ import annotations

import numpy as np

from gateway.mavlink.flight.target import Target
from gateway.mavlink.flight.types import FlightSettings

LAND_DETECT_SPEED_M_S = 0.15
LAND_DETECT_TIME_S = 0.8
LAND_CONTACT_HEIGHT_M = 0.1  # within this of the take-off ground height: touchdown [m]
LAND_CONTACT_TIME_S = 0.2
DESCENDING_BELOW_M = 0.05  # the reference this far below the vehicle: it is being pushed down [m]


class TouchdownDetector:
    """Decides touchdown from the state and the reference; times in [s], heights in [m]."""

    def __init__(self) -> None:
        self.still_since: float | None = None
        self.contact_since: float | None = None

    def reset(self, contact: bool = True) -> None:
        """Forget the running timers (``contact=False`` keeps the contact timer, as arming does)."""
        self.still_since = None
        if contact:
            self.contact_since = None

    def touchdown(self, t_s: float, x: np.ndarray, height_m: float, descending: bool) -> tuple[bool, bool]:
        """(landed now, by ground contact) for state ``x`` at ``height_m`` above the take-off ground.

        ``descending``: a landing descent is commanded and the reference is below the vehicle.
        """
        speed = float(np.linalg.norm(x[3:6]))
        still = abs(float(x[5])) < LAND_DETECT_SPEED_M_S and speed < 2 * LAND_DETECT_SPEED_M_S
        contact = descending and height_m < LAND_CONTACT_HEIGHT_M
        self.contact_since = None if not contact else (t_s if self.contact_since is None else self.contact_since)
        moving = not (descending and still)
        self.still_since = None if moving else (t_s if self.still_since is None else self.still_since)
        landed = (self.contact_since is not None and t_s - self.contact_since >= LAND_CONTACT_TIME_S) or (
            self.still_since is not None and t_s - self.still_since >= LAND_DETECT_TIME_S
        )
        if landed:
            self.reset()
        return landed, contact


class ReturnToLaunch:
    """The RTL phases: ``climb`` (asked) -> ``climbing`` -> ``return`` -> ``land``; a mission's land item
    with a position flies ``mission_land_approach`` -> ``land``; ``""`` = none yet."""

    def __init__(self) -> None:
        self.phase = ""

    def start(self) -> None:
        """Begin a return (RTL mode, an RTL mission item, a fence breach)."""
        self.phase = "climb"

    def approach_landing(self) -> None:
        """A mission land item with a position: fly there at the current height, then land."""
        self.phase = "mission_land_approach"

    def end(self) -> None:
        self.phase = ""

    @property
    def landing(self) -> bool:
        return self.phase == "land"

    @property
    def flying_in_mission(self) -> bool:
        """True while a mission item's return or approach is under way (before its landing)."""
        return bool(self.phase) and self.phase != "land"

    def step(
        self, tg: Target, home_enu: np.ndarray, settings: FlightSettings, on_ground: bool
    ) -> np.ndarray | None:
        """Advance the phase on the reference's progress (``tg``: the target); returns where to land when the
        landing starts."""
        acc = settings.acceptance_radius_m
        if self.phase == "mission_land_approach":
            if tg.arrived(acc):
                self.phase = "land"
                return tg.p_target
            return None
        if on_ground and self.phase in ("", "climb"):
            return None
        alt = max(home_enu[2] + settings.rtl_alt_m, float(tg.p[2]))
        if self.phase in ("", "climb"):
            self.phase = "climbing"
            tg.go_to([tg.p[0], tg.p[1], alt])
        elif self.phase == "climbing" and tg.arrived(acc, 0.5):
            self.phase = "return"
            tg.go_to([home_enu[0], home_enu[1], tg.p_target[2]])
        elif self.phase == "return" and tg.arrived(acc, 0.5):
            self.phase = "land"
            return home_enu
        return None
