"""What the flight logic takes and gives (pure): results, events, settings, health, setpoints, mission items.

The numbers are pymavlink's dialect constants (MAV_RESULT, MAV_SEVERITY, MAV_LANDED_STATE); the
geofence actions are PX4's ``GF_ACTION`` numbers (no MAVLink enum carries them).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from gateway.mavlink.flight.shaper import ShaperLimits
from gateway.mavlink.transport import mavlink as M

# MAV_RESULT
ACCEPTED = M.MAV_RESULT_ACCEPTED
TEMPORARILY_REJECTED = M.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = M.MAV_RESULT_DENIED
UNSUPPORTED = M.MAV_RESULT_UNSUPPORTED
FAILED = M.MAV_RESULT_FAILED
IN_PROGRESS = M.MAV_RESULT_IN_PROGRESS
# MAV_SEVERITY
SEV_CRITICAL = M.MAV_SEVERITY_CRITICAL
SEV_ERROR = M.MAV_SEVERITY_ERROR
SEV_WARNING = M.MAV_SEVERITY_WARNING
SEV_NOTICE = M.MAV_SEVERITY_NOTICE
SEV_INFO = M.MAV_SEVERITY_INFO

FENCE_NONE, FENCE_WARN, FENCE_HOLD, FENCE_RTL, FENCE_LAND = 0, 1, 2, 3, 5  # PX4 GF_ACTION numbers


class LandedState(IntEnum):
    """MAV_LANDED_STATE."""

    UNDEFINED = M.MAV_LANDED_STATE_UNDEFINED
    ON_GROUND = M.MAV_LANDED_STATE_ON_GROUND
    IN_AIR = M.MAV_LANDED_STATE_IN_AIR
    TAKEOFF = M.MAV_LANDED_STATE_TAKEOFF
    LANDING = M.MAV_LANDED_STATE_LANDING


@dataclass
class FlightSettings:
    """Live-tunable flight settings (the parameter store writes them). SI units.

    Attributes:
        takeoff_alt_m: MIS_TAKEOFF_ALT, default takeoff height above home [m].
        offboard_loss_timeout_s: COM_OF_LOSS_T [s].
        land_speed_m_s: descent speed in Land [m/s].
        rtl_alt_m: RTL_RETURN_ALT, return height above home [m].
        disarm_after_land_s: COM_DISARM_LAND [s].
        disarm_preflight_s: COM_DISARM_PRFLT, disarm when armed on ground without taking off [s] (0: off).
        fence_radius_m / fence_alt_max_m: geofence cylinder about home [m] (0 disables a limit).
        fence_action: GF_ACTION number (0 none, 1 warn, 2 hold, 3 RTL, 5 land).
        guided_velocity_timeout_s: ArduPilot GUIDED velocity-target timeout [s].
        acceptance_radius_m: NAV_ACC_RAD, waypoint / takeoff reached radius [m].
        limits: shaping limits.
    """

    takeoff_alt_m: float = 2.5
    offboard_loss_timeout_s: float = 1.0
    land_speed_m_s: float = 0.7
    rtl_alt_m: float = 10.0
    disarm_after_land_s: float = 2.0
    disarm_preflight_s: float = 10.0
    fence_radius_m: float = 200.0
    fence_alt_max_m: float = 100.0
    fence_action: int = FENCE_RTL
    guided_velocity_timeout_s: float = 3.0
    acceptance_radius_m: float = 0.5
    limits: ShaperLimits = field(default_factory=ShaperLimits)


@dataclass(frozen=True)
class Health:
    """What pre-arm checks need from the backend: the plant answers and its state is recent."""

    plant_alive: bool
    state_fresh: bool

    @property
    def ok(self) -> bool:
        return self.plant_alive and self.state_fresh


@dataclass(frozen=True)
class Outcome:
    """Result of a command: a MAV_RESULT and a reason (sent as STATUSTEXT when not empty)."""

    result: int
    text: str = ""

    @property
    def accepted(self) -> bool:
        return self.result == ACCEPTED


@dataclass(frozen=True)
class Setpoint:
    """An absolute ENU setpoint; None = field ignored (type_mask). SI units."""

    p_enu: np.ndarray | None = None
    v_enu: np.ndarray | None = None
    a_enu: np.ndarray | None = None
    yaw_rad: float | None = None
    yaw_rate_rad_s: float | None = None


@dataclass(frozen=True)
class MissionItem:
    """One mission step in ENU: ``kind`` in takeoff, waypoint, land, rtl; ``p_enu`` None = here."""

    kind: str
    p_enu: np.ndarray | None = None
    hold_s: float = 0.0
    yaw_rad: float | None = None


MISSION_KINDS = ("takeoff", "waypoint", "land", "rtl")


def finite(*vals) -> bool:
    """True when every value that is not None is finite (scalars or arrays)."""
    for v in vals:
        if v is None:
            continue
        if not np.all(np.isfinite(np.asarray(v, dtype=float))):
            return False
    return True
