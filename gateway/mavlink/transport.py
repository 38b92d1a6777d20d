"""MAVLink 2 links over UDP/TCP (non-blocking), optional signing, and the .tlog recorder (thin shell).

Link URLs (pymavlink's spelling): ``udpout:HOST:PORT`` (send to a fixed peer from an ephemeral port,
answer whoever replies there, like PX4's GCS and API links), ``udpin:HOST:PORT`` (bind; send to the
peers heard from in the last 10 s), ``tcpin:HOST:PORT`` (listen; each client has its own parser).

Every link parses with ``robust_parsing``: bad CRC, bad length, bad prefix, unknown incompat flags and
bad or missing signatures become counted drops, never exceptions. With signing required a peer earns
replies and telemetry only by a message that passed the signature check: an unsigned or wrong-key sender
is counted (``unauthenticated_peers``), logged once, and sent nothing. The one exception is the signed
HEARTBEAT beacon to a ``udpout`` link's configured address, so that a signing GCS can find the vehicle
(signing authenticates, it does not hide; what the beacon carries is public). Messages in and out are
written to a
``.tlog`` (per message: 8-byte big-endian UNIX time in microseconds, then the raw packet), which
pymavlink's ``mavlogdump.py`` reads.
"""

from __future__ import annotations

import logging
import os
import re
import socket
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")  # pymavlink picks the wire version from this at import
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402  (common + ArduPilot messages)

log = logging.getLogger(__name__)

PEER_TIMEOUT_S = 10.0
MAX_DATAGRAM = 65535


@dataclass
class LinkStats:
    """Counters of one link."""

    rx_messages: int = 0
    tx_messages: int = 0
    malformed: int = 0
    signature_rejected: int = 0
    unknown_ids: int = 0
    send_errors: int = 0
    unauthenticated_peers: int = 0  # addresses heard from that never passed the signature check
    reasons: dict[str, int] = field(default_factory=dict)


def session_tlog_path(base: str | Path, t_unix_s: float) -> Path:
    """The fresh file one session records into: ``out/mavlink.tlog`` started at 2026-12-16 05:59:12 UTC ->
    ``out/mavlink-20261216-055912.tlog`` (``-2``, ``-3``, ... when that name is taken), so a session never
    appends to another's log, and the names sort by start time as PX4's and QGroundControl's logs do."""
    base = Path(base)
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime(t_unix_s))
    path = base.with_name(f"{base.stem}-{stamp}{base.suffix or '.tlog'}")
    k = 1
    while path.exists():
        k += 1
        path = base.with_name(f"{base.stem}-{stamp}-{k}{base.suffix or '.tlog'}")
    return path


class TlogWriter:
    """One session's .tlog: ``>Q`` microseconds since the UNIX epoch + the packet bytes. ``base`` names the
    series (``out/mavlink.tlog``); the file written is ``session_tlog_path(base, now)`` (``.path``)."""

    def __init__(self, base: str | Path) -> None:
        Path(base).parent.mkdir(parents=True, exist_ok=True)
        self.path = session_tlog_path(base, time.time())
        self._fh = self.path.open("xb", buffering=1 << 16)  # exclusive: never another session's file
        self.count = 0

    def write(self, packet: bytes, t_unix_s: float | None = None) -> None:
        t = time.time() if t_unix_s is None else t_unix_s
        self._fh.write(struct.pack(">Q", int(t * 1e6)) + bytes(packet))
        self.count += 1

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.flush()
            self._fh.close()


class _Writer:
    """File-like sink that pymavlink's ``MAVLink.send`` writes packed bytes into."""

    def __init__(self) -> None:
        self.last = b""

    def write(self, buf: bytes) -> None:
        self.last = bytes(buf)


def parse_url(url: str) -> tuple[str, str, int]:
    """``"udpout:127.0.0.1:14550"`` -> ("udpout", "127.0.0.1", 14550); ValueError when malformed."""
    parts = url.split(":")
    if len(parts) != 3 or parts[0] not in ("udpout", "udpin", "tcpin"):
        raise ValueError(f"link URL must be udpout|udpin|tcpin:HOST:PORT, got {url!r}")
    try:
        port = int(parts[2])
    except ValueError:
        raise ValueError(f"link URL port must be an integer, got {url!r}") from None
    if not (0 if parts[0] != "udpout" else 1) <= port < 65536:  # udpin/tcpin port 0: the OS picks one
        raise ValueError(f"link URL port out of range in {url!r}")
    return parts[0], parts[1], port


UDP_RCVBUF_BYTES = 4 << 20


def _enlarge_receive_buffer(sock: socket.socket) -> None:
    """Ask for a ``UDP_RCVBUF_BYTES`` receive buffer (the kernel caps it at ``net.core.rmem_max``). The
    default (~208 kB of kernel memory: a few hundred small datagrams) overflows when a ground station's
    burst meets a vehicle thread kept off the CPU for ~0.1 s by a loaded machine: the kernel drops the
    datagrams (``RcvbufErrors`` in /proc/net/snmp), a command among them would never get its ACK. A bigger
    buffer absorbs such a stall (issue 26; the same happened on the receiving side of the robustness
    suite's ground station, which lost an ACK the gateway had sent: tests/robustness/_mav.py)."""
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RCVBUF_BYTES)
    except OSError:
        pass  # the default buffer still works


class Link:
    """One MAVLink endpoint. ``receive()`` returns decoded messages (non-blocking), ``send(msg)`` packs
    and sends to the link's peers. The vehicle's identity (sysid, compid 1) is in the packer."""

    def __init__(
        self,
        url: str,
        sysid: int,
        compid: int = 1,
        signing_key: bytes | None = None,
        signing_required: bool = False,
        link_id: int = 0,
        tlog: TlogWriter | None = None,
    ) -> None:
        self.url = url
        self.kind, host, port = parse_url(url)
        self.sysid, self.compid = sysid, compid
        self.stats = LinkStats()
        self.tlog = tlog
        self._signing = (signing_key, signing_required, link_id)
        self._writer = _Writer()
        self._packer = self._new_mav(self._writer)
        self._parsers: dict[object, mavlink.MAVLink] = {}
        self._peers: dict[object, float] = {}  # destinations: addr -> last accepted packet (monotonic s)
        self._refused: set[object] = set()  # signing required: addresses that sent only rejected data
        self._clients: dict[object, socket.socket] = {}
        self.sock: socket.socket
        if self.kind == "tcpin":
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.sock.bind((host, port))
            self.sock.listen(4)
        else:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            if self.kind == "udpin":
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self.sock.bind((host, port))
            else:
                self.sock.bind(("127.0.0.1" if host in ("127.0.0.1", "localhost") else "0.0.0.0", 0))
                self._fixed = (host, port)
            _enlarge_receive_buffer(self.sock)
        self.sock.setblocking(False)

    def _new_mav(self, sink) -> mavlink.MAVLink:
        mav = mavlink.MAVLink(sink, self.sysid, self.compid)
        mav.robust_parsing = True
        key, required, link_id = self._signing
        if key is not None:
            mav.signing.secret_key = key
            mav.signing.link_id = link_id
            mav.signing.sign_outgoing = True
            mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)  # 10 us since 2015-01-01
            mav.signing.allow_unsigned_callback = (lambda _m, _id: False) if required else (lambda _m, _id: True)
        return mav

    # ------------------------------------------------------------------ receive
    def fileno(self) -> int:
        return self.sock.fileno()

    def receive(self, max_packets: int = 256) -> list[tuple[object, mavlink.MAVLink_message]]:
        """Drain up to ``max_packets`` datagrams / reads; returns (peer, message) pairs."""
        out: list[tuple[object, mavlink.MAVLink_message]] = []
        if self.kind == "tcpin":
            self._accept()
            for peer, conn in list(self._clients.items()):
                for _ in range(max_packets):
                    try:
                        data = conn.recv(MAX_DATAGRAM)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:
                        data = b""
                    if not data:
                        self._drop_client(peer)
                        break
                    self._receive_from(peer, data, out)
            return out
        for _ in range(max_packets):
            try:
                data, addr = self.sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. ICMP port unreachable from a udpout peer that is not there yet
                continue
            self._receive_from(addr, data, out)
        return out

    def _receive_from(self, addr, data: bytes, out: list) -> None:
        """Parse ``data`` from ``addr`` into ``out``; a sender becomes a destination when signing is off,
        or by a message that passed the signature check."""
        accepted = len(out)
        self._parse(addr, data, out)
        if len(out) > accepted or not self._signing[1]:
            self._peers[addr] = time.monotonic()
        elif addr not in self._peers:
            self._refuse(addr)

    def _refuse(self, addr) -> None:
        """Signing required and ``addr`` sent nothing that passed the check: count and log it once."""
        if addr in self._refused:
            return
        if len(self._refused) >= 1024:  # a spoofing flood must not grow memory without bound
            self._refused.clear()
        self._refused.add(addr)
        self.stats.unauthenticated_peers += 1
        if self.stats.unauthenticated_peers <= 8:
            log.warning("%s: %s sent no correctly signed MAVLink (signing required): it gets nothing; "
                        "further ones counted only", self.url, addr)

    def _accept(self) -> None:
        while True:
            try:
                conn, addr = self.sock.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            conn.setblocking(False)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._clients[addr] = conn

    def _drop_client(self, peer) -> None:
        conn = self._clients.pop(peer, None)
        self._parsers.pop(peer, None)
        self._peers.pop(peer, None)
        if conn is not None:
            conn.close()

    def _parse(self, peer, data: bytes, out: list) -> None:
        parser = self._parsers.get(peer)
        if parser is None:
            parser = self._parsers[peer] = self._new_mav(None)
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception as exc:  # robust parsing should not raise; never let a packet kill the loop
            msgs = []
            self._count_bad(f"parser exception: {exc}")
            parser.buf = bytearray()
            parser.buf_index = 0
        if self.kind != "tcpin" and parser.buf_len() > 0:
            # a datagram carries whole frames: bytes left over are a truncated frame
            self._count_bad("truncated frame")
            self._parsers[peer] = self._new_mav(None)
        for m in msgs:
            if isinstance(m, mavlink.MAVLink_bad_data):
                reason = str(getattr(m, "reason", "bad data"))
                if "signature" in reason.lower():
                    self.stats.signature_rejected += 1
                self._count_bad(reason)
                continue
            if isinstance(m, mavlink.MAVLink_unknown):
                self.stats.unknown_ids += 1
                continue
            self.stats.rx_messages += 1
            if self.tlog is not None:
                self.tlog.write(m.get_msgbuf())
            out.append((peer, m))

    def _count_bad(self, reason: str) -> None:
        self.stats.malformed += 1
        # one log line per kind of fault, not per byte value: "invalid incompat_flags 0xa5" and "... 0x3c" are
        # the same fault (a fuzzer or a noisy link would otherwise log hundreds of variants)
        key = re.sub(r"0x[0-9a-fA-F]+|\d+", "#", reason.split(" in msgID")[0])[:60]
        first = key not in self.stats.reasons
        self.stats.reasons[key] = self.stats.reasons.get(key, 0) + 1
        if first:
            log.warning("%s: dropped malformed MAVLink data (%s); further ones counted only", self.url, reason)

    # ------------------------------------------------------------------ send
    def send(self, msg: mavlink.MAVLink_message, peer=None) -> None:
        """Pack ``msg`` with this link's sequence (and signature) and send it to ``peer`` or all peers."""
        self._packer.send(msg)
        buf = self._writer.last
        self.stats.tx_messages += 1
        if self.tlog is not None:
            self.tlog.write(buf)
        beacon = msg.get_msgId() == mavlink.MAVLINK_MSG_ID_HEARTBEAT
        for dest in [peer] if peer is not None else self._destinations(beacon):
            try:
                if self.kind == "tcpin":
                    conn = self._clients.get(dest)
                    if conn is not None:
                        conn.send(buf)
                else:
                    self.sock.sendto(buf, dest)
            except (BlockingIOError, InterruptedError):
                self.stats.send_errors += 1
            except OSError:
                self.stats.send_errors += 1
                if self.kind == "tcpin":
                    self._drop_client(dest)

    def _destinations(self, beacon: bool = False) -> list:
        """Where a broadcast goes: TCP clients, UDP peers heard from in the last PEER_TIMEOUT_S and a
        ``udpout`` link's configured address (with signing required: only once it has authenticated,
        except for the HEARTBEAT ``beacon``)."""
        if self.kind == "tcpin":
            return [c for c in self._clients if c in self._peers or not self._signing[1]]
        now = time.monotonic()
        peers = [a for a, t in self._peers.items() if now - t < PEER_TIMEOUT_S]
        if self.kind == "udpout" and self._fixed not in peers and (beacon or not self._signing[1]):
            return [self._fixed] + peers
        return peers

    def close(self) -> None:
        for peer in list(self._clients):
            self._drop_client(peer)
        self.sock.close()
