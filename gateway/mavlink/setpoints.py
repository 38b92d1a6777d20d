"""The MAVLink vehicle's setpoint decoding: SET_POSITION_TARGET_LOCAL_NED (LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED,
BODY_OFFSET_NED) and SET_POSITION_TARGET_GLOBAL_INT, type_mask honoured, converted to ENU in ``frames.py``.

``local_setpoint`` / ``global_setpoint`` decode (pure); ``SetpointProtocol`` is the part of ``MavlinkVehicle``
(``vehicle.py``, which owns the links and the dispatch table and checks the addressing there) that hands a
decoded setpoint to the flight manager or rejects it with a reason. It is given what it needs: the flight
manager, the geodetic reference, the vehicle's counters, its last valid state and its rejection text.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from gateway.mavlink import frames
from gateway.mavlink.common import (
    GLOBAL_FRAMES_AMSL,
    GLOBAL_FRAMES_REL,
    LOCAL_FRAMES,
    home_amsl_m,
)
from gateway.mavlink.flight import FlightManager, Setpoint
from gateway.mavlink.transport import mavlink as M
from qdelay_sitl.model.rotations import yaw_enu_of_state


def mask_parts(mask: int) -> tuple[bool, bool, bool, bool, bool, str]:
    """(use_pos, use_vel, use_acc, use_yaw, use_yaw_rate, error) of a POSITION_TARGET_TYPEMASK."""
    if mask & M.POSITION_TARGET_TYPEMASK_FORCE_SET:
        return False, False, False, False, False, "Setpoint rejected: force setpoints unsupported"
    groups = [(mask >> s) & 0b111 for s in (0, 3, 6)]
    if any(g not in (0, 0b111) for g in groups):
        return False, False, False, False, False, "Setpoint rejected: partial axis type_mask"
    use = [g == 0 for g in groups]
    yaw, rate = M.POSITION_TARGET_TYPEMASK_YAW_IGNORE, M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
    return use[0], use[1], use[2], not mask & yaw, not mask & rate, ""


def local_setpoint(msg, x: np.ndarray | None) -> tuple[Setpoint | None, str]:
    """SET_POSITION_TARGET_LOCAL_NED -> absolute ENU setpoint (relative frames need the state ``x``), or
    (None, reason)."""
    frame = msg.coordinate_frame
    if frame not in LOCAL_FRAMES:
        return None, f"Setpoint rejected: frame {frame} unsupported"
    use_p, use_v, use_a, use_yaw, use_rate, err = mask_parts(msg.type_mask)
    if err:
        return None, err
    body = frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED)
    offset = frame != M.MAV_FRAME_LOCAL_NED
    if (body or offset) and x is None:
        return None, "Setpoint rejected: no vehicle state for a relative frame"
    yaw_now = 0.0 if x is None else yaw_enu_of_state(x)

    def vec(v_ned):
        if body:  # heading-aligned: forward, right, down
            return frames.rotate_yaw_enu(frames.flu_from_frd(v_ned), yaw_now)
        return frames.enu_from_ned(v_ned)

    p = v = a = None
    if use_p:
        p = vec([msg.x, msg.y, msg.z])
        if offset:
            p = p + x[0:3]
    if use_v:
        v = vec([msg.vx, msg.vy, msg.vz])
    if use_a:
        a = vec([msg.afx, msg.afy, msg.afz])
    yaw = rate = None
    if use_yaw:
        if frame == M.MAV_FRAME_BODY_OFFSET_NED:
            yaw = frames.wrap_pi(yaw_now - msg.yaw)
        else:
            yaw = frames.yaw_enu_from_ned(msg.yaw)
    if use_rate:
        rate = frames.yaw_rate_enu_from_ned(msg.yaw_rate)
    return Setpoint(p, v, a, yaw, rate), ""


def global_setpoint(msg, geo: frames.GeoReference, home_amsl: float) -> tuple[Setpoint | None, str]:
    """SET_POSITION_TARGET_GLOBAL_INT -> absolute ENU setpoint through ``geo`` (relative altitudes above
    ``home_amsl`` [m]), or (None, reason)."""
    frame = msg.coordinate_frame
    if frame not in GLOBAL_FRAMES_AMSL + GLOBAL_FRAMES_REL:
        return None, f"Setpoint rejected: frame {frame} unsupported"
    use_p, use_v, use_a, use_yaw, use_rate, err = mask_parts(msg.type_mask)
    if err:
        return None, err
    p = v = a = None
    if use_p:
        alt = msg.alt + (home_amsl if frame in GLOBAL_FRAMES_REL else 0.0)
        p = geo.enu_from_global(msg.lat_int / 1e7, msg.lon_int / 1e7, alt)
    if use_v:
        v = frames.enu_from_ned([msg.vx, msg.vy, msg.vz])
    if use_a:
        a = frames.enu_from_ned([msg.afx, msg.afy, msg.afz])
    yaw = frames.yaw_enu_from_ned(msg.yaw) if use_yaw else None
    rate = frames.yaw_rate_enu_from_ned(msg.yaw_rate) if use_rate else None
    return Setpoint(p, v, a, yaw, rate), ""


class SetpointProtocol:
    """SET_POSITION_TARGET_* handlers of ``MavlinkVehicle`` (module docstring).

    Args:
        manager: the flight manager the setpoints go to (``setpoint``; ``rejected_setpoints`` counted).
        geo: the vehicle's geodetic reference (global setpoints).
        stats: the vehicle's counters (``setpoints``, ``setpoints_rejected``).
        state: the vehicle's last finite state (13,) or None.
        reject_text: ``(now_s, text)``: a rejection reason to the ground station, rate-limited.
    """

    def __init__(self, manager: FlightManager, geo: frames.GeoReference, stats,
                 state: Callable[[], np.ndarray | None], reject_text: Callable[[float, str], None]) -> None:
        self.manager, self.geo, self.stats = manager, geo, stats
        self._state, self._reject_text = state, reject_text

    def local_setpoint(self, msg, x: np.ndarray | None) -> tuple[Setpoint | None, str]:
        return local_setpoint(msg, x)

    def global_setpoint(self, msg, x: np.ndarray | None) -> tuple[Setpoint | None, str]:
        return global_setpoint(msg, self.geo, home_amsl_m(self.geo, self.manager))

    def on_local(self, link, peer, msg, now: float) -> None:
        self.stats.setpoints += 1
        x = self._state()
        self._submit(now, x, *self.local_setpoint(msg, x))

    def on_global(self, link, peer, msg, now: float) -> None:
        self.stats.setpoints += 1
        x = self._state()
        self._submit(now, x, *self.global_setpoint(msg, x))

    def _submit(self, now: float, x, sp: Setpoint | None, err: str) -> None:
        if sp is None:
            self.stats.setpoints_rejected += 1
            self.manager.setpoint_refused()
            self._reject_text(now, err)
            return
        out = self.manager.setpoint(now, x, sp)
        if not out.accepted:
            self.stats.setpoints_rejected += 1
            if out.text:
                self._reject_text(now, out.text)
