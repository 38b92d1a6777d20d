"""Opening and closing Zenoh sessions from ``configs/zenoh/*.json5`` (issue 3).

The JSON5 file gives mode (peer / client / router) and endpoints; callers may override the endpoints
(tests pick free ports, the netns test points clients at a router). Multicast scouting is forced off
unless the file turns it on explicitly: peers find each other only through configured endpoints, so
two developers' runs on one machine never join each other's sessions.

``low_latency=True`` switches on Zenoh's low-latency unicast transport (no batching, no fragmentation:
a sample must fit one batch, ~64 KB; QoS off, which it requires), unless the file already sets
``transport/unicast/lowlatency``. The plant and the gateway ask for it in lockstep only, where it
raised the real-time factor 13.9x -> 16.2x (medians of 6 interleaved 20 s flights, processes
co-located). Realtime stays on the default transport: its control-period jitter p99 went 0.1-4 ms
from run to run here in every build, too noisy to show that low latency does it no harm. A peer
without it still connects to one with it (tested with a ping-pong).
"""

from __future__ import annotations

import contextlib
import json
import logging
import threading
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import zenoh

from qdelay_sitl.strict import ConfigError

log = logging.getLogger(__name__)

MODES = ("peer", "client", "router")


def load_config(
    path: str | Path | None = None,
    *,
    mode: str | None = None,
    listen: Sequence[str] | None = None,
    connect: Sequence[str] | None = None,
    low_latency: bool = False,
    auth=None,
) -> zenoh.Config:
    """A ``zenoh.Config`` from a JSON5 file (or Zenoh's defaults), with optional overrides.

    ``auth`` (a ``qdelay_sitl.zenoh_security.ClientAuth``) adds user + password (read from its file now)
    and TLS files, for a router started with ``--credentials`` / ``--tls-*`` (issue 13).

    Raises:
        ConfigError: missing or unreadable file, unknown keys (Zenoh rejects them), bad mode.
    """
    if path is None:
        cfg = zenoh.Config()
        where = "<default zenoh config>"
    else:
        p = Path(path)
        where = str(p)
        if not p.is_file():
            raise ConfigError(p, None, "zenoh config file not found")
        try:
            cfg = zenoh.Config.from_file(str(p))
        except Exception as e:  # zenoh raises ZError with the parser's message
            raise ConfigError(p, None, f"invalid zenoh config: {e}") from None
    try:
        if mode is not None:
            if mode not in MODES:
                raise ConfigError(where, "mode", f"must be one of {MODES}, got {mode!r}")
            cfg.insert_json5("mode", json.dumps(mode))
        if listen is not None:
            cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
        if connect is not None:
            cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
        if json.loads(cfg.get_json("scouting/multicast/enabled")) is None:
            cfg.insert_json5("scouting/multicast/enabled", "false")
        if low_latency and not json.loads(cfg.get_json("transport/unicast/lowlatency")):
            cfg.insert_json5("transport/unicast/lowlatency", "true")
            cfg.insert_json5("transport/unicast/qos/enabled", "false")
        if auth is not None:
            auth.apply(cfg, where)
    except ConfigError:
        raise
    except Exception as e:
        raise ConfigError(where, None, f"cannot apply overrides: {e}") from None
    return cfg


def describe(cfg: zenoh.Config) -> str:
    """One line: mode, listen and connect endpoints (for logs)."""
    mode = json.loads(cfg.get_json("mode")) or "peer"
    lst = json.loads(cfg.get_json("listen/endpoints"))
    if isinstance(lst, dict):
        lst = lst.get(mode, [])
    con = json.loads(cfg.get_json("connect/endpoints"))
    ll = " lowlatency" if json.loads(cfg.get_json("transport/unicast/lowlatency")) else ""
    return f"mode={mode} listen={lst} connect={con}{ll}"


def open_session(
    path: str | Path | None = None,
    *,
    mode: str | None = None,
    listen: Sequence[str] | None = None,
    connect: Sequence[str] | None = None,
    low_latency: bool = False,
    auth=None,
) -> zenoh.Session:
    """Open a session (see ``load_config``). The caller must ``close()`` it (or use ``session``)."""
    cfg = load_config(path, mode=mode, listen=listen, connect=connect, low_latency=low_latency, auth=auth)
    who = "" if auth is None else f" ({auth.describe()})"
    log.info("opening zenoh session: %s%s", describe(cfg), who)
    try:
        return zenoh.open(cfg)
    except Exception as e:  # zenoh.ZError: unreachable router, or the router refused the login / certificate
        hint = "; the router refused the login or certificate, or is not reachable" if auth is not None else ""
        log.error("cannot open the zenoh session (%s%s): %s%s", describe(cfg), who, str(e).split(" at ")[0], hint)
        raise


@contextlib.contextmanager
def session(
    path: str | Path | None = None,
    *,
    mode: str | None = None,
    listen: Sequence[str] | None = None,
    connect: Sequence[str] | None = None,
) -> Iterator[zenoh.Session]:
    """Context manager that opens a session and always closes it explicitly (a session left open can
    keep the interpreter from exiting)."""
    s = open_session(path, mode=mode, listen=listen, connect=connect)
    try:
        yield s
    finally:
        close_quietly(s)


#: How long a shutdown step (closing a session, withdrawing a token) may take before the process goes on
#: without it [s]. Zenoh's close waits for the callbacks in flight, and has been seen to hang: a lockstep
#: plant under a loaded machine wrote its flight log, then sat in its shutdown for over 20 s (one run in
#: about 150 of the realtime and fault tests). A process must stop within seconds, logs flushed.
SHUTDOWN_STEP_TIMEOUT_S = 5.0
_stuck: list[str] = []


def _bounded(step: Callable[[], object], what: str, timeout_s: float) -> None:
    """Run ``step`` on a daemon thread and wait at most ``timeout_s``; a step that does not return is
    logged once and recorded (``stuck_shutdown_steps``), and the caller goes on."""
    done = threading.Event()
    errors: list[BaseException] = []

    def run() -> None:
        try:
            step()
        except Exception as e:  # noqa: BLE001 - shutdown path: reported below, never raised
            errors.append(e)
        finally:
            done.set()

    threading.Thread(target=run, name=f"shutdown: {what}", daemon=True).start()
    if not done.wait(timeout_s):
        _stuck.append(what)
        log.warning("%s did not return within %.1f s: going on without it", what, timeout_s)
    elif errors:
        log.warning("%s failed: %s", what, errors[0])


def stuck_shutdown_steps() -> list[str]:
    """The shutdown steps of this process that did not return in time (the process then exits with
    ``os._exit`` once its logs are flushed: a stuck Zenoh thread would also hold up the interpreter's exit)."""
    return list(_stuck)


def close_quietly(s: zenoh.Session | None, timeout_s: float | None = None) -> None:
    """Close ``s`` if open, within ``timeout_s`` (default ``SHUTDOWN_STEP_TIMEOUT_S``); log instead of
    raising or hanging (used on shutdown paths)."""
    if s is None:
        return
    try:
        if s.is_closed():
            return
    except Exception:  # noqa: BLE001 - shutdown path
        return
    _bounded(s.close, "closing the zenoh session", SHUTDOWN_STEP_TIMEOUT_S if timeout_s is None else timeout_s)


def undeclare_quietly(token, timeout_s: float | None = None) -> None:
    """Withdraw a liveliness token (or any declared entity) if there is one, within ``timeout_s``; the
    session may already be gone on a shutdown path, and then there is nothing left to withdraw."""
    if token is None:
        return

    def undeclare() -> None:
        try:
            token.undeclare()
        except Exception:  # noqa: BLE001 - shutdown path: the session may be closed already
            pass

    _bounded(undeclare, "withdrawing a liveliness token",
             SHUTDOWN_STEP_TIMEOUT_S if timeout_s is None else timeout_s)
