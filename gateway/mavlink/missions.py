"""The MAVLink vehicle's mission protocol: MISSION_REQUEST_LIST / MISSION_COUNT / MISSION_REQUEST(_INT) /
MISSION_ITEM(_INT) / MISSION_ACK / MISSION_CLEAR_ALL / MISSION_SET_CURRENT for mission, fence and rally.

``MissionProtocol`` is owned by ``MavlinkVehicle`` (``vehicle.py``), which routes the messages addressed
to it here and calls :meth:`MissionProtocol.send_reached` and :meth:`MissionProtocol.retry_uploads` once a tick.
The flight mission is converted to ENU ``MissionItem`` s and handed to the flight manager.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from gateway.mavlink import frames
from gateway.mavlink.common import (
    GLOBAL_FRAMES_AMSL,
    GLOBAL_FRAMES_REL,
    float_frame,
    home_amsl_m,
    int_frame,
)
from gateway.mavlink.flight import FlightManager
from gateway.mavlink.flight.types import SEV_WARNING, MissionItem
from gateway.mavlink.modes import Identity
from gateway.mavlink.sender import LinkSender
from gateway.mavlink.transport import mavlink as M

MISSION_RETRY_S = 0.5
MISSION_RETRIES = 6
MAX_ITEMS = 500
FLIGHT_COMMANDS = (
    M.MAV_CMD_NAV_WAYPOINT,
    M.MAV_CMD_NAV_TAKEOFF,
    M.MAV_CMD_NAV_LAND,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH,
)


@dataclass
class Upload:
    """A mission upload in progress (one per mission type)."""

    link: LinkSender
    peer: object
    sysid: int
    compid: int
    mission_type: int
    items: list
    next_seq: int = 0
    last_t: float = 0.0
    retries: int = 0


class MissionProtocol:
    """MISSION_* for one vehicle: the stored lists by mission type and the uploads in progress.

    Args:
        manager: the flight manager (flies the mission, holds home).
        geo: the geodetic reference (lat/lon/alt <-> ENU).
        identity: PX4 or ArduPilot (ArduPilot's item 0 is home).
        statustext: ``statustext(severity, text)`` to every link.
        mission_current: ``mission_current(now)`` -> the MISSION_CURRENT message.
    """

    def __init__(
        self,
        manager: FlightManager,
        geo: frames.GeoReference,
        identity: Identity,
        statustext: Callable[[int, str], None],
        mission_current: Callable[[float], object],
    ) -> None:
        self.manager = manager
        self.geo = geo
        self.offset = 1 if identity == Identity.ARDUPILOT else 0  # ArduPilot: item 0 is home
        self._statustext = statustext
        self._mission_current = mission_current
        self._missions: dict[int, list] = {
            M.MAV_MISSION_TYPE_MISSION: [], M.MAV_MISSION_TYPE_FENCE: [], M.MAV_MISSION_TYPE_RALLY: []
        }
        self._uploads: dict[int, Upload] = {}
        self._reached_sent = 0

    def send_reached(self, send_all: Callable[[object], None]) -> None:
        """MISSION_ITEM_REACHED (to every link) for the items reached since the last call."""
        reached = self.manager.mission_reached
        while self._reached_sent < len(reached):
            send_all(M.MAVLink_mission_item_reached_message(reached[self._reached_sent] + self.offset))
            self._reached_sent += 1

    def retry_uploads(self, now: float) -> None:
        """Re-request the awaited item of a stalled upload; cancel it after ``MISSION_RETRIES``."""
        for key, up in list(self._uploads.items()):
            if now - up.last_t > MISSION_RETRY_S:
                if up.retries >= MISSION_RETRIES:
                    del self._uploads[key]
                    self._ack(up.link, up.peer, up.sysid, up.compid, up.mission_type, M.MAV_MISSION_OPERATION_CANCELLED)
                else:
                    up.retries += 1
                    self._request_item(up, now)

    def _ack(self, link, peer, sysid, compid, mission_type, result) -> None:
        link.send(M.MAVLink_mission_ack_message(sysid, compid, result, mission_type), peer)

    def on_request_list(self, link, peer, msg, now) -> None:
        mt = msg.mission_type
        if mt not in self._missions:
            self._ack(link, peer, msg.get_srcSystem(), msg.get_srcComponent(), mt, M.MAV_MISSION_UNSUPPORTED)
            return
        count = len(self._missions[mt])
        link.send(M.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(), count, mt), peer)

    def on_request(self, link, peer, msg, now) -> None:
        mt = msg.mission_type
        items = self._missions.get(mt, [])
        src = msg.get_srcSystem(), msg.get_srcComponent()
        if not 0 <= msg.seq < len(items):
            self._ack(link, peer, *src, mt, M.MAV_MISSION_INVALID_SEQUENCE)
            return
        it = items[msg.seq]
        if msg.get_type() == "MISSION_REQUEST":
            x, y = (it.x / 1e7, it.y / 1e7) if it.frame in GLOBAL_FRAMES_AMSL + GLOBAL_FRAMES_REL else (it.x, it.y)
            out = M.MAVLink_mission_item_message(
                *src, msg.seq, float_frame(it.frame), it.command, 0, it.autocontinue,
                it.param1, it.param2, it.param3, it.param4, x, y, it.z, mt,
            )  # fmt: skip
        else:
            out = M.MAVLink_mission_item_int_message(
                *src, msg.seq, it.frame, it.command, 0, it.autocontinue,
                it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z, mt,
            )  # fmt: skip
        link.send(out, peer)

    def on_count(self, link, peer, msg, now) -> None:
        mt = msg.mission_type
        src = msg.get_srcSystem(), msg.get_srcComponent()
        if mt not in self._missions:
            self._ack(link, peer, *src, mt, M.MAV_MISSION_UNSUPPORTED)
            return
        if msg.count == 0:
            result = self._store(mt, [])
            self._ack(link, peer, *src, mt, result)
            return
        if msg.count > MAX_ITEMS:
            self._ack(link, peer, *src, mt, M.MAV_MISSION_NO_SPACE)
            return
        up = Upload(link, peer, src[0], src[1], mt, [None] * msg.count)
        self._uploads[mt] = up
        self._request_item(up, now)

    def _request_item(self, up: Upload, now: float) -> None:
        up.last_t = now
        up.link.send(M.MAVLink_mission_request_int_message(up.sysid, up.compid, up.next_seq, up.mission_type), up.peer)

    def on_item(self, link, peer, msg, now) -> None:
        up = self._uploads.get(msg.mission_type)
        if up is None:
            return
        if msg.seq != up.next_seq:
            self._request_item(up, now)
            return
        if msg.get_type() == "MISSION_ITEM":  # float lat/lon -> the INT representation
            frame = int_frame(msg.frame)
            glob = frame in GLOBAL_FRAMES_AMSL + GLOBAL_FRAMES_REL
            xi = int(round(msg.x * 1e7)) if glob else int(round(msg.x))
            yi = int(round(msg.y * 1e7)) if glob else int(round(msg.y))
            msg = M.MAVLink_mission_item_int_message(
                msg.target_system, msg.target_component, msg.seq, frame, msg.command, msg.current,
                msg.autocontinue, msg.param1, msg.param2, msg.param3, msg.param4, xi, yi, msg.z, msg.mission_type,
            )  # fmt: skip
        up.items[msg.seq] = msg
        up.next_seq += 1
        up.retries = 0
        if up.next_seq < len(up.items):
            self._request_item(up, now)
            return
        del self._uploads[msg.mission_type]
        result = self._store(up.mission_type, up.items)
        self._ack(link, peer, up.sysid, up.compid, up.mission_type, result)
        if result != M.MAV_MISSION_ACCEPTED:
            self._statustext(SEV_WARNING, "Mission upload rejected")

    def _store(self, mission_type: int, items: list) -> int:
        """Store an uploaded list; the flight mission is converted and handed to the manager."""
        if mission_type == M.MAV_MISSION_TYPE_MISSION:
            conv, result = self._convert(items)
            if result != M.MAV_MISSION_ACCEPTED:
                return result
            out = self.manager.set_mission(conv)
            if not out.accepted:
                if out.text:
                    self._statustext(SEV_WARNING, out.text)
                return M.MAV_MISSION_DENIED
            self._reached_sent = len(self.manager.mission_reached)
        self._missions[mission_type] = list(items)
        return M.MAV_MISSION_ACCEPTED

    def _convert(self, items: list) -> tuple[list[MissionItem], int]:
        out: list[MissionItem] = []
        home_amsl = home_amsl_m(self.geo, self.manager)
        for it in items[self.offset:]:
            frame = it.frame
            if it.command not in FLIGHT_COMMANDS:
                return [], M.MAV_MISSION_UNSUPPORTED
            if it.command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
                out.append(MissionItem("rtl"))
                continue
            if frame not in GLOBAL_FRAMES_AMSL + GLOBAL_FRAMES_REL:
                return [], M.MAV_MISSION_UNSUPPORTED_FRAME
            alt = it.z + (home_amsl if frame in GLOBAL_FRAMES_REL else 0.0)
            if not (math.isfinite(alt) and math.isfinite(it.param1)):  # yaw (param4) NaN = keep
                return [], M.MAV_MISSION_INVALID
            here = it.x == 0 and it.y == 0
            if here:
                lat, lon, _ = self.geo.global_from_enu(self.manager.home_enu)
            else:
                lat, lon = it.x / 1e7, it.y / 1e7
            p = self.geo.enu_from_global(lat, lon, alt)
            yaw = None if not math.isfinite(it.param4) else frames.yaw_enu_from_ned(math.radians(it.param4))
            if it.command == M.MAV_CMD_NAV_TAKEOFF:
                out.append(MissionItem("takeoff", p, 0.0, yaw))
            elif it.command == M.MAV_CMD_NAV_WAYPOINT:
                out.append(MissionItem("waypoint", p, max(0.0, float(it.param1)), yaw))
            else:
                out.append(MissionItem("land", None if here else p, 0.0, yaw))
        return out, M.MAV_MISSION_ACCEPTED

    def on_clear_all(self, link, peer, msg, now) -> None:
        known = msg.mission_type in self._missions
        result = self._store(msg.mission_type, []) if known else M.MAV_MISSION_UNSUPPORTED
        self._ack(link, peer, msg.get_srcSystem(), msg.get_srcComponent(), msg.mission_type, result)

    def on_set_current(self, link, peer, msg, now) -> None:
        seq = msg.seq - self.offset
        if 0 <= seq < len(self.manager.mission):
            self.manager.set_mission_current(seq)
        link.send(self._mission_current(now), peer)
