"""The MAVLink vehicle's telemetry stream schedule: REQUEST_DATA_STREAM and MAV_CMD_SET_MESSAGE_INTERVAL /
GET_MESSAGE_INTERVAL, and each tick the messages that fell due sent on their link (``send_due``: built by
``telemetry.py``, sent by ``sender.py``).

``StreamSchedule`` is owned by ``MavlinkVehicle`` (``vehicle.py``): one interval per message id and link,
from the configured rates until a ground station asks for others.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from gateway.mavlink.flight.types import ACCEPTED, UNSUPPORTED, Outcome
from gateway.mavlink.sender import LinkSender
from gateway.mavlink.telemetry import DATA_STREAM_GROUPS, Telemetry

MIN_INTERVAL_S = 0.002  # the fastest stream a client may ask for (500 Hz)


class StreamSchedule:
    """Per link and message id: ``[interval_s, next_due_s]`` (interval ``inf``: off). Times [s].

    Args:
        default_interval_s: message id -> interval [s] from the configuration (``inf``: off).
        start_s: when the first messages are due [s] (the vehicle's boot time).
    """

    def __init__(self, default_interval_s: dict[int, float], start_s: float) -> None:
        self.default_interval_s = dict(default_interval_s)
        self._start_s = start_s
        self._sched: dict[int, dict[int, list[float]]] = {}

    def add_link(self, link: LinkSender) -> None:
        """Give ``link`` the configured rates."""
        self._sched[id(link)] = {mid: [iv, self._start_s] for mid, iv in self.default_interval_s.items()}

    def set_interval(self, link: LinkSender, mid: int, interval_us: float, now: float) -> Outcome:
        """MAV_CMD_SET_MESSAGE_INTERVAL: ``interval_us`` < 0 off, 0 the default, else that interval [us]."""
        if not Telemetry.supports(mid) or not math.isfinite(interval_us):
            return Outcome(UNSUPPORTED)
        if interval_us < 0:
            iv = math.inf
        elif interval_us == 0:
            iv = self.default_interval_s.get(mid, math.inf)
        else:
            iv = max(interval_us * 1e-6, MIN_INTERVAL_S)
        self._sched[id(link)][mid] = [iv, now]
        return Outcome(ACCEPTED)

    def interval_us(self, link: LinkSender, mid: int) -> int:
        """MESSAGE_INTERVAL's answer: the interval [us], -1 when off or never scheduled, 0 unsupported."""
        slot = self._sched[id(link)].get(mid)
        iv = -1 if slot is None or slot[0] == math.inf else int(slot[0] * 1e6)
        return iv if Telemetry.supports(mid) else 0

    def on_request_data_stream(self, link: LinkSender, peer, msg, now: float) -> None:
        """REQUEST_DATA_STREAM: start (at ``req_message_rate`` [Hz]) or stop a legacy group (0: all)."""
        groups = list(DATA_STREAM_GROUPS) if msg.req_stream_id == 0 else [msg.req_stream_id]
        sched = self._sched[id(link)]
        for g in groups:
            for mid in DATA_STREAM_GROUPS.get(g, ()):
                if msg.start_stop and msg.req_message_rate > 0:
                    sched[mid] = [1.0 / msg.req_message_rate, now]
                elif not msg.start_stop:
                    sched[mid] = [math.inf, now]

    def due(self, link: LinkSender, now: float) -> list[int]:
        """The message ids due on ``link`` at ``now`` [s], each rescheduled one interval on (never behind)."""
        out = []
        for mid, slot in self._sched[id(link)].items():
            if slot[0] == math.inf or now < slot[1]:
                continue
            slot[1] = max(slot[1] + slot[0], now)
            out.append(mid)
        return out

    def send_due(self, senders: list[LinkSender], now: float, telemetry: Callable[[float], Telemetry]) -> None:
        """Send each link the stream messages due at ``now`` [s], built by ``telemetry(now)`` (once, when the
        first one is due)."""
        tele = None
        for sender in senders:
            for mid in self.due(sender, now):
                if tele is None:
                    tele = telemetry(now)
                for msg in tele.build(mid):
                    sender.send(msg)
