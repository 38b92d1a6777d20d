"""The MAVLink vehicle's parameter protocol: PARAM_REQUEST_LIST (every PARAM_VALUE, paced per poll),
PARAM_REQUEST_READ by name or index, PARAM_SET validated and echoed (the store itself is ``param_store.py``).

``ParamProtocol`` is owned by ``MavlinkVehicle`` (``vehicle.py``), which routes the messages addressed to
it here and calls :meth:`ParamProtocol.pump` once a tick.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable

from gateway.mavlink.common import param_name
from gateway.mavlink.param_store import (
    MAV_PARAM_TYPE_INT32,
    ParamError,
    ParamStore,
    decode_value,
    encode_value,
)
from gateway.mavlink.sender import LinkSender
from gateway.mavlink.transport import mavlink as M

PARAMS_PER_POLL = 40


class ParamProtocol:
    """PARAM_* for one vehicle.

    Args:
        store: the parameter store.
        bytewise: PX4's bytewise encoding of integers (else ArduPilot's C cast).
        send_all: sends a message on every link.
        reject_text: ``reject_text(now, text)`` reports a refused request (rate-limited STATUSTEXT).
        on_sent: called once for every PARAM_VALUE sent (the vehicle's counter).
    """

    def __init__(
        self,
        store: ParamStore,
        bytewise: bool,
        send_all: Callable[[object], None],
        reject_text: Callable[[float, str], None],
        on_sent: Callable[[], None],
    ) -> None:
        self.store = store
        self.bytewise = bytewise
        self._send_all = send_all
        self._reject_text = reject_text
        self._on_sent = on_sent
        self._queue: dict[int, deque] = {}

    def add_link(self, link: LinkSender) -> None:
        self._queue[id(link)] = deque()

    def value_message(self, name: str, value: float, index: int):
        """PARAM_VALUE of parameter ``name`` (``index`` of the store's count)."""
        spec = self.store.spec(name)
        return M.MAVLink_param_value_message(
            name.encode(), encode_value(value, spec.kind, self.bytewise), spec.kind, len(self.store), index
        )

    def send(self, link: LinkSender, index: int, everywhere: bool = False) -> None:
        """PARAM_VALUE of parameter ``index`` on ``link`` (or on every link)."""
        name, value = self.store.by_index(index)
        msg = self.value_message(name, value, index)
        self._on_sent()
        if everywhere:
            self._send_all(msg)
        else:
            link.send(msg)

    def pump(self, link: LinkSender) -> None:
        """Send the next ``PARAMS_PER_POLL`` values of a running PARAM_REQUEST_LIST on ``link``."""
        q = self._queue[id(link)]
        for _ in range(min(PARAMS_PER_POLL, len(q))):
            self.send(link, q.popleft())

    def on_request_list(self, link: LinkSender, peer, msg, now: float) -> None:
        q = self._queue[id(link)]
        q.clear()
        q.extend(range(len(self.store)))

    def on_request_read(self, link: LinkSender, peer, msg, now: float) -> None:
        try:
            if msg.param_index >= 0:
                index = msg.param_index
                self.store.by_index(index)
            else:
                index = self.store.index(param_name(msg.param_id))
        except (ParamError, ValueError):
            return  # unknown: no answer, as PX4 and ArduPilot do
        self.send(link, index)

    def on_set(self, link: LinkSender, peer, msg, now: float) -> None:
        name = param_name(msg.param_id)
        try:
            spec = self.store.spec(name)
        except ParamError:
            self._reject_text(now, f"Param {name[:16]} unknown")
            return
        kind = MAV_PARAM_TYPE_INT32 if msg.param_type == MAV_PARAM_TYPE_INT32 else spec.kind
        value = decode_value(msg.param_value, kind, self.bytewise)
        try:
            self.store.set(name, value)
        except ParamError as exc:
            self._reject_text(now, str(exc))
        self.send(link, self.store.index(name), everywhere=True)
