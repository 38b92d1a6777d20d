"""SITL configs of the plant and gateway processes (issue 3), strict like every config here.

A SITL config is a TOML file (``configs/sitl/*.toml``)::

    scenario = "table1/0"            # name or TOML path (relative to this file) of what to fly
    controller = "adaptive"          # optional: override the scenario's controller kind
    vehicle_id = "uav1"              # key chunk of qdelay/<vehicle>/...
    mode = "lockstep"                # "lockstep" | "realtime"
    split = "full"                   # "full" | "outer"; default from the scenario's delay_on
    lockstep_cpu = "auto"            # lockstep: plant and gateway on one CPU ("auto" | CPU number | "off";
                                     # see qdelay_sitl.affinity)
    lockstep_link = "zenoh"          # lockstep: the per-step samples over "zenoh", or "local": a Unix socket
                                     # when both processes are on one machine (qdelay_sitl.local_link)
    [overrides]                      # merged over the scenario file (same keys), e.g.
    duration_s = 10.0
    sim = { control_dt_s = 0.004 }
    [plant]
    zenoh = "../zenoh/peer-plant.json5"   # relative to this file
    listen = ["tcp/127.0.0.1:7451"]       # optional endpoint overrides
    connect = ["tcp/127.0.0.1:7452"]
    watchdog_s = 0.25                # command watchdog on arrival time, wall clock [s]: silence since the first
                                     # unanswered state, the plant's own send gaps not counted
    failsafe = "cut"                 # "cut": rotors to minimum speed | "hover": true hover speed
    resend_s = 0.05                  # lockstep: re-send the state if no command came for this long [s]
    link_rate_hz = 10.0              # link statistics publication rate (wall clock) [Hz]
    delay_path = "command"           # "command" (eq 2) | "state" | "both"
    state_delay = { kind = "constant", delay_s = 0.0 }   # profile of the state path
                                     # (or the scenario's delay_state_share: that share of [delay] on the
                                     # state path, as the in-process runner flies it; not both)
    log = "plant.npz"                # optional: write the flight log here at exit
    exit_when_done = true            # exit 0 after duration_s of sim time
    username = "uav1.plant"          # optional: log in to a router started with --credentials (issue 13)
    password_file = "uav1.plant.password"   # its password (relative to this file); never inline
    tls_ca = "ca.pem"                # optional TLS (relative to this file): the CA of the router's certificate,
    tls_certificate = "uav1.plant.pem"      # and, for mutual TLS, this process's certificate + key
    tls_private_key = "uav1.plant.key"
    [gateway]
    zenoh = "../zenoh/peer-gateway.json5"
    listen = [...]; connect = [...]; log = "gateway.npz"
    username = "uav1.gateway"; password_file = ...; tls_* = ...   # as [plant]
    mavlink = "off"                  # "px4" | "ardupilot" | "off": serve MAVLink to ground stations
                                     # (issue 4); needs mode = "realtime" (a GCS flies on the wall clock)
    mavlink_config = "../mavlink/px4.toml"   # optional (relative to this file); default
                                     # configs/mavlink/<identity>.toml; its identity is overridden by mavlink
    mavlink_links = ["udpout:127.0.0.1:14550", "udpout:127.0.0.1:14540"]   # optional endpoint overrides
    mavlink_tlog = "mavlink.tlog"    # optional (relative to the working directory); default: mavlink.tlog
                                     # beside [plant] log (the ground truth); none when neither is set

``mavlink`` is "off" unless set: paper-trajectory flights (lockstep or realtime) take their reference
from the scenario. The ``sitl`` scenario (``configs/scenarios/sitl.toml``) turns it on (px4) and
realtime mode in its ``[sitl]`` table, so ``qdelay-sitl up`` serves a ground station by default.

The scenario's own ``[sitl]`` table (if any) is the base and this file is merged over it, so a scenario
can carry its process settings. Every key is checked; an unknown key is a ``ConfigError``.

Who reads what: this loader checks the top level and ``[gateway] mavlink`` (``cfg.mavlink``: the duration
check, the plant's divergence stop and the gateway depend on it) and keeps the ``[plant]`` / ``[gateway]``
tables raw (``cfg.tables``); each process reads its own into ``cfg.plant`` / ``cfg.gateway``
(``plant/settings.py``, ``gateway/settings.py``, every key checked there), and ``qdelay_sitl.console.settings``
reads both for the tools that start them (``up``, ``fly``, the testing kit).

A SITL config is addressed by name (``gcs`` is ``sitl/gcs.toml``) or by a ``.toml`` path; names and the
relative paths of a file inside a config layer (``zenoh``, ``mavlink_config``, ``scenario``) are looked up
through ``$QDELAY_SITL_CONFIG_DIR``, ``./configs`` and the shipped configs (``qdelay_sitl.config.paths``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from qdelay_sitl.config import paths as config_paths
from qdelay_sitl.control.params import KINDS as CONTROLLER_KINDS
from qdelay_sitl.delay.site import DELAY_ON_FOR_SPLIT, SPLIT_CONTROLLER, SPLIT_FOR_DELAY_ON
from qdelay_sitl.limits import MAX_PAYLOAD_KG
from qdelay_sitl.local_link import LINKS
from qdelay_sitl.strict import ConfigError, Section, load_toml
from qdelay_sitl.wire.keys import check_vehicle

DEFAULT_CONFIG = "default"  # sitl/default.toml through the config layers (qdelay_sitl.config.paths)


MAVLINK_IDENTITIES = ("px4", "ardupilot", "off")


@dataclass(frozen=True)
class SitlConfig:
    source: Path
    scenario: str
    controller: str | None
    vehicle_id: str
    mode: str
    split: str
    overrides: dict
    tables: dict  # the raw (merged) [plant] and [gateway] tables: read by plant/settings.py, gateway/settings.py
    mavlink: str = "off"  # [gateway] mavlink: "px4" | "ardupilot" | "off" (the whole flight depends on it)
    mavlink_sysid: int | None = None  # a fleet's vehicle i: i + 1 (qdelay_sitl.config.fleet); None: the file's
    lockstep_cpu: str | int = "auto"
    lockstep_link: str = "zenoh"  # "zenoh" | "local" (qdelay_sitl.local_link)
    scenario_obj: object = field(default=None, compare=False, repr=False)
    plant: Any = None  # plant.settings.PlantSettings once the plant (or a tool) read its table
    gateway: Any = None  # gateway.settings.GatewaySettings, likewise

    @property
    def base(self) -> Path:
        """The directory the config's relative references (``zenoh``, ``password_file``, ...) start from."""
        return self.source.resolve().parent


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():  # a delay profile of another kind shares no keys: replaced whole
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) and k != "delay" else v
    return out


def resolve_sitl_config(name_or_path: str | Path | None) -> Path:
    """A SITL config by name (``gcs`` -> ``sitl/gcs.toml`` through the config layers) or ``.toml`` path;
    None is ``default``.

    Raises:
        ConfigError: no such file or name.
    """
    return config_paths.resolve("sitl", DEFAULT_CONFIG if name_or_path is None else name_or_path,
                                what="SITL config")


def _top_level(sec: Section, delay_on: str) -> tuple[str, str, str, str | int]:
    """``vehicle_id``, ``mode``, ``split`` (must agree with the scenario's ``delay_on``) and ``lockstep_cpu``."""
    vehicle_id = sec.string("vehicle_id", "uav1")
    try:
        check_vehicle(vehicle_id)
    except ValueError as e:
        raise sec.error("vehicle_id", str(e)) from None
    run_mode = sec.string("mode", "lockstep", choices=("lockstep", "realtime"))
    derived = SPLIT_FOR_DELAY_ON[delay_on]
    split = sec.string("split", derived, choices=tuple(DELAY_ON_FOR_SPLIT))
    if split != derived:
        raise sec.error(
            "split",
            f"split = {split!r} contradicts the scenario's delay_on = {delay_on!r} "
            f"(delay_on 'all' flies split 'full', 'position' flies 'outer')",
        )
    lockstep_cpu = sec.raw("lockstep_cpu", "auto")
    if not (lockstep_cpu in ("auto", "off") or (type(lockstep_cpu) is int and lockstep_cpu >= 0)):
        raise sec.error("lockstep_cpu", f'expected "auto", "off" or a CPU number >= 0, got {lockstep_cpu!r}')
    return vehicle_id, run_mode, split, lockstep_cpu


def _mavlink(g: Section, run_mode: str) -> str:
    """``[gateway] mavlink``, the ground-station identity: needs ``run_mode`` = realtime."""
    mav = g.string("mavlink", "off", choices=MAVLINK_IDENTITIES)
    if mav != "off" and run_mode != "realtime":
        raise g.error("mavlink", f"mavlink = {mav!r} needs mode = \"realtime\" (a ground station flies on "
                                 f"the wall clock; lockstep flies the scenario's trajectory), got mode = "
                                 f"{run_mode!r}; set mavlink = \"off\" or mode = \"realtime\"")
    return mav


def load_sitl_config(
    path: str | Path | None = None,
    *,
    scenario: str | None = None,
    controller: str | None = None,
    mode: str | None = None,
    extra: dict | None = None,
    split: str | None = None,
):
    """Load a SITL config and its scenario. Returns ``(SitlConfig, Scenario)``.

    ``scenario`` / ``controller`` / ``mode`` override the file (command line); ``extra`` is merged over
    the file's tables (used by ``fly`` and tests to set ports and log paths). ``split`` (``--split``) sets
    where the delay acts, overriding the scenario's ``delay_on`` (``split_overrides``).

    Raises:
        ConfigError: naming the file and the key.
    """
    from qdelay_sitl.config.scenarios import load_scenario

    src = resolve_sitl_config(path)
    data = load_toml(src)
    if extra:
        data = _merge(data, extra)
    base = src.resolve().parent
    data.update({k: v for k, v in (("scenario", scenario), ("controller", controller), ("mode", mode))
                 if v is not None})
    top = Section(data, src)
    scen_name = top.string("scenario")
    if scen_name.endswith(".toml") and not Path(scen_name).is_absolute() and not Path(scen_name).exists():
        scen_name = str(config_paths.resolve_relative(base, scen_name))
    ctrl_kind = top.string("controller", None, choices=CONTROLLER_KINDS) if top.has("controller") else None
    overrides = top.raw("overrides", {})
    if not isinstance(overrides, dict):
        raise top.error("overrides", "expected a table")
    scen = load_scenario(scen_name, controller_kind=ctrl_kind, overrides=overrides or None)
    # the scenario's [sitl] table is the base; this file wins
    merged = _merge(scen.sitl or {}, {k: v for k, v in data.items()})
    if split is not None:  # --split: where the delay acts (split_overrides), the scenario reloaded with it
        overrides, scen = _with_split(split, merged, overrides, scen, src,
                                      lambda ov: load_scenario(scen_name, controller_kind=ctrl_kind, overrides=ov))
    sec = Section(merged, src)
    for key in ("scenario", "controller", "overrides", "vehicle", "fleet_spacing_m"):  # read above, or a
        sec.raw(key, None)  # fleet's [[vehicle]] tables and spacing (checked by qdelay_sitl.config.fleet)
    vehicle_id, run_mode, split, lockstep_cpu = _top_level(sec, scen.delay_on)
    lockstep_link = sec.string("lockstep_link", "zenoh", choices=LINKS)
    tables = {role: sec.table(role).data for role in ("plant", "gateway")}  # read by each process (module doc)
    mav = _mavlink(Section(tables["gateway"], src, "gateway"), run_mode)
    sec.done()
    if math.isinf(scen.duration_s) and mav == "off":  # mavlink on implies realtime
        raise ConfigError(scen.source, "duration_s", 'inf (no end) is for ground-station sessions (mode = '
                          '"realtime", [gateway] mavlink = "px4" | "ardupilot"); a scripted flight needs a duration')
    if scen.delay_state_share != 0.0 and tables["plant"].get("delay_path", "command") != "command":
        raise ConfigError(scen.source, "delay_state_share", "and [plant] delay_path = "
                          f"{tables['plant']['delay_path']!r} both put a delay on the state path: say it once "
                          "(delay_state_share splits [delay] between the two paths, as the in-process runner does)")
    return SitlConfig(source=src, scenario=scen_name, controller=ctrl_kind, vehicle_id=vehicle_id, mode=run_mode,
                      split=split, overrides=overrides, tables=tables, mavlink=mav, lockstep_cpu=lockstep_cpu,
                      lockstep_link=lockstep_link, scenario_obj=scen), scen


def _with_split(split: str, merged: dict, overrides: dict, scen, src: Path, reload) -> tuple[dict, object]:
    """``(overrides, scenario)`` flying ``split`` (``split_overrides``); ``merged["split"]`` set to it."""
    more = split_overrides(split, merged, overrides, scen.delay_on, src)
    merged["split"] = split
    if not more:
        return overrides, scen
    overrides = {**overrides, **more}
    return overrides, reload(overrides)


def split_overrides(split: str, data: dict, overrides: dict, delay_on: str, src: Path) -> dict:
    """The scenario overrides that fly ``split`` asked for on the command line: ``delay_on`` of that split
    (``qdelay_sitl.delay.site``; "full" delays the motor commands, eq (2) as written) and, when nothing names
    a controller (no ``[overrides] controller``, no ``--controller-config``) and the scenario's placement
    differs, ``SPLIT_CONTROLLER[split]``. ``data`` is the SITL config (over its scenario's ``[sitl]`` table).

    Raises:
        ConfigError: an unknown split, or a SITL config that pins the other placement (its ``split`` or its
            ``[overrides] delay_on``).
    """
    if split not in DELAY_ON_FOR_SPLIT:
        raise ConfigError("--split", None, f"expected one of {tuple(DELAY_ON_FOR_SPLIT)}, got {split!r}")
    want = DELAY_ON_FOR_SPLIT[split]
    pinned = data.get("split")
    if pinned is not None and pinned != split:
        raise ConfigError(src, "split", f"split = {pinned!r} contradicts --split {split} (command line); drop "
                                        "one of them")
    told = overrides.get("delay_on")
    if told is not None and told != want:
        raise ConfigError(src, "overrides.delay_on",
                          f"delay_on = {told!r} flies split {SPLIT_FOR_DELAY_ON.get(told, '?')!r}, which "
                          f"contradicts --split {split} (command line: delay_on = {want!r}); drop one of them")
    if delay_on == want:
        return {}
    out: dict = {"delay_on": want}
    if "controller" not in overrides:
        out["controller"] = str(config_paths.resolve("controllers", SPLIT_CONTROLLER[split],
                                                     what="controller config").resolve())
    return out


def cli_overrides(args, role: str) -> dict | None:
    """``--zenoh`` (a shipped name such as ``client``, or a ``.json5`` path), ``--listen/--connect/--username/
    --password-file/--out`` (and the gateway's
    ``--mavlink/--mavlink-link``) of a process's command line as an ``extra`` table for ``role``.
    ``--listen none`` clears the listen endpoints (a client through a router needs none); ``--out DIR``
    puts the role's log in DIR (``plant.npz`` / ``gateway.npz``, and the gateway's ``mavlink.tlog`` beside them)."""
    t: dict = {}
    if getattr(args, "zenoh", None) is not None:
        zc = config_paths.resolve("zenoh", args.zenoh, what="zenoh config", suffix=".json5")
        t["zenoh"] = str(zc.resolve())
    if getattr(args, "listen", None):
        t["listen"] = [] if args.listen == ["none"] else list(args.listen)
    if getattr(args, "connect", None):
        t["connect"] = list(args.connect)
    if getattr(args, "username", None) is not None:
        t["username"] = args.username
    if getattr(args, "password_file", None) is not None:
        t["password_file"] = str(Path(args.password_file).resolve())
    out = getattr(args, "out", None)
    if out is not None:  # one output directory: ground truth, controller log and .tlog side by side
        out = Path(out).resolve()
        t["log"] = str(out / f"{role}.npz")
        if role == "gateway":
            t["mavlink_tlog"] = str(out / "mavlink.tlog")
    if role == "gateway" and getattr(args, "mavlink", None) is not None:
        t["mavlink"] = args.mavlink
    if role == "gateway" and getattr(args, "mavlink_link", None):
        t["mavlink_links"] = list(args.mavlink_link)
    out_tables: dict = {role: t} if t else {}
    scen = scenario_cli_overrides(args)
    if scen:
        out_tables["overrides"] = scen
    return out_tables or None


def scenario_cli_overrides(args) -> dict:
    """``--controller-config NAME|PATH`` and ``--payload-kg KG`` as scenario overrides (the ``overrides``
    table of a SITL config). Plant and gateway both apply them: the payload changes the plant's mass and
    the controller file both sides' gains.

    Raises:
        ConfigError: unknown controller name or missing file; a negative or non-finite payload.
    """
    import math

    from qdelay_sitl.config.scenarios import resolve_controller_config

    ov: dict = {}
    name = getattr(args, "controller_config", None)
    if name is not None:
        ov["controller"] = str(resolve_controller_config(name))
    payload = getattr(args, "payload_kg", None)
    if payload is not None:
        if not (math.isfinite(payload) and 0.0 <= payload <= MAX_PAYLOAD_KG):
            raise ConfigError("--payload-kg", None,
                              f"must be a finite number in [0, {MAX_PAYLOAD_KG:g}] kg, got {payload!r}")
        ov["payload_kg"] = float(payload)
    delay = cli_delay_table(getattr(args, "delay", None), getattr(args, "jitter", None), getattr(args, "loss", None))
    if delay is not None:
        ov["delay"] = delay
    return ov


def cli_delay_table(spec: str | None, jitter_s: float | None, loss: float | None) -> dict | None:
    """``--delay 0.4|variable|trace.csv [--jitter SD_S] [--loss P]`` as a scenario ``[delay]`` table: a
    constant delay [s], the paper's variable profile (0-0.8 s) or a CSV trace ``t,h`` (path from the current
    directory), with gaussian jitter of standard deviation SD_S [s] and independent loss of probability P.

    Raises:
        ConfigError: an unreadable spec, or --jitter / --loss without --delay (the table replaces the
        scenario's whole profile, so it needs its base).
    """
    import math

    if spec is None:
        if jitter_s is not None or loss is not None:
            raise ConfigError("--jitter/--loss", None, "need --delay (0.4, variable or a trace .csv) as their base")
        return None
    if spec == "variable":
        table: dict = {"kind": "paper_variable"}
    elif spec.endswith(".csv"):
        table = {"kind": "trace", "path": str(Path(spec).resolve())}
    else:
        try:
            h = float(spec)
        except ValueError:
            raise ConfigError("--delay", None, f"expected seconds, 'variable' or a .csv trace, got {spec!r}") from None
        if not (math.isfinite(h) and h >= 0.0):
            raise ConfigError("--delay", None, f"must be a finite number of seconds >= 0, got {spec!r}")
        table = {"kind": "constant", "delay_s": h}
    if jitter_s is not None:
        table["jitter"] = {"kind": "gaussian", "sigma_s": float(jitter_s)}
    if loss is not None:
        table["loss"] = {"probability": float(loss)}
    return table
