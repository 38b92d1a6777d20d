"""MAVLink 2 links over UDP/TCP (non-blocking), optional signing, and the .tlog recorder (thin shell): the
endpoint (``Link``: socket, peers, signing) that MAVLink in (``receiver.py``) and out (``sender.py``) share.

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

import os
import socket
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")  # pymavlink picks the wire version from this at import
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402  (common + ArduPilot messages)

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
    """One MAVLink endpoint: its socket and the per-peer tables both halves use, the receiving half
    (``receiver.LinkReceiver``: reads, parses, notes who is heard from) and the sending half
    (``sender.LinkSender``: packs, sends to the destinations). The vehicle's identity (sysid, compid 1) and
    the signing settings are what ``new_mav`` builds the packer and the parsers with."""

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
        self.signing_key, self.signing_required, self.link_id = signing_key, signing_required, link_id
        self.parsers: dict[object, mavlink.MAVLink] = {}
        self.peers: dict[object, float] = {}  # destinations: addr -> last accepted packet (monotonic s)
        self.refused: set[object] = set()  # signing required: addresses that sent only rejected data
        self.clients: dict[object, socket.socket] = {}
        self.fixed: tuple[str, int] | None = None  # udpout: the configured peer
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
                self.fixed = (host, port)
            _enlarge_receive_buffer(self.sock)
        self.sock.setblocking(False)

    def fileno(self) -> int:
        return self.sock.fileno()

    def drop_client(self, peer) -> None:
        """Forget a TCP client (it closed, or a send to it failed): its socket, parser and destination."""
        conn = self.clients.pop(peer, None)
        self.parsers.pop(peer, None)
        self.peers.pop(peer, None)
        if conn is not None:
            conn.close()

    def close(self) -> None:
        for peer in list(self.clients):
            self.drop_client(peer)
        self.sock.close()


def new_mav(link: Link, sink) -> mavlink.MAVLink:
    """A pymavlink packer (``sink``: where packed bytes go) or parser (``sink`` None) of ``link``: its
    identity, ``robust_parsing``, and its signing settings (with signing required, unsigned data refused)."""
    mav = mavlink.MAVLink(sink, link.sysid, link.compid)
    mav.robust_parsing = True
    key, required = link.signing_key, link.signing_required
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.link_id = link.link_id
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)  # 10 us since 2015-01-01
        mav.signing.allow_unsigned_callback = (lambda _m, _id: False) if required else (lambda _m, _id: True)
    return mav
