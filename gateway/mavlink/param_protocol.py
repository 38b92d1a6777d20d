"""The MAVLink vehicle's parameter protocol: PARAM_REQUEST_LIST (every PARAM_VALUE, paced per poll),
PARAM_REQUEST_READ by name or index, PARAM_SET validated and echoed (the store itself is ``params.py``).

``ParamProtocol`` is one part of ``MavlinkVehicle`` (``vehicle.py``), which owns the links and the dispatch table;
its methods use the vehicle's state.
"""

from __future__ import annotations

from gateway.mavlink.common import (
    param_name,
)
from gateway.mavlink.params import (
    MAV_PARAM_TYPE_INT32,
    ParamError,
    decode_value,
    encode_value,
)
from gateway.mavlink.transport import Link
from gateway.mavlink.transport import mavlink as M


class ParamProtocol:
    """Handlers of ``MavlinkVehicle`` (see the module docstring)."""

    def _param_value(self, name: str, value: float, index: int):
        spec = self.params.spec(name)
        return M.MAVLink_param_value_message(
            name.encode(), encode_value(value, spec.kind, self.bytewise), spec.kind, len(self.params), index
        )

    def _send_param(self, link: Link, index: int, everywhere: bool = False) -> None:
        name, value = self.params.by_index(index)
        msg = self._param_value(name, value, index)
        self.stats.params_sent += 1
        if everywhere:
            self._send_all(msg)
        else:
            link.send(msg)

    def _on_param_request_list(self, link, peer, msg, now) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        q = self._param_queue[id(link)]
        q.clear()
        q.extend(range(len(self.params)))

    def _on_param_request_read(self, link, peer, msg, now) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        try:
            if msg.param_index >= 0:
                index = msg.param_index
                self.params.by_index(index)
            else:
                name = param_name(msg.param_id)
                index = self.params.index(name)
        except (ParamError, ValueError):
            return  # unknown: no answer, as PX4 and ArduPilot do
        self._send_param(link, index)

    def _on_param_set(self, link, peer, msg, now) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        name = param_name(msg.param_id)
        try:
            spec = self.params.spec(name)
        except ParamError:
            self._reject_text(now, f"Param {name[:16]} unknown")
            return
        kind = MAV_PARAM_TYPE_INT32 if msg.param_type == MAV_PARAM_TYPE_INT32 else spec.kind
        value = decode_value(msg.param_value, kind, self.bytewise)
        try:
            self.params.set(name, value)
        except ParamError as exc:
            self._reject_text(now, str(exc))
        self._send_param(link, self.params.index(name), everywhere=True)
