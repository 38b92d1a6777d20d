"""MAVLink in (thin shell): each link's socket read and parsed, each message routed to its handler.

As PX4's ``mavlink_receiver`` beside the side that packs and sends streams (here ``sender.py``), this module
is the vehicle's MAVLink ingress: ``LinkReceiver`` drains one link's socket (UDP datagrams, or each TCP
client's stream), parses with ``robust_parsing`` (bad CRC, bad length, bad prefix, unknown incompat flags
and bad or missing signatures become counted drops, logged once per kind, never exceptions), records each
message in the .tlog and notes its sender as a destination (with signing required: only by a message
that passed the signature check; an unsigned or wrong-key sender is counted once and sent nothing).
``Receiver`` does that for every link of the vehicle and routes each message by its type to a handler
``handler(sender, peer, msg, now)`` when it is addressed to us, the handler replying on the link's
``sender.LinkSender``. The socket and the per-peer tables both halves use are the link's (``transport.Link``).
"""

from __future__ import annotations

import logging
import re
import socket
import time
from collections.abc import Callable

from gateway.mavlink.sender import LinkSender
from gateway.mavlink.transport import MAX_DATAGRAM, Link, new_mav
from gateway.mavlink.transport import mavlink as M

log = logging.getLogger("gateway.mavlink.transport")  # the links' log lines keep their logger
vehicle_log = logging.getLogger("gateway.mavlink.vehicle")  # and the dispatch's the vehicle's

TO_ANYONE, TO_SYSTEM, TO_COMPONENT = 0, 1, 2  # how a message must be addressed to reach a handler

Handler = Callable[[LinkSender, object, M.MAVLink_message, float], None]


class LinkReceiver:
    """The receiving half of ``link``: ``receive()`` returns the messages that came in (non-blocking)."""

    def __init__(self, link: Link) -> None:
        self.link = link

    def receive(self, max_packets: int = 256) -> list[tuple[object, M.MAVLink_message]]:
        """Drain up to ``max_packets`` datagrams / reads; returns (peer, message) pairs."""
        link = self.link
        out: list[tuple[object, M.MAVLink_message]] = []
        if link.kind == "tcpin":
            self._accept()
            for peer, conn in list(link.clients.items()):
                for _ in range(max_packets):
                    try:
                        data = conn.recv(MAX_DATAGRAM)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:
                        data = b""
                    if not data:
                        link.drop_client(peer)
                        break
                    self._receive_from(peer, data, out)
            return out
        for _ in range(max_packets):
            try:
                data, addr = link.sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. ICMP port unreachable from a udpout peer that is not there yet
                continue
            self._receive_from(addr, data, out)
        return out

    def _receive_from(self, addr, data: bytes, out: list) -> None:
        """Parse ``data`` from ``addr`` into ``out``; a sender becomes a destination when signing is off,
        or by a message that passed the signature check."""
        link = self.link
        accepted = len(out)
        self._parse(addr, data, out)
        if len(out) > accepted or not link.signing_required:
            link.peers[addr] = time.monotonic()
        elif addr not in link.peers:
            self._refuse(addr)

    def _refuse(self, addr) -> None:
        """Signing required and ``addr`` sent nothing that passed the check: count and log it once."""
        link = self.link
        if addr in link.refused:
            return
        if len(link.refused) >= 1024:  # a spoofing flood must not grow memory without bound
            link.refused.clear()
        link.refused.add(addr)
        link.stats.unauthenticated_peers += 1
        if link.stats.unauthenticated_peers <= 8:
            log.warning("%s: %s sent no correctly signed MAVLink (signing required): it gets nothing; "
                        "further ones counted only", link.url, addr)

    def _accept(self) -> None:
        link = self.link
        while True:
            try:
                conn, addr = link.sock.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            conn.setblocking(False)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            link.clients[addr] = conn

    def _parse(self, peer, data: bytes, out: list) -> None:
        link = self.link
        parser = link.parsers.get(peer)
        if parser is None:
            parser = link.parsers[peer] = new_mav(link, None)
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception as exc:  # robust parsing should not raise; never let a packet kill the loop
            msgs = []
            self._count_bad(f"parser exception: {exc}")
            parser.buf = bytearray()
            parser.buf_index = 0
        if link.kind != "tcpin" and parser.buf_len() > 0:
            # a datagram carries whole frames: bytes left over are a truncated frame
            self._count_bad("truncated frame")
            link.parsers[peer] = new_mav(link, None)
        for m in msgs:
            if isinstance(m, M.MAVLink_bad_data):
                reason = str(getattr(m, "reason", "bad data"))
                if "signature" in reason.lower():
                    link.stats.signature_rejected += 1
                self._count_bad(reason)
                continue
            if isinstance(m, M.MAVLink_unknown):
                link.stats.unknown_ids += 1
                continue
            link.stats.rx_messages += 1
            if link.tlog is not None:
                link.tlog.write(m.get_msgbuf())
            out.append((peer, m))

    def _count_bad(self, reason: str) -> None:
        stats = self.link.stats
        stats.malformed += 1
        # one log line per kind of fault, not per byte value: "invalid incompat_flags 0xa5" and "... 0x3c" are
        # the same fault (a fuzzer or a noisy link would otherwise log hundreds of variants)
        key = re.sub(r"0x[0-9a-fA-F]+|\d+", "#", reason.split(" in msgID")[0])[:60]
        first = key not in stats.reasons
        stats.reasons[key] = stats.reasons.get(key, 0) + 1
        if first:
            log.warning("%s: dropped malformed MAVLink data (%s); further ones counted only", self.link.url, reason)


class Receiver:
    """MAVLink in for one vehicle (system id ``sysid``): ``poll(now)`` reads every link and hands each message
    addressed to us to its route, ``routes``: message type -> (how it must be addressed: ``TO_ANYONE``,
    ``TO_SYSTEM`` or ``TO_COMPONENT``, handler), the handler given the link's sender to reply on."""

    def __init__(self, sysid: int, routes: dict[str, tuple[int, Handler]]) -> None:
        self.sysid = sysid
        self.routes = routes
        self._links: list[tuple[LinkReceiver, LinkSender]] = []

    def add_link(self, link: Link, sender: LinkSender) -> None:
        self._links.append((LinkReceiver(link), sender))

    def poll(self, now: float) -> None:
        """Every link drained; each message handled in the order it came (a handler that raises is logged)."""
        for rx, sender in self._links:
            for peer, msg in rx.receive():
                self._handle(sender, peer, msg, now)

    def _for_us(self, target_system: int, target_component: int | None = None) -> bool:
        if target_system not in (0, self.sysid):
            return False
        return target_component is None or target_component in (M.MAV_COMP_ID_ALL, M.MAV_COMP_ID_AUTOPILOT1)

    def _handle(self, sender: LinkSender, peer, msg, now: float) -> None:
        t = msg.get_type()
        entry = self.routes.get(t)
        if entry is None:
            return
        to, handler = entry
        if to == TO_COMPONENT and not self._for_us(msg.target_system, msg.target_component):
            return
        if to == TO_SYSTEM and not self._for_us(msg.target_system):
            return
        try:
            handler(sender, peer, msg, now)
        except Exception:
            vehicle_log.exception("MAVLink: handling %s failed", t)  # a command's ack was sent by on_command's finally

