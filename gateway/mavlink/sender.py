"""MAVLink out (thin shell): the sending half of each link, and the telemetry streams that fall due.

As PX4 keeps its receiver apart from the side that packs and sends streams, the vehicle's MAVLink is two
modules by role: ``receiver.py`` reads, parses and routes what comes in; this one packs what goes out (with
the link's sequence and, when signing, its signature), records it in the .tlog and sends it to the link's
destinations: the peers ``receiver.py`` heard from, a ``udpout`` link's configured address (with signing
required only once it has authenticated, but for the HEARTBEAT beacon), or the TCP clients. The socket and
the per-peer tables both halves use are the link's (``transport.Link``).

``LinkSender`` is what the vehicle's protocols reply on (``sender.send(msg, peer)``) and what its stream
schedule (``streams.py``: which telemetry is due on which link, at what rate) and parameter pump are kept
per.
"""

from __future__ import annotations

import time

from gateway.mavlink.transport import PEER_TIMEOUT_S, Link, new_mav
from gateway.mavlink.transport import mavlink as M


class _Writer:
    """File-like sink that pymavlink's ``MAVLink.send`` writes packed bytes into."""

    def __init__(self) -> None:
        self.last = b""

    def write(self, buf: bytes) -> None:
        self.last = bytes(buf)


class LinkSender:
    """The sending half of ``link``: ``send(msg, peer=None)`` packs ``msg`` and sends it to ``peer`` or
    to every destination of the link. The vehicle's identity (sysid, compid) is in the packer."""

    def __init__(self, link: Link) -> None:
        self.link = link
        self._writer = _Writer()
        self._packer = new_mav(link, self._writer)

    def send(self, msg: M.MAVLink_message, peer=None) -> None:
        """Pack ``msg`` with this link's sequence (and signature) and send it to ``peer`` or all peers."""
        link = self.link
        self._packer.send(msg)
        buf = self._writer.last
        link.stats.tx_messages += 1
        if link.tlog is not None:
            link.tlog.write(buf)
        beacon = msg.get_msgId() == M.MAVLINK_MSG_ID_HEARTBEAT
        for dest in [peer] if peer is not None else self._destinations(beacon):
            try:
                if link.kind == "tcpin":
                    conn = link.clients.get(dest)
                    if conn is not None:
                        conn.send(buf)
                else:
                    link.sock.sendto(buf, dest)
            except (BlockingIOError, InterruptedError):
                link.stats.send_errors += 1
            except OSError:
                link.stats.send_errors += 1
                if link.kind == "tcpin":
                    link.drop_client(dest)

    def _destinations(self, beacon: bool = False) -> list:
        """Where a broadcast goes: TCP clients, UDP peers heard from in the last PEER_TIMEOUT_S and a
        ``udpout`` link's configured address (with signing required: only once it has authenticated,
        except for the HEARTBEAT ``beacon``)."""
        link = self.link
        if link.kind == "tcpin":
            return [c for c in link.clients if c in link.peers or not link.signing_required]
        now = time.monotonic()
        peers = [a for a, t in link.peers.items() if now - t < PEER_TIMEOUT_S]
        if link.kind == "udpout" and link.fixed not in peers and (beacon or not link.signing_required):
            return [link.fixed] + peers
        return peers

