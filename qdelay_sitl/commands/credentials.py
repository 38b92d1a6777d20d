"""``qdelay-sitl credentials``: fresh passwords (and optionally a test CA) for a secured router and its
clients (issue 13; see ``qdelay_sitl.zenoh_security``)."""

from __future__ import annotations

from pathlib import Path


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "credentials", help="generate passwords (and a test CA) for a secured Zenoh router",
        description="Write, readable by you only (0600), DIR/credentials (the router's --credentials) and "
        "DIR/<user>.password for <vehicle>.plant and <vehicle>.gateway of every --vehicle and <name>.observer "
        "of every --observer; with --tls also a throw-away CA and one certificate per user (+ router).",
    )
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="directory to write (created 0700; an existing one keeps its mode)")
    p.add_argument("--vehicle", action="append", required=True, metavar="ID", help="a vehicle id (repeatable)")
    p.add_argument("--observer", action="append", metavar="NAME",
                   help="a read-only observer <NAME>.observer (repeatable; default: operator)")
    p.add_argument("--tls", action="store_true", help="also a test CA (needs the cryptography package)")
    p.add_argument("--host", action="append", default=[], metavar="NAME_OR_IP",
                   help="with --tls: a name or address the router is reached at, besides localhost/127.0.0.1")
    p.add_argument("--zenohd-config", action="store_true",
                   help="also DIR/zenohd.json5: a zenohd router config with this login and ACL (docker compose)")
    p.add_argument("--secrets-at", metavar="PATH",
                   help="with --zenohd-config: where the router sees DIR (default: DIR itself; "
                   "/opt/qdelay-sitl/secrets for docker/docker-compose.secure.yml)")
    p.set_defaults(func=run)


def run(args) -> int:
    from qdelay_sitl.output import check_out_dir
    from qdelay_sitl.procutil import setup_logging
    from qdelay_sitl.strict import ConfigError
    from qdelay_sitl.zenoh_security import generate_credentials

    log = setup_logging("credentials")
    names = ["credentials", "zenohd.json5", "ca.pem", "ca.key"]
    try:
        check_out_dir(args.out, "--out", files=names)
        creds = generate_credentials(args.out, args.vehicle, args.observer or ["operator"])
    except (ConfigError, ValueError) as e:  # ConfigError is a ValueError: one line, exit 2
        log.error("%s", e)
        return 2
    users = sorted(creds.password_files)
    log.info("wrote %s and %d password files (%s)", creds.dictionary, len(users), ", ".join(users))
    if args.zenohd_config:
        from qdelay_sitl.zenoh_security import router_json5

        at = args.secrets_at or str(Path(args.out).resolve())
        out = Path(args.out) / "zenohd.json5"
        out.write_text(router_json5(f"{at.rstrip('/')}/credentials", users, args.vehicle), encoding="utf-8")
        log.info("wrote %s (zenohd -c; dictionary at %s/credentials)", out, at.rstrip("/"))
    if args.tls:
        from qdelay_sitl.tls_ca import make_test_ca

        ca = make_test_ca(args.out, ["router", *users], hosts=args.host)
        log.info("wrote test CA %s and <name>.pem/<name>.key for router, %s", ca.ca, ", ".join(users))
    return 0
