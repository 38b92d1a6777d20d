"""A fleet: N vehicles from one SITL config (issue 10), resolved into one ``(SitlConfig, Scenario)`` per vehicle.

A SITL config (``qdelay_sitl.config.sitl``) may hold ``[[vehicle]]`` tables, one per vehicle in order, each
key optional and overriding the base for that vehicle only::

    fleet_spacing_m = 3.0              # grid spacing of the start positions not given [m] (default 3.0)
    [[vehicle]]                        # vehicle 0 (uav1)
    payload_kg = 0.2                   # the scenario's payload_kg
    [[vehicle]]                        # vehicle 1 (uav2)
    position_enu_m = [0.0, 5.0, 0.0]   # start position (ENU) [m]: the scenario's initial.position_enu_m
    yaw_rad = 1.57                     # start yaw [rad]: initial.yaw_rad
    delay = { kind = "constant", delay_s = 0.1 }   # this vehicle's command-delay profile (scenario [delay])

The count is ``vehicles`` (``--vehicles N``), default the number of tables or 1; N in 1..``MAX_VEHICLES``.
Vehicle i (0-based) is ``uav{i+1}`` on the Zenoh keys ``qdelay/uav{i+1}/...``, MAVLink system id i + 1 with
links ``udpout:127.0.0.1:{gcs_port}`` and ``udpout:127.0.0.1:{api_port_base + i}`` (PX4's multi-vehicle
convention: every vehicle talks to the GCS port from its own socket), its logs in ``<dir>/uav{i+1}/`` (dir:
the directory of the base config's log paths). A start position not given is on a grid around the base
scenario's start: ``+ spacing * (i % cols, i // cols, 0)``, ``cols = ceil(sqrt(N))``; vehicle 0 stays at it.
N = 1 without tables is exactly ``load_sitl_config``'s result (the config's own vehicle id, paths, links).

What this leaves open and we chose: a scripted (``mavlink = "off"``) vehicle flies the scenario's trajectory
translated by its start offset from the base start (``Scenario.reference_offset_enu_m``), so a fleet flies the
pattern in formation from its slots instead of every vehicle converging onto one path; a ``[[vehicle]]``
value wins over the same option on the command line (``--payload-kg``), being more specific.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

from qdelay_sitl.config.process_table import output_path
from qdelay_sitl.config.sitl import SitlConfig, load_sitl_config, resolve_sitl_config
from qdelay_sitl.limits import MAX_PAYLOAD_KG
from qdelay_sitl.strict import ConfigError, Section, load_toml

MAX_VEHICLES = 10  # API ports 14540..14549 (PX4's convention)
DEFAULT_SPACING_M = 3.0
DEFAULT_GCS_PORT = 14550
DEFAULT_API_PORT_BASE = 14540
VEHICLE_KEYS = ("payload_kg", "position_enu_m", "yaw_rad", "delay")


def fleet_vehicle_id(i: int) -> str:
    """The id of vehicle ``i`` (0-based) of a fleet: ``uav{i+1}``."""
    return f"uav{i + 1}"


def grid_offset_m(i: int, n: int, spacing_m: float) -> tuple[float, float, float]:
    """Start offset of vehicle ``i`` of ``n`` from the base start (ENU) [m]: ``cols = ceil(sqrt(n))`` columns."""
    cols = max(1, math.ceil(math.sqrt(n)))
    return (spacing_m * (i % cols), spacing_m * (i // cols), 0.0)


def _vehicle_overrides(table, i: int, src: Path) -> dict:
    """The scenario overrides of ``[[vehicle]]`` table ``i``, every key checked (``vehicle[i].key``)."""
    from qdelay_sitl.delay import profile_from_config

    sec = Section(table, src, f"vehicle[{i}]")
    ov: dict = {}
    if sec.has("payload_kg"):
        ov["payload_kg"] = sec.number("payload_kg", min=0.0, max=MAX_PAYLOAD_KG)
    initial: dict = {}
    if sec.has("position_enu_m"):
        initial["position_enu_m"] = list(sec.vector("position_enu_m", 3))
    if sec.has("yaw_rad"):
        initial["yaw_rad"] = sec.number("yaw_rad")
    if initial:
        ov["initial"] = initial
    if sec.has("delay"):
        delay = sec.raw("delay")
        if not isinstance(delay, dict):
            raise sec.error("delay", "expected a delay profile table")
        profile_from_config(delay, src.resolve().parent, source=src, key=f"vehicle[{i}].delay")
        ov["delay"] = delay
    sec.done()
    return ov


def _fleet_tables(src: Path) -> tuple[list[dict], float]:
    """The ``[[vehicle]]`` tables and ``fleet_spacing_m`` of the SITL config file ``src``."""
    top = Section(load_toml(src), src)
    tables = top.raw("vehicle", [])
    if not isinstance(tables, list) or not all(isinstance(t, dict) for t in tables):
        raise top.error("vehicle", "expected [[vehicle]] tables (an array of tables)")
    spacing = top.number("fleet_spacing_m", DEFAULT_SPACING_M, min=0.0)
    return tables, spacing


def _count(vehicles: int | None, n_tables: int, src: Path) -> int:
    n = vehicles if vehicles is not None else max(1, n_tables)
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_VEHICLES:
        raise ConfigError(src, "vehicles", f"must be an integer in 1..{MAX_VEHICLES}, got {n!r}")
    if n_tables > n:
        raise ConfigError(src, "vehicle", f"{n_tables} [[vehicle]] tables for {n} vehicles (--vehicles {n}): "
                                          "give as many vehicles as tables or remove tables")
    return n


def _base_start_m(scen) -> tuple[float, float, float]:
    """The base scenario's start position (ENU) [m]: its ``initial.position_enu_m`` or the reference's p_d(0)."""
    if scen.initial_position_enu_m is not None:
        return tuple(scen.initial_position_enu_m)
    import numpy as np

    from qdelay_sitl.trajectories import TRAJECTORIES

    p, _, _, _ = TRAJECTORIES[scen.trajectory](np.zeros(1))
    return tuple(float(v) for v in p[0])


def _merge_overrides(extra: dict | None, ov: dict) -> dict:
    """``extra`` with the vehicle's scenario overrides merged into its ``overrides`` table (the vehicle wins)."""
    out = dict(extra or {})
    base = dict(out.get("overrides") or {})
    for k, v in ov.items():
        base[k] = {**base[k], **v} if isinstance(v, dict) and isinstance(base.get(k), dict) and k != "delay" else v
    out["overrides"] = base
    return out


def _fleet_member(cfg: SitlConfig, i: int, gcs_port: int, api_port_base: int) -> SitlConfig:
    """Vehicle ``i``'s id, MAVLink sysid and links, and log paths in its own directory (fleets of N > 1), set in
    the raw process tables each process reads (``mavlink_tlog`` not set: its default is beside the moved log)."""
    vid = fleet_vehicle_id(i)
    if cfg.tables["gateway"].get("mavlink_links") is not None:
        raise ConfigError(cfg.source, "gateway.mavlink_links",
                          "a fleet's MAVLink links are per vehicle (udpout to the GCS port and to api_port_base + i, "
                          "--gcs-port / --api-port-base): remove the key to fly more than one vehicle")
    tables = {role: dict(t) for role, t in cfg.tables.items()}
    for role, key in (("plant", "log"), ("gateway", "log"), ("gateway", "mavlink_tlog")):
        p = output_path(cfg, role, key)
        if p is not None:
            tables[role][key] = str(p.parent / vid / p.name)
    tables["gateway"]["mavlink_links"] = [f"udpout:127.0.0.1:{gcs_port}", f"udpout:127.0.0.1:{api_port_base + i}"]
    return replace(cfg, vehicle_id=vid, tables=tables, mavlink_sysid=i + 1)


def fleet_size(config: str | Path | None = None, vehicles: int | None = None) -> int:
    """The number of vehicles ``load_fleet(config, vehicles)`` gives (reads only the file's fleet keys).

    Raises:
        ConfigError: as ``load_fleet`` for the count (``vehicles``, ``vehicle``, ``fleet_spacing_m``).
    """
    src = resolve_sitl_config(config)
    tables, _ = _fleet_tables(src)
    return _count(vehicles, len(tables), src)


def load_fleet(
    config: str | Path | None = None,
    vehicles: int | None = None,
    *,
    gcs_port: int = DEFAULT_GCS_PORT,
    api_port_base: int = DEFAULT_API_PORT_BASE,
    **kwargs,
) -> list[tuple[SitlConfig, object]]:
    """One ``(SitlConfig, Scenario)`` per vehicle of SITL config ``config`` (module docstring).

    ``vehicles``: the count (default: the number of ``[[vehicle]]`` tables, or 1); ``gcs_port`` /
    ``api_port_base``: the UDP ports of the vehicles' MAVLink links (N > 1); ``kwargs``: those of
    ``load_sitl_config`` (``scenario``, ``controller``, ``mode``, ``extra``), applied to every vehicle.

    Raises:
        ConfigError: naming the file and the key (``vehicle[i].key`` for a ``[[vehicle]]`` table).
    """
    src = resolve_sitl_config(config)
    tables, spacing = _fleet_tables(src)
    n = _count(vehicles, len(tables), src)
    for port, name in ((gcs_port, "gcs_port"), (api_port_base, "api_port_base")):
        if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535 - MAX_VEHICLES:
            raise ConfigError(src, name, f"expected a UDP port, got {port!r}")
    overrides = [_vehicle_overrides(t, i, src) for i, t in enumerate(tables)]
    base_cfg, base_scen = load_sitl_config(src, **kwargs)
    if n == 1 and not overrides:
        return [(base_cfg, base_scen)]
    start = _base_start_m(base_scen)
    out = []
    for i in range(n):
        ov = dict(overrides[i]) if i < len(overrides) else {}
        if i > 0 and "position_enu_m" not in ov.get("initial", {}):
            pos = [s + o for s, o in zip(start, grid_offset_m(i, n, spacing), strict=True)]
            ov["initial"] = {**ov.get("initial", {}), "position_enu_m": pos}
        if ov:
            cfg, scen = load_sitl_config(src, **{**kwargs, "extra": _merge_overrides(kwargs.get("extra"), ov)})
        else:
            cfg, scen = base_cfg, base_scen
        if scen.initial_position_enu_m is not None:  # the pattern from this vehicle's own start
            offset = tuple(float(p - s) for p, s in zip(scen.initial_position_enu_m, start, strict=True))
            if any(offset):
                scen = replace(scen, reference_offset_enu_m=offset)
        out.append((_fleet_member(cfg, i, gcs_port, api_port_base) if n > 1 else cfg, scen))
    return out
