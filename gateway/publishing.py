"""What one gateway vehicle publishes per state sample: its command, as an object the node
(``gateway.process.GatewayNode``) owns beside the state callback that decodes what comes in.

``CommandPublisher`` encodes the command the core (or the MAVLink adapter) returned, rotor speeds (split
"full") or tau_p and psi_d (split "outer"), in the wire format and hands the bytes on: to its Zenoh
publisher on ``.../motors`` / ``.../outer``, or to the local lockstep link's reply. It is handed the command;
it reads nothing of the node (as ``plant/publishing.py``'s ``StatePublisher`` on the plant's side)."""

from __future__ import annotations

from collections.abc import Callable

import zenoh

from gateway.core import Command
from qdelay_sitl import wire
from qdelay_sitl.wire import keys


class CommandPublisher:
    """The commands of one vehicle (``vehicle_hash``): encoded and sent, counted in ``sent``."""

    def __init__(self, vehicle_hash: int) -> None:
        self.vh = vehicle_hash
        self.pub = None
        self.sent = 0

    def declare(self, session, vehicle_id: str, split: str) -> None:
        """The Zenoh publisher of the split's command key (blocking, express: each command goes at once)."""
        self.pub = session.declare_publisher(keys.command(vehicle_id, split),
                                             congestion_control=zenoh.CongestionControl.BLOCK, express=True)

    def put(self, buf: bytes) -> None:
        """Send encoded bytes on the Zenoh publisher."""
        self.pub.put(buf)

    def publish(self, cmd: Command, send: Callable[[bytes], None]) -> None:
        """Encode ``cmd`` (``Kind.ROTOR`` or ``Kind.OUTER``) and hand the bytes to ``send``."""
        if cmd.kind == wire.Kind.ROTOR:
            buf = wire.encode_rotor(self.vh, cmd.seq, cmd.t_s, cmd.values)
        else:
            buf = wire.encode_outer(self.vh, cmd.seq, cmd.t_s, cmd.values[0:3], cmd.values[3])
        send(buf)
        self.sent += 1
