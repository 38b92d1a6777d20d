"""The local lockstep link (issue 24): plant and gateway of one lockstep flight on one machine exchange the
per-step samples (STATE one way, ROTOR / OUTER the other, the wire format's bytes unchanged) over a Unix
``SOCK_SEQPACKET`` socket instead of Zenoh, when the SITL config says ``lockstep_link = "local"``.

Why: a lockstep step is one round trip, and through Zenoh-python each hop costs ~60-90 us of CPU in each
process (a Rust runtime thread's wake-up, the GIL, the sample objects); a Unix socket hop costs a few. Zenoh
stays the default and everything else stays on it (liveliness, link statistics, delay changes, onboard
configs): only the hot path moves.

How the two meet: the gateway binds a socket in the abstract namespace under a fresh random name (nothing
on disk; a second flight on the machine gets its own name) and answers a Zenoh query on
``qdelay/<vehicle>/lockstep/local`` with that name and its host (boot id + network namespace: an abstract
socket is reachable within one namespace of one boot only). The plant asks after the gateway's liveliness
came; if no answer comes, the host differs or the connection is refused, it logs why and stays on Zenoh
(``local`` is a wish, never a failure: a gateway on another machine still flies). If the socket closes
mid-flight (the gateway went), the plant goes back to Zenoh, where a restarted gateway finds it.

A local link bypasses what only Zenoh does: routers, relays between sessions, access control and TLS.
``SOCK_SEQPACKET`` keeps message boundaries: one ``send`` is one sample, one ``recv`` returns it whole.
"""

from __future__ import annotations

import json
import logging
import os
import secrets
import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path

LINKS = ("zenoh", "local")  # the SITL config's lockstep_link
MAX_FRAME = 65536  # larger than any sample of the wire format
QUERY_TIMEOUT_S = 2.0
RETRY_S = 0.05  # between queries that met no queryable

Send = Callable[[bytes], None]


def host_id() -> str:
    """This boot and network namespace: two processes with the same id reach each other's abstract sockets."""
    try:
        boot = Path("/proc/sys/kernel/random/boot_id").read_text().strip()
        netns = os.stat("/proc/self/ns/net").st_ino
    except OSError:
        return ""  # not Linux: no abstract sockets, never local
    return f"{boot}/{netns}"


def _seqpacket() -> socket.socket:
    return socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)


def _reader_loop(sock: socket.socket, on_frame: Callable[[bytes], None]) -> None:
    """Call ``on_frame`` with every sample received on ``sock`` until it closes (or an answer cannot go out:
    the peer went)."""
    while True:
        try:
            buf = sock.recv(MAX_FRAME)
            if not buf:
                return
            on_frame(buf)
        except OSError:
            return


def _thread(target, *args) -> None:  # noqa: ANN001
    threading.Thread(target=target, args=args, name="local-lockstep", daemon=True).start()


class LocalServer:
    """The gateway's end: a listening abstract socket and a Zenoh queryable offering it. Each plant that
    connects gets a reader thread calling ``on_frame(sample_bytes, send)`` (``send`` answers that plant)."""

    def __init__(self, session, key: str, on_frame: Callable[[bytes, Send], None], log: logging.Logger) -> None:
        self.address = f"qdelay-lockstep-{os.getpid()}-{secrets.token_hex(8)}"
        self._on_frame, self.log = on_frame, log
        self._sock = _seqpacket()
        self._sock.bind("\0" + self.address)
        self._sock.listen(2)
        self._conns: list[socket.socket] = []
        self._offer = json.dumps({"address": self.address, "host": host_id()}).encode()
        self._queryable = session.declare_queryable(key, self._on_query)
        _thread(self._accept)
        log.info("lockstep link: offering a local socket (@%s) on %s", self.address, key)

    def _on_query(self, query) -> None:
        query.reply(query.key_expr, self._offer)

    def _accept(self) -> None:
        while True:
            try:
                conn, _ = self._sock.accept()
            except OSError:
                return  # closed
            self._conns.append(conn)
            self.log.info("lockstep link: a plant connected on the local socket")
            _thread(_reader_loop, conn, lambda buf, c=conn: self._on_frame(buf, c.send))

    def close(self) -> None:
        try:
            self._queryable.undeclare()
        except Exception:  # noqa: BLE001 - shutdown path: the session may be closed already
            pass
        for s in (self._sock, *self._conns):
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            s.close()


class LocalLink:
    """The plant's end, connected: ``send`` a sample; every sample received goes to ``on_frame``; when the
    socket closes ``on_closed`` is called once (from the reader thread)."""

    def __init__(self, sock: socket.socket, address: str, on_frame: Callable[[bytes], None],
                 on_closed: Callable[[], None]) -> None:
        self.address = address
        self._sock = sock
        self.send: Send = sock.send

        def run() -> None:
            _reader_loop(sock, on_frame)
            on_closed()

        _thread(run)

    def close(self) -> None:
        try:
            self._sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self._sock.close()


def _offer(session, key: str, timeout_s: float) -> bytes | None:
    deadline = time.monotonic() + timeout_s
    while True:
        left = deadline - time.monotonic()
        for reply in session.get(key, timeout=max(left, 0.05)):
            if reply.ok is not None:
                return reply.ok.payload.to_bytes()
        if time.monotonic() + RETRY_S >= deadline:
            return None
        time.sleep(RETRY_S)


def connect(session, key: str, on_frame: Callable[[bytes], None], on_closed: Callable[[], None],
            timeout_s: float = QUERY_TIMEOUT_S) -> tuple[LocalLink | None, str]:
    """Ask the gateway's offer on ``key`` and connect to it: ``(link, how)`` or ``(None, why not)``. The
    query is repeated until ``timeout_s`` (a query that meets no queryable returns at once: its declaration
    may not have reached this session yet)."""
    offer = _offer(session, key, timeout_s)
    if offer is None:
        return None, f"no gateway answered on {key} within {timeout_s:g} s"
    try:
        o = json.loads(offer)
        address, host = str(o["address"]), str(o["host"])
    except (ValueError, KeyError, TypeError):
        return None, f"the gateway's offer on {key} is malformed: {offer[:80]!r}"
    if not host or host != host_id():
        return None, "the gateway is on another host or network namespace"
    sock = _seqpacket()
    try:
        sock.connect("\0" + address)
    except OSError as e:
        sock.close()
        return None, f"cannot connect to the gateway's socket @{address}: {e}"
    return LocalLink(sock, address, on_frame, on_closed), f"local socket @{address}"
