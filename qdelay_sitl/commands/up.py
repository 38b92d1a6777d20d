"""``qdelay-sitl up``: start plant and gateway (and optionally a Zenoh router) with prefixed logs.

Without ``--config`` it brings up a ground-station session (``configs/sitl/gcs.toml``): the ``sitl``
scenario in real time, the vehicle landed and disarmed at the origin, the gateway serving MAVLink
(``--identity px4`` by default, or ``ardupilot``) to ``udpout:127.0.0.1:14550`` (QGroundControl) and
``udpout:127.0.0.1:14540`` (MAVSDK), ground truth and .tlog in ``out/sitl/`` (``--out`` to move them).
"""

from __future__ import annotations

import sys
from pathlib import Path

from qdelay_sitl.sitl_config import REPO_ROOT

GCS_CONFIG = REPO_ROOT / "configs" / "sitl" / "gcs.toml"


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "up", help="start plant and gateway processes (and a Zenoh router with --router)",
        description="Start qdelay-plant and qdelay-gateway with one SITL config, prefix their logs, stop all "
        "children within 2 s on Ctrl-C / SIGTERM, exit non-zero if a child fails. Exits when the flight ends.",
    )
    p.add_argument("--config", type=Path,
                   help="SITL config TOML (default configs/sitl/gcs.toml: a ground-station session)")
    p.add_argument("--scenario", help="scenario name or TOML path (its [sitl] table, if any, applies)")
    p.add_argument("--mode", choices=("lockstep", "realtime"))
    p.add_argument("--controller", help="controller kind (adaptive|nominal|lee)")
    p.add_argument("--controller-config", metavar="NAME|PATH",
                   help="controller parameter file: a name in configs/controllers/ or a TOML (default: the scenario's)")
    p.add_argument("--payload-kg", type=float, metavar="KG",
                   help="payload the vehicle carries, unknown to the controller (m_hat stays nominal)")
    p.add_argument("--identity", choices=("px4", "ardupilot", "off"),
                   help="MAVLink identity of the gateway (default: the config's; px4 for the sitl scenario)")
    p.add_argument("--mavlink-link", action="append", metavar="URL",
                   help="MAVLink link instead of the defaults (udpout:/udpin:/tcpin:HOST:PORT; repeatable)")
    p.add_argument("--out", type=Path, help="output directory: plant.npz (ground truth), gateway.npz, "
                   "mavlink.tlog (default: the config's paths)")
    p.add_argument("--router", action="store_true",
                   help="also run a Python Zenoh router; plant and gateway connect to it as clients")
    p.add_argument("--router-endpoint", default="tcp/127.0.0.1:7447", help="router listen endpoint")
    p.set_defaults(func=run)


def children(args) -> list:
    from qdelay_sitl.launcher import ChildSpec
    from qdelay_sitl.sitl_config import REPO_ROOT

    py = sys.executable
    config = Path(args.config) if args.config is not None else GCS_CONFIG
    common: list[str] = ["--config", str(config.resolve())]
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
    if getattr(args, "mode", None):
        common += ["--mode", args.mode]
    if getattr(args, "out", None) is not None:
        common += ["--out", str(Path(args.out).resolve())]
    mav: list[str] = []
    if getattr(args, "identity", None):
        mav += ["--mavlink", args.identity]
    for url in getattr(args, "mavlink_link", None) or []:
        mav += ["--mavlink-link", url]
    specs = []
    net: list[str] = []
    if args.router:
        specs.append(ChildSpec("router", [py, "-m", "qdelay_sitl.cli", "router", "--listen", args.router_endpoint]))
        client = str(REPO_ROOT / "configs" / "zenoh" / "client.json5")
        net = ["--zenoh", client, "--connect", args.router_endpoint, "--listen", "none"]
    specs.append(ChildSpec("gateway", [py, "-m", "gateway.process", *common, *mav, *net]))
    specs.append(ChildSpec("plant", [py, "-m", "plant.process", *common, *net], primary=True))
    return specs


def run(args) -> int:
    from qdelay_sitl.launcher import Launcher
    from qdelay_sitl.procutil import stop_event_on_signals

    stop = stop_event_on_signals()
    return Launcher(children(args)).run(stop)
