"""``qdelay-sitl router``: a Zenoh router as a Python session in router mode (zenohd is not installable
from our registries). Routes between client sessions, e.g. plant and gateway on different hosts."""

from __future__ import annotations

from pathlib import Path

DEFAULT = "zenoh/router.json5"  # through the config layers (qdelay_sitl.config_paths)


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("router", help="run a Zenoh router (Python session in router mode)")
    p.add_argument("--config", type=Path, help="zenoh JSON5 (default: the shipped zenoh/router.json5)")
    p.add_argument("--listen", action="append", metavar="ENDPOINT", help="override listen endpoints")
    p.set_defaults(func=run)


def run(args) -> int:
    from qdelay_sitl.config import ConfigError
    from qdelay_sitl.config_paths import config_file
    from qdelay_sitl.procutil import setup_logging, stop_event_on_signals
    from qdelay_sitl.zenoh_session import close_quietly, open_session

    log = setup_logging("router")
    stop = stop_event_on_signals()
    try:
        s = open_session(args.config or config_file(DEFAULT), mode="router", listen=args.listen)
    except ConfigError as e:
        log.error("%s", e)
        return 2
    try:
        log.info("router ready (zid %s)", s.zid())
        while not stop.wait(0.2):
            pass
    finally:
        close_quietly(s)
    log.info("router stopped")
    return 0
