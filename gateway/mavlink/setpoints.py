"""The MAVLink vehicle's setpoint decoding: SET_POSITION_TARGET_LOCAL_NED (LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED,
BODY_OFFSET_NED) and SET_POSITION_TARGET_GLOBAL_INT, type_mask honoured, converted to ENU in ``frames.py``.

``SetpointProtocol`` is one part of ``MavlinkVehicle`` (``vehicle.py``), which owns the links and the dispatch table;
its methods use the vehicle's state.
"""

from __future__ import annotations

from gateway.mavlink import frames
from gateway.mavlink.common import (
    GLOBAL_FRAMES_AMSL,
    GLOBAL_FRAMES_REL,
    LOCAL_FRAMES,
)
from gateway.mavlink.flight import (
    Setpoint,
)
from gateway.mavlink.transport import mavlink as M
from qdelay_sitl.model.rotations import yaw_enu_of_state


class SetpointProtocol:
    """Handlers of ``MavlinkVehicle`` (see the module docstring)."""

    def _on_local_setpoint(self, link, peer, msg, now) -> None:
        self.stats.setpoints += 1
        x = self._x()
        sp, err = self._local_setpoint(msg, x)
        self._submit_setpoint(now, x, sp, err)

    def _on_global_setpoint(self, link, peer, msg, now) -> None:
        self.stats.setpoints += 1
        x = self._x()
        sp, err = self._global_setpoint(msg, x)
        self._submit_setpoint(now, x, sp, err)

    def _submit_setpoint(self, now: float, x, sp: Setpoint | None, err: str) -> None:
        if sp is None:
            self.stats.setpoints_rejected += 1
            self.manager.rejected_setpoints += 1
            self._reject_text(now, err)
            return
        out = self.manager.setpoint(now, x, sp)
        if not out.accepted:
            self.stats.setpoints_rejected += 1
            if out.text:
                self._reject_text(now, out.text)

    @staticmethod
    def _mask_parts(mask: int) -> tuple[bool, bool, bool, bool, bool, str]:
        """(use_pos, use_vel, use_acc, use_yaw, use_yaw_rate, error) of a POSITION_TARGET_TYPEMASK."""
        if mask & M.POSITION_TARGET_TYPEMASK_FORCE_SET:
            return False, False, False, False, False, "Setpoint rejected: force setpoints unsupported"
        groups = [(mask >> s) & 0b111 for s in (0, 3, 6)]
        if any(g not in (0, 0b111) for g in groups):
            return False, False, False, False, False, "Setpoint rejected: partial axis type_mask"
        use = [g == 0 for g in groups]
        yaw, rate = M.POSITION_TARGET_TYPEMASK_YAW_IGNORE, M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
        return use[0], use[1], use[2], not mask & yaw, not mask & rate, ""

    def _local_setpoint(self, msg, x) -> tuple[Setpoint | None, str]:
        frame = msg.coordinate_frame
        if frame not in LOCAL_FRAMES:
            return None, f"Setpoint rejected: frame {frame} unsupported"
        use_p, use_v, use_a, use_yaw, use_rate, err = self._mask_parts(msg.type_mask)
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

    def _global_setpoint(self, msg, x) -> tuple[Setpoint | None, str]:
        frame = msg.coordinate_frame
        if frame not in GLOBAL_FRAMES_AMSL + GLOBAL_FRAMES_REL:
            return None, f"Setpoint rejected: frame {frame} unsupported"
        use_p, use_v, use_a, use_yaw, use_rate, err = self._mask_parts(msg.type_mask)
        if err:
            return None, err
        p = v = a = None
        if use_p:
            alt = msg.alt + (self._home_amsl() if frame in GLOBAL_FRAMES_REL else 0.0)
            p = self.geo.enu_from_global(msg.lat_int / 1e7, msg.lon_int / 1e7, alt)
        if use_v:
            v = frames.enu_from_ned([msg.vx, msg.vy, msg.vz])
        if use_a:
            a = frames.enu_from_ned([msg.afx, msg.afy, msg.afz])
        yaw = frames.yaw_enu_from_ned(msg.yaw) if use_yaw else None
        rate = frames.yaw_rate_enu_from_ned(msg.yaw_rate) if use_rate else None
        return Setpoint(p, v, a, yaw, rate), ""
