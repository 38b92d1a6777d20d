"""The MAVLink vehicle's telemetry stream requests: REQUEST_DATA_STREAM and MAV_CMD_SET_MESSAGE_INTERVAL (the messages
themselves are built in ``telemetry.py``).

``StreamProtocol`` is one part of ``MavlinkVehicle`` (``vehicle.py``), which owns the links and the dispatch table;
its methods use the vehicle's state.
"""

from __future__ import annotations

import math

from gateway.mavlink.flight import (
    ACCEPTED,
    UNSUPPORTED,
    Outcome,
)
from gateway.mavlink.telemetry import DATA_STREAM_GROUPS, Telemetry
from gateway.mavlink.transport import Link


class StreamProtocol:
    """Handlers of ``MavlinkVehicle`` (see the module docstring)."""

    def _set_interval(self, link: Link, mid: int, interval_us: float, now: float) -> Outcome:
        if not Telemetry.supports(mid) or not math.isfinite(interval_us):
            return Outcome(UNSUPPORTED)
        sched = self._sched[id(link)]
        if interval_us < 0:
            iv = math.inf
        elif interval_us == 0:
            iv = self._default_interval.get(mid, math.inf)
        else:
            iv = max(interval_us * 1e-6, 0.002)
        sched[mid] = [iv, now]
        return Outcome(ACCEPTED)

    def _on_request_data_stream(self, link, peer, msg, now) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        groups = list(DATA_STREAM_GROUPS) if msg.req_stream_id == 0 else [msg.req_stream_id]
        sched = self._sched[id(link)]
        for g in groups:
            for mid in DATA_STREAM_GROUPS.get(g, ()):
                if msg.start_stop and msg.req_message_rate > 0:
                    sched[mid] = [1.0 / msg.req_message_rate, now]
                elif not msg.start_stop:
                    sched[mid] = [math.inf, now]
