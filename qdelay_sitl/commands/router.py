"""``qdelay-sitl router``: a Zenoh router as a Python session in router mode (zenohd is not installable
from our registries). Routes between client sessions, e.g. plant and gateway on different hosts.

Listens on ``tcp/127.0.0.1:7447`` (the shipped zenoh/router.json5) unless ``--listen`` says otherwise:
reaching it from another host is an explicit choice (``--listen tcp/0.0.0.0:7447``), best made with
``--credentials`` (and ``--tls-*``): see README "Securing the link" and ``qdelay_sitl.zenoh_security``.
"""

from __future__ import annotations

import json
from pathlib import Path

from qdelay_sitl.rt_sched import add_rt_priority_argument

DEFAULT = "zenoh/router.json5"  # through the config layers (qdelay_sitl.config.paths)
_LOOPBACK = ("127.", "[::1]", "localhost")


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "router", help="run a Zenoh router (Python session in router mode)",
        description="Run a Zenoh router on 127.0.0.1:7447 (or --listen). With --credentials every session "
        "must log in with a user and password of FILE, and an access-control list generated from the "
        "vehicle list lets each vehicle's gateway put only that vehicle's command keys, each plant only its "
        "state keys, and observers only subscribe.",
    )
    p.add_argument("--config", type=Path, help="zenoh JSON5 (default: the shipped zenoh/router.json5)")
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="listen endpoint instead of the config's tcp/127.0.0.1:7447 (repeatable); e.g. "
                   "tcp/0.0.0.0:7447 to accept other hosts, tls/0.0.0.0:7447 with --tls-*")
    p.add_argument("--credentials", type=Path, metavar="FILE",
                   help="require user + password from every session: FILE has lines user:password with users "
                   "<vehicle>.plant, <vehicle>.gateway, <name>.observer (qdelay-sitl credentials writes one)")
    p.add_argument("--vehicle", action="append", metavar="ID",
                   help="the fleet the ACL is generated for (repeatable; default: every vehicle FILE names)")
    p.add_argument("--tls-ca", type=Path, metavar="PEM", help="CA certificate that signed every client's")
    p.add_argument("--tls-cert", type=Path, metavar="PEM", help="this router's certificate")
    p.add_argument("--tls-key", type=Path, metavar="PEM", help="this router's private key")
    add_rt_priority_argument(p)
    p.set_defaults(func=run)


def _listen_endpoints(cfg) -> list[str]:
    lst = json.loads(cfg.get_json("listen/endpoints"))
    if isinstance(lst, dict):
        lst = lst.get("router", [])
    return list(lst or [])


def _host(endpoint: str) -> str:
    return endpoint.split("/", 1)[-1].rsplit(":", 1)[0]


def run(args) -> int:
    import zenoh

    from qdelay_sitl.config.paths import config_file
    from qdelay_sitl.procutil import setup_logging, stop_event_on_signals
    from qdelay_sitl.rt_sched import request_realtime
    from qdelay_sitl.strict import ConfigError
    from qdelay_sitl.zenoh_security import TlsFiles, secure_router
    from qdelay_sitl.zenoh_session import close_quietly, load_config

    log = setup_logging("router")
    stop = stop_event_on_signals()
    try:
        cfg = load_config(args.config or config_file(DEFAULT), mode="router", listen=args.listen)
        tls_given = [x is not None for x in (args.tls_ca, args.tls_cert, args.tls_key)]
        if any(tls_given) and not all(tls_given):
            raise ConfigError(None, "--tls-ca/--tls-cert/--tls-key", "give all three or none")
        if args.vehicle and args.credentials is None:
            raise ConfigError(None, "--vehicle", "the ACL needs --credentials (who is who)")
        tls = TlsFiles(args.tls_ca, args.tls_cert, args.tls_key) if all(tls_given) else None
        security = secure_router(cfg, args.credentials, args.vehicle, tls)
        listen = _listen_endpoints(cfg)
        if tls is not None and not any(e.startswith("tls/") for e in listen):
            raise ConfigError(None, "--listen", f"--tls-* given but no tls/ endpoint among {listen}")
    except ConfigError as e:
        log.error("%s", e)
        return 2
    request_realtime(args.rt_priority, log)  # before the session: its routing threads inherit the policy
    try:
        s = zenoh.open(cfg)
    except Exception as e:  # e.g. the port is taken
        log.error("cannot start the router on %s: %s", listen, e)
        return 1
    try:
        exposed = [e for e in listen if not _host(e).startswith(_LOOPBACK)]
        log.info("router ready (zid %s) listening on %s (%s); %s", s.zid(), ", ".join(listen),
                 "reachable from other hosts" if exposed else "loopback only", security)
        if exposed and args.credentials is None:
            log.warning("listening beyond loopback (%s) with no authentication: anyone who reaches it can "
                        "command the vehicles; add --credentials", ", ".join(exposed))
        while not stop.wait(0.2):
            pass
    finally:
        close_quietly(s)
    log.info("router stopped")
    return 0
