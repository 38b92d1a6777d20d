"""``qdelay-sitl relay``: delay any Zenoh key expression between two sessions (see ``qdelay_sitl.relay``)."""

from __future__ import annotations

from pathlib import Path


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "relay",
        help="delay a Zenoh key expression between two sessions",
        description="Re-publish every sample of KEYEXPR received on the input session on the output session "
        "after an injected delay (wall time). Runs until Ctrl-C / SIGTERM.",
    )
    p.add_argument("--key", required=True, help="key expression, e.g. 'qdelay/uav1/motors'")
    p.add_argument("--in-config", type=Path, help="zenoh JSON5 of the input session")
    p.add_argument("--out-config", type=Path, help="zenoh JSON5 of the output session")
    for side in ("in", "out"):
        p.add_argument(f"--{side}-mode", choices=("peer", "client", "router"))
        p.add_argument(f"--{side}-listen", action="append", metavar="ENDPOINT")
        p.add_argument(f"--{side}-connect", action="append", metavar="ENDPOINT")
        p.add_argument(f"--{side}-username", metavar="USER",
                       help=f"log the {side}put session in to a secured router (e.g. relay.observer: subscribe only)")
        p.add_argument(f"--{side}-password-file", type=Path, metavar="FILE", help="that user's password file")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--delay-s", type=float, help="constant injected delay [s]")
    g.add_argument("--profile", type=Path, help="TOML file with a delay profile table (delay/from_config.py)")
    p.add_argument("--profile-key", default="delay", help="table of --profile holding it (default: delay)")
    p.add_argument("--from-prefix", help="remap keys starting with this prefix ...")
    p.add_argument("--to-prefix", help="... to this prefix on the output session")
    p.set_defaults(func=run)


def load_profile(args):
    from qdelay_sitl.delay.from_config import profile_from_config
    from qdelay_sitl.delay.profile import DelayProfile
    from qdelay_sitl.strict import ConfigError, load_toml

    if args.delay_s is not None:
        if not (args.delay_s >= 0.0):
            raise ConfigError(None, "--delay-s", f"must be >= 0, got {args.delay_s}")
        return DelayProfile.constant(args.delay_s)
    data = load_toml(args.profile)
    table = data
    for part in args.profile_key.split("."):
        if not isinstance(table, dict) or part not in table:
            raise ConfigError(args.profile, args.profile_key, "missing delay profile table")
        table = table[part]
    return profile_from_config(table, args.profile.parent, source=args.profile, key=args.profile_key)


def _auth(args, side: str):
    from qdelay_sitl.strict import ConfigError
    from qdelay_sitl.zenoh_security import ClientAuth

    user, pw = getattr(args, f"{side}_username"), getattr(args, f"{side}_password_file")
    if (user is None) != (pw is None):
        raise ConfigError(None, f"--{side}-username/--{side}-password-file", "give both or neither")
    return ClientAuth(user, pw) if user is not None else None


def run(args) -> int:
    from qdelay_sitl.procutil import setup_logging, stop_event_on_signals
    from qdelay_sitl.relay import DelayRelay
    from qdelay_sitl.strict import ConfigError
    from qdelay_sitl.zenoh_session import close_quietly, open_session

    log = setup_logging("relay")
    stop = stop_event_on_signals()
    try:
        profile = load_profile(args)
        if (args.from_prefix is None) != (args.to_prefix is None):
            raise ConfigError(None, "--from-prefix/--to-prefix", "give both or neither")
        in_auth, out_auth = _auth(args, "in"), _auth(args, "out")
    except ConfigError as e:
        log.error("%s", e)
        return 2
    inp = out = relay = None
    try:
        inp = open_session(args.in_config, mode=args.in_mode, listen=args.in_listen, connect=args.in_connect,
                           auth=in_auth)
        out = open_session(args.out_config, mode=args.out_mode, listen=args.out_listen,
                           connect=args.out_connect, auth=out_auth)
        relay = DelayRelay(inp, out, args.key, profile, args.from_prefix, args.to_prefix)
        log.info("relay ready")
        while not stop.wait(0.2):
            pass
    except ConfigError as e:
        log.error("%s", e)
        return 2
    finally:
        if relay is not None:
            relay.close()
            s = relay.stats
            log.info("relay stats: received=%d forwarded=%d lost=%d duplicated=%d late_max=%.3f ms",
                     s.received, s.forwarded, s.lost, s.duplicated, 1e3 * s.late_max_s)
        close_quietly(inp)
        close_quietly(out)
    return 0
