"""The MAVLink vehicle's commands: COMMAND_LONG / COMMAND_INT (exactly one COMMAND_ACK each, on the
link it came from) and SET_MODE.

``CommandProtocol`` is the part of ``MavlinkVehicle`` (``vehicle.py``, which owns the links and the dispatch table
and checks the addressing there) that runs them. It is given what it needs (constructor arguments): the
flight manager, the identity and system id, the geodetic reference, the parameters, the stream schedule, the
vehicle's counters, its STATUSTEXT / rejection text, its last valid state and health, and its telemetry.
``cmd_params`` and ``takeoff_height`` decode (pure).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

import numpy as np

from gateway.mavlink import frames
from gateway.mavlink.common import (
    FORCE_MAGIC,
    GLOBAL_FRAMES_AMSL,
    GLOBAL_FRAMES_REL,
    home_amsl_m,
    int_param,
)
from gateway.mavlink.extra_messages import MAVLINK_MSG_ID_PROTOCOL_VERSION, MAVLink_protocol_version_message
from gateway.mavlink.flight import (
    ACCEPTED,
    DENIED,
    FAILED,
    SEV_INFO,
    SEV_WARNING,
    UNSUPPORTED,
    FlightManager,
    Outcome,
)
from gateway.mavlink.modes import Identity, Mode, mode_from_ardupilot, mode_from_custom, mode_from_px4
from gateway.mavlink.param_store import ParamError, ParamStore
from gateway.mavlink.sender import LinkSender
from gateway.mavlink.streams import StreamSchedule
from gateway.mavlink.telemetry import Telemetry
from gateway.mavlink.transport import mavlink as M

log = logging.getLogger("gateway.mavlink.vehicle")  # one logger for the whole vehicle


def cmd_params(msg, is_int: bool) -> tuple[float, ...]:
    """(p1..p7) of COMMAND_LONG / COMMAND_INT, with p5/p6 as degrees for global COMMAND_INT frames."""
    if not is_int:
        return (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
    if msg.frame in GLOBAL_FRAMES_AMSL + GLOBAL_FRAMES_REL:
        return (msg.param1, msg.param2, msg.param3, msg.param4, msg.x / 1e7, msg.y / 1e7, msg.z)
    return (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)


def takeoff_height(msg, p, is_int: bool, identity: Identity, home_amsl: float) -> float | None:
    """Height above home [m] for NAV_TAKEOFF, by identity and frame (None: MIS_TAKEOFF_ALT); ``home_amsl``:
    home above mean sea level [m]."""
    alt = p[6]
    if not math.isfinite(alt):
        return None  # MAVSDK (PX4) sends NaN: use MIS_TAKEOFF_ALT
    if identity == Identity.ARDUPILOT:
        return float(alt)  # ArduPilot / MAVProxy: height above home
    if is_int and msg.frame in GLOBAL_FRAMES_REL:
        return float(alt)
    return float(alt) - home_amsl  # PX4 / QGC: AMSL


class CommandProtocol:
    """COMMAND_LONG / COMMAND_INT / SET_MODE handlers of ``MavlinkVehicle`` (module docstring).

    Args:
        manager: the flight manager the commands act on.
        identity, sysid: the vehicle's autopilot identity and MAVLink system id.
        geo: the vehicle's geodetic reference.
        params: its parameter store (DO_CHANGE_SPEED sets ``MPC_XY_VEL_MAX``).
        streams: its stream schedule (SET_MESSAGE_INTERVAL / GET_MESSAGE_INTERVAL).
        stats: its counters (``commands``, ``acks``, ``by_command``).
        statustext: ``(severity, text)`` to every link; reject_text: ``(now_s, text)``, rate-limited.
        state: the last finite state (13,) or None; health: the current ``Health``.
        telemetry: ``now_s`` -> the ``Telemetry`` of this instant (REQUEST_MESSAGE).
    """

    def __init__(self, *, manager: FlightManager, identity: Identity, sysid: int, geo: frames.GeoReference,
                 params: ParamStore, streams: StreamSchedule, stats, statustext: Callable[[int, str], None],
                 reject_text: Callable[[float, str], None], state: Callable[[], np.ndarray | None],
                 health: Callable[[], object], telemetry: Callable[[float], Telemetry]) -> None:
        self.manager, self.identity, self.sysid, self.geo = manager, identity, sysid, geo
        self.params, self.streams, self.stats = params, streams, stats
        self._statustext, self._reject_text = statustext, reject_text
        self._state, self._health, self._telemetry = state, health, telemetry

    def on_command(self, link: LinkSender, peer, msg, now: float) -> None:
        is_int = msg.get_type() == "COMMAND_INT"
        self.stats.commands += 1
        self.stats.by_command[msg.command] = self.stats.by_command.get(msg.command, 0) + 1
        outcome = Outcome(FAILED, "")
        after: list = []
        try:
            outcome = self._command(link, msg, is_int, now, after)
        except Exception as exc:
            log.exception("MAVLink: command %d failed", msg.command)
            outcome = Outcome(FAILED, f"Command {msg.command} failed: {exc}")
        finally:
            src = msg.get_srcSystem(), msg.get_srcComponent()
            link.send(M.MAVLink_command_ack_message(msg.command, outcome.result, 0, 0, src[0], src[1]), peer)
            self.stats.acks += 1
        if outcome.text:
            self._statustext(SEV_INFO if outcome.accepted else SEV_WARNING, outcome.text)
        for m in after:
            link.send(m, peer)

    def _command(self, link: LinkSender, msg, is_int: bool, now: float, after: list) -> Outcome:
        c = msg.command
        p = cmd_params(msg, is_int)
        fm, health = self.manager, self._health()
        x = self._state()
        if c == M.MAV_CMD_COMPONENT_ARM_DISARM:
            force = int_param(p[1]) == FORCE_MAGIC
            if p[0] >= 0.5:
                if x is None:
                    return Outcome(DENIED, "Arming denied: no vehicle state")
                return fm.arm(now, x, health, force)
            return fm.disarm(now, force)
        if c == M.MAV_CMD_NAV_TAKEOFF:
            if x is None:
                return Outcome(DENIED, "Takeoff denied: no vehicle state")
            height = takeoff_height(msg, p, is_int, self.identity, home_amsl_m(self.geo, fm))
            return fm.takeoff(now, x, health, height)
        if c == M.MAV_CMD_NAV_LAND:
            return fm.land(now, x)
        if c == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return fm.rtl(now, x)
        if c == M.MAV_CMD_DO_SET_MODE:
            return fm.set_mode(now, x, self._mode_from_command(p))
        if c == M.MAV_CMD_DO_REPOSITION:
            return self._reposition(msg, p, is_int, now, x)
        if c == M.MAV_CMD_MISSION_START:
            return fm.set_mode(now, x, Mode.MISSION)
        if c in (M.MAV_CMD_NAV_LOITER_UNLIM,) or (c == M.MAV_CMD_DO_PAUSE_CONTINUE and p[0] < 0.5):
            return fm.set_mode(now, x, Mode.HOLD if self.identity == Identity.PX4 else Mode.LOITER)
        if c == M.MAV_CMD_DO_CHANGE_SPEED:
            if not (math.isfinite(p[1]) and p[1] > 0):
                return Outcome(ACCEPTED)  # -1: no change
            try:
                self.params.set("MPC_XY_VEL_MAX", float(p[1]))
            except ParamError as exc:
                return Outcome(DENIED, str(exc)[:50])
            return Outcome(ACCEPTED)
        if c == M.MAV_CMD_DO_SET_HOME:
            return self._set_home(p, x)
        if c == M.MAV_CMD_REQUEST_MESSAGE:
            return self._request_message(int_param(p[0], -1), now, after)
        if c == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return self._request_message(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, now, after)
        if c == M.MAV_CMD_REQUEST_PROTOCOL_VERSION:
            return self._request_message(MAVLINK_MSG_ID_PROTOCOL_VERSION, now, after)
        if c == M.MAV_CMD_GET_HOME_POSITION:
            return self._request_message(M.MAVLINK_MSG_ID_HOME_POSITION, now, after)
        if c == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self.streams.set_interval(link, int_param(p[0], -1), p[1], now)
        if c == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int_param(p[0], -1)
            after.append(M.MAVLink_message_interval_message(mid, self.streams.interval_us(link, mid)))
            return Outcome(ACCEPTED)
        if c == M.MAV_CMD_RUN_PREARM_CHECKS:
            return Outcome(ACCEPTED)
        return Outcome(UNSUPPORTED)

    def _mode_from_command(self, p) -> Mode | None:
        if self.identity == Identity.ARDUPILOT:
            return mode_from_ardupilot(int_param(p[1], -1))
        if not int_param(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return None
        return mode_from_px4(int_param(p[1], -1), int_param(p[2]))

    def _reposition(self, msg, p, is_int: bool, now: float, x) -> Outcome:
        if x is None:
            return Outcome(DENIED, "Reposition denied: no vehicle state")
        lat, lon, alt = p[4], p[5], p[6]
        cur_lat, cur_lon, cur_alt = self.geo.global_from_enu(x[0:3])
        if is_int and msg.frame in GLOBAL_FRAMES_REL and math.isfinite(alt):
            alt = alt + home_amsl_m(self.geo, self.manager)
        if is_int and (msg.x == 0 and msg.y == 0):
            lat = lon = math.nan
        lat = lat if math.isfinite(lat) else cur_lat
        lon = lon if math.isfinite(lon) else cur_lon
        alt = alt if math.isfinite(alt) else cur_alt
        target = self.geo.enu_from_global(lat, lon, alt)
        yaw = None if not math.isfinite(p[3]) else frames.yaw_enu_from_ned(math.radians(p[3]))
        change_mode = bool(int_param(p[1]) & 1)
        return self.manager.reposition(now, x, target, yaw, change_mode or self.identity == Identity.PX4)

    def _set_home(self, p, x) -> Outcome:
        if p[0] >= 0.5:
            if x is None:
                return Outcome(DENIED, "Set home denied: no vehicle state")
            self.manager.set_home(x[0:3])
        else:
            lat, lon, alt = p[4], p[5], p[6]
            # finite is not enough: a place on Earth (alt as the config's [home] range), else home jumps
            if not (abs(lat) <= 90.0 and abs(lon) <= 180.0 and -500.0 <= alt <= 9000.0):
                return Outcome(DENIED, "Set home denied: bad position")
            self.manager.set_home(self.geo.enu_from_global(p[4], p[5], p[6]))
        return Outcome(ACCEPTED)

    def _request_message(self, mid: int, now: float, after: list) -> Outcome:
        if mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            after.append(self._autopilot_version())
        elif mid == MAVLINK_MSG_ID_PROTOCOL_VERSION:
            after.append(MAVLink_protocol_version_message(200, 100, 200, [0] * 8, [0] * 8))
        elif Telemetry.supports(mid):
            msgs = self._telemetry(now).build(mid)
            if not msgs:
                return Outcome(FAILED)  # e.g. no vehicle state yet
            after.extend(msgs)
        else:
            return Outcome(UNSUPPORTED)
        return Outcome(ACCEPTED)

    def _autopilot_version(self):
        caps = (
            M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
            | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
            | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
            | M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
            | (
                M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                if self.identity == Identity.PX4  # bytewise parameter encoding (the vehicle's ``bytewise``)
                else M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
            )
        )
        major, minor = (1, 15) if self.identity == Identity.PX4 else (4, 5)
        version = (major << 24) | (minor << 16) | (0 << 8) | M.FIRMWARE_VERSION_TYPE_OFFICIAL
        uid = 0x5144_0000 + self.sysid
        return M.MAVLink_autopilot_version_message(
            caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, uid, [0] * 18
        )

    def on_set_mode(self, link, peer, msg, now) -> None:
        if not msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self._reject_text(now, "SET_MODE without CUSTOM_MODE_ENABLED ignored")
            return
        out = self.manager.set_mode(now, self._state(), mode_from_custom(self.identity, msg.custom_mode))
        if out.text:
            self._statustext(SEV_INFO if out.accepted else SEV_WARNING, out.text)
