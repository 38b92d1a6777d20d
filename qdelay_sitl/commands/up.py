"""``qdelay-sitl up``: start plant and gateway (and optionally a Zenoh router) with prefixed logs.

Without ``--config`` it brings up a ground-station session (SITL config ``gcs``): the ``sitl``
scenario in real time, the vehicle landed and disarmed at the origin, the gateway serving MAVLink
(``--identity px4`` by default, or ``ardupilot``) to ``udpout:127.0.0.1:14550`` (QGroundControl) and
``udpout:127.0.0.1:14540`` (MAVSDK), ground truth and .tlog in ``out/sitl/`` (``--out`` to move them).

``--vehicles N`` (issue 10; or a config with ``[[vehicle]]`` tables, ``qdelay_sitl.config.fleet``) with N > 1
brings up a fleet: a Python Zenoh router and ONE plant process simulating the N vehicles and ONE gateway
process serving them, both clients of the router; vehicle i is ``uav{i+1}``, MAVLink system id i + 1, sending
to the GCS port (``--gcs-port``, 14550) and to its API port ``--api-port-base`` + i (14540 + i) from its own
socket, its logs in ``<out>/uav{i+1}/``. N = 1 is the single vehicle as before.

``--split full`` (issue 22) flies the delay on the motor commands: the gateway sends rotor speeds across the
delayed link and the plant echoes the motor command's age; the scenario's ``delay_on`` becomes "all" and,
without ``--controller-config``, the controller is the full split's measured-delay one (``measured_full``, told
the plant's echo; ``qdelay_sitl.delay.site.SPLIT_CONTROLLER``, ``qdelay_sitl.config.sitl.split_overrides``).

``--secure`` (issue 13) runs plant and gateway as clients of a ``qdelay-sitl router --credentials`` with
passwords generated for this session into ``<out>/secrets/`` (0600), so only this vehicle's gateway can
command its plant; a fleet's one plant and one gateway process log in as ``fleet.plant`` /
``fleet.gateway``, with their role's rights on every vehicle of the fleet (``qdelay_sitl.zenoh_security``).
"""

from __future__ import annotations

import sys
from pathlib import Path

GCS_CONFIG = "gcs"  # sitl/gcs.toml through the config layers (qdelay_sitl.config.paths)


def add_parser(subparsers) -> None:
    from qdelay_sitl.cli_args import CONTROLLER_KINDS, number
    from qdelay_sitl.launcher import STOP_GRACE_S  # stdlib only: no cost to the parser
    from qdelay_sitl.limits import MAX_PAYLOAD_KG
    from qdelay_sitl.procutil import add_delay_arguments, add_fleet_port_arguments, add_split_argument
    from qdelay_sitl.rt_sched import add_rt_priority_argument

    p = subparsers.add_parser(
        "up", help="start plant and gateway processes (and a Zenoh router with --router)",
        description="Start qdelay-plant and qdelay-gateway with one SITL config, prefix their logs, stop all "
        f"children on Ctrl-C / SIGTERM (SIGKILL after {STOP_GRACE_S:g} s), exit non-zero if a child fails. "
        "Exits when the flight ends.",
    )
    p.add_argument("--config",
                   help="SITL config: a name (gcs, default, ...) or a TOML path (default gcs: a ground-station "
                   "session)")
    p.add_argument("--scenario", help="scenario name or TOML path (its [sitl] table, if any, applies)")
    p.add_argument("--mode", choices=("lockstep", "realtime"))
    add_split_argument(p)
    p.add_argument("--controller", choices=CONTROLLER_KINDS, help="controller kind (default: the scenario's)")
    p.add_argument("--controller-config", metavar="NAME|PATH",
                   help="controller parameter file: a name in configs/controllers/ or a TOML (default: the scenario's)")
    p.add_argument("--payload-kg", type=number(min=0.0, max=MAX_PAYLOAD_KG), metavar="KG",
                   help="payload the vehicle carries, unknown to the controller (m_hat stays nominal)")
    add_delay_arguments(p)
    p.add_argument("--identity", choices=("px4", "ardupilot", "off"),
                   help="MAVLink identity of the gateway (default: the config's; px4 for the sitl scenario)")
    p.add_argument("--mavlink-link", action="append", metavar="URL",
                   help="MAVLink link instead of the defaults (udpout:/udpin:/tcpin:HOST:PORT; repeatable)")
    p.add_argument("--out", type=Path, help="output directory: plant.npz (ground truth), gateway.npz, "
                   "mavlink.tlog (default: the config's paths)")
    p.add_argument("--router", action="store_true",
                   help="also run a Python Zenoh router; plant and gateway connect to it as clients")
    p.add_argument("--router-endpoint", default="tcp/127.0.0.1:7447", help="router listen endpoint")
    p.add_argument("--vehicles", type=int, metavar="N",
                   help="fleet of N vehicles (1..10) uav1..uavN: a router, one plant and one gateway process "
                   "(default: the config's [[vehicle]] tables, or 1)")
    add_fleet_port_arguments(p)
    add_rt_priority_argument(p)
    p.add_argument("--secure", action="store_true",
                   help="router with user + password login and the vehicles' ACL (implies --router); fresh "
                   "credentials for this session go to <out>/secrets/ (0600; --out, default out/sitl)")
    p.set_defaults(func=run)


def children(args) -> list:
    from qdelay_sitl.config.fleet import fleet_size
    from qdelay_sitl.config.paths import config_file
    from qdelay_sitl.config.sitl import resolve_sitl_config
    from qdelay_sitl.launcher import ChildSpec
    from qdelay_sitl.procutil import delay_argv

    py = sys.executable
    config = resolve_sitl_config(args.config if args.config is not None else GCS_CONFIG)
    common: list[str] = ["--config", str(config.resolve())]
    n = fleet_size(config, getattr(args, "vehicles", None))
    fleet: dict = {"plant": [], "gateway": []}
    if n > 1:
        fleet["plant"] = ["--vehicles", str(n)]
        fleet["gateway"] = ["--vehicles", str(n), "--gcs-port", str(args.gcs_port),
                            "--api-port-base", str(args.api_port_base)]
    if args.scenario is not None:
        scen = args.scenario
        common += ["--scenario", str(Path(scen).resolve()) if scen.endswith(".toml") else scen]
    if args.controller is not None:
        common += ["--controller", args.controller]
    if getattr(args, "controller_config", None) is not None:
        cc = args.controller_config
        common += ["--controller-config", str(Path(cc).resolve()) if cc.endswith(".toml") else cc]
    if getattr(args, "payload_kg", None) is not None:
        common += ["--payload-kg", repr(float(args.payload_kg))]
    common += delay_argv(args)
    if getattr(args, "mode", None):
        common += ["--mode", args.mode]
    if getattr(args, "split", None):
        common += ["--split", args.split]
    if getattr(args, "out", None) is not None:
        common += ["--out", str(Path(args.out).resolve())]
    rt = [] if getattr(args, "rt_priority", None) is None else ["--rt-priority", str(args.rt_priority)]
    mav: list[str] = []
    if getattr(args, "identity", None):
        mav += ["--mavlink", args.identity]
    for url in getattr(args, "mavlink_link", None) or []:
        mav += ["--mavlink-link", url]
    specs = []
    net: list[str] = []
    login = {"plant": [], "gateway": []}
    if args.router or getattr(args, "secure", False) or n > 1:
        router = [py, "-m", "qdelay_sitl.cli", "router", "--listen", args.router_endpoint, *rt]
        if getattr(args, "secure", False):
            router += secure_session(args, config, login, n)
        specs.append(ChildSpec("router", router))
        client = str(config_file("zenoh/client.json5"))
        net = ["--zenoh", client, "--connect", args.router_endpoint, "--listen", "none"]
    specs.append(ChildSpec("gateway", [py, "-m", "gateway.process", *common, *rt, *mav, *net, *login["gateway"],
                                       *fleet["gateway"]]))
    specs.append(ChildSpec("plant", [py, "-m", "plant.process", *common, *rt, *net, *login["plant"], *fleet["plant"]],
                           primary=True))
    return specs


def check_configs(specs) -> None:
    """Load the plant's and the gateway's SITL config from their own command lines, as each will at start,
    so a config that cannot be found or does not load is one clear error of ``up`` (exit 2) instead of
    two failing children.

    Raises:
        ConfigError: naming the file and the key.
    """
    import argparse

    from qdelay_sitl.config.sitl import cli_overrides
    from qdelay_sitl.console.settings import check_no_conflict, load_fleet
    from qdelay_sitl.procutil import add_fleet_port_arguments, add_process_arguments
    from qdelay_sitl.strict import ConfigError

    parser = argparse.ArgumentParser(add_help=False)
    add_process_arguments(parser)
    parser.add_argument("--out", type=Path)
    parser.add_argument("--mavlink")
    parser.add_argument("--mavlink-link", action="append")
    add_fleet_port_arguments(parser)
    for spec in specs:
        if spec.name in ("plant", "gateway"):
            a, _ = parser.parse_known_args(spec.argv[3:])  # after [python, -m, module]
            fleet = load_fleet(a.config, a.vehicles, scenario=a.scenario, controller=a.controller,
                               extra=cli_overrides(a, spec.name), mode=a.mode, split=a.split, gcs_port=a.gcs_port,
                               api_port_base=a.api_port_base)
            if len(fleet) > 1 and fleet[0][0].mode != "realtime":
                raise ConfigError(fleet[0][0].source, "mode", "a fleet flies in realtime only (--mode realtime)")
            for cfg, _ in fleet:
                check_no_conflict(cfg)


def secure_session(args, config: Path, login: dict, n: int = 1) -> list[str]:
    """Generate this session's credentials into ``<out>/secrets`` (0600) for the config's vehicle (a fleet of
    ``n`` > 1: for ``fleet.plant`` / ``fleet.gateway``, the one plant and one gateway process serving all,
    each with the rights of every vehicle's role and nothing else); fill ``login`` with each process's
    ``--username/--password-file`` and return the router's arguments."""
    from qdelay_sitl.config.fleet import load_fleet
    from qdelay_sitl.strict import ConfigError
    from qdelay_sitl.zenoh_security import FLEET, generate_credentials

    vehicles = [cfg.vehicle_id for cfg, _ in load_fleet(config, n, scenario=args.scenario)]
    prefix = FLEET if n > 1 else vehicles[0]
    out = Path(args.out) if getattr(args, "out", None) is not None else Path("out/sitl")
    try:
        creds = generate_credentials(out.resolve() / "secrets", [] if n > 1 else vehicles, observers=["operator"],
                                     fleet=n > 1)
    except ValueError as e:  # e.g. the config's vehicle id is the reserved "fleet"
        raise ConfigError(config, "vehicle_id", str(e)) from None
    for role in login:
        user = f"{prefix}.{role}"
        login[role] = ["--username", user, "--password-file", str(creds.password_file(user))]
    print(f"[up] session credentials in {creds.dictionary.parent} (0600): router dictionary 'credentials', "
          f"'<user>.password' per user ({prefix}.plant, {prefix}.gateway, operator.observer for your own read-only "
          "tools)", flush=True)
    return ["--credentials", str(creds.dictionary), *(a for v in vehicles for a in ("--vehicle", v))]


def run(args) -> int:
    from qdelay_sitl.launcher import Launcher
    from qdelay_sitl.output import check_out_dir
    from qdelay_sitl.procutil import stop_event_on_signals
    from qdelay_sitl.strict import ConfigError

    try:
        if getattr(args, "out", None) is not None or getattr(args, "secure", False):
            out = args.out if getattr(args, "out", None) is not None else Path("out/sitl")
            check_out_dir(out, "--out", dirs=("secrets",) if getattr(args, "secure", False) else ())
        specs = children(args)
        check_configs(specs)  # nothing starts with a config that cannot be found or does not load
    except ConfigError as e:
        print(f"qdelay-sitl up: {e}", file=sys.stderr)
        return 2
    stop = stop_event_on_signals()
    return Launcher(specs).run(stop)
