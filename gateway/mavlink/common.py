"""Constants and small decoders shared by the MAVLink vehicle's protocol modules."""

from __future__ import annotations

import math

from gateway.mavlink.transport import mavlink as M

FORCE_MAGIC = 21196  # param2 of ARM_DISARM that forces arming / disarming
REJECT_TEXT_PERIOD_S = 2.0
GLOBAL_FRAMES_AMSL = (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT)
GLOBAL_FRAMES_REL = (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
LOCAL_FRAMES = (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED)


def int_param(v: float, default: int = 0) -> int:
    """A command parameter as an integer; NaN / Inf (MAVSDK sends NaN for unused ones) -> ``default``."""
    return int(round(v)) if math.isfinite(v) and abs(v) < 2**31 else default


def param_name(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\x00")[0]


_TO_INT_FRAME = {
    M.MAV_FRAME_GLOBAL: M.MAV_FRAME_GLOBAL_INT,
    M.MAV_FRAME_GLOBAL_RELATIVE_ALT: M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
}
_TO_FLOAT_FRAME = {v: k for k, v in _TO_INT_FRAME.items()}


def int_frame(frame: int) -> int:
    return _TO_INT_FRAME.get(frame, frame)


def float_frame(frame: int) -> int:
    return _TO_FLOAT_FRAME.get(frame, frame)


def home_amsl_m(geo, manager) -> float:
    """The flight manager's home altitude above mean sea level [m] (``geo``: the vehicle's ``GeoReference``)."""
    return geo.global_from_enu(manager.home_enu)[2]
