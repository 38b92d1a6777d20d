"""What one SITL instance of the pytest kit flies, and the config files it writes for it (pure, plus
writing two small TOML files into the test's own directory).

``SitlOptions`` names a scenario (by name, e.g. ``table2/0.2`` / ``sitl``, or a TOML path) and what a
test changes about it: payload, delay profile, controller kind, mode, duration, MAVLink identity. From
them ``write_configs`` writes

* ``scenario.toml``: an overlay that ``include``\\ s the chosen scenario and replaces only the keys the
  options set (``payload_kg``, ``[delay]``, ``duration_s``, ``[sim] control_dt_s``, ...), and
* ``sitl.toml``: the process config (``qdelay_sitl.config.sitl``): that overlay, the mode, the
  controller kind, plant and gateway as Zenoh peers on fresh loopback ports (or, with ``security``
  ``"usrpwd"`` / ``"tls"``, clients of a secured ``qdelay-sitl router`` with credentials generated into
  ``secrets/``), flight logs in the same directory,

and loads both with the strict loaders, so a typo in a delay table fails in the test with the file and
the key named, before any process starts.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

from qdelay_sitl.config.paths import config_file
from qdelay_sitl.config.scenarios import resolve_scenario_path
from qdelay_sitl.config.toml_writer import dump_sitl_config
from qdelay_sitl.console.settings import load_sitl_config
from qdelay_sitl.delay.site import DELAY_ON_FOR_SPLIT
from qdelay_sitl.launcher import free_ports

MODES = ("lockstep", "realtime")
IDENTITIES = ("px4", "ardupilot", "off")
SECURITY = ("open", "usrpwd", "tls")  # qdelay_sitl.testing.secure
CONTROLLERS = ("adaptive", "nominal", "lee")
SPLITS = tuple(DELAY_ON_FOR_SPLIT)
MAX_VEHICLES = 10  # qdelay_sitl.config.fleet.MAX_VEHICLES (API ports 14540..14549)


@dataclass(frozen=True)
class SitlOptions:
    """Parameters of one SITL instance (every field optional; ``None`` keeps the scenario's value).

    Attributes:
        scenario: scenario name (``"sitl"``, ``"table2/0.2"``, ...) or a scenario TOML path.
        payload_kg: payload added to the true vehicle [kg] (the controller keeps its nominal mass).
        delay: a ``[delay]`` profile table (``qdelay_sitl.delay.from_config``), e.g.
            ``{"kind": "constant", "delay_s": 0.2}`` or ``{"kind": "paper_variable", "jitter": {...},
            "loss": {"probability": 0.1}}``; replaces the scenario's whole table.
        mode: ``"lockstep"`` (sim time, deterministic) or ``"realtime"`` (wall clock). Default: realtime
            with MAVLink (a ground station lives in wall time), lockstep without.
        controller: controller kind ``adaptive`` | ``nominal`` | ``lee``.
        controller_config: a controller parameter set replacing the scenario's: a shipped name (``"robust"``,
            ``"sitl"``, ``"lowgain"``: ``configs/controllers/<name>.toml``) or a TOML path of your own.
        identity: ``"px4"`` | ``"ardupilot"``: the gateway speaks MAVLink as this autopilot and the
            handle gets a connected client; ``"off"``: no MAVLink (the scenario's built-in trajectory);
            ``None``: the scenario's choice (a ``[sitl.gateway] mavlink`` key), no client.
        vehicle: a vehicle replacing the scenario's: a shipped name (``"paper"``) or a TOML path.
        duration_s: simulated flight length [s].
        control_dt_s: control period [s] (default 0.004, as ``configs/sitl/default.toml``).
        delay_on: ``"all"`` (motor commands delayed, eq (2)) | ``"position"`` (outer loop delayed).
        split: ``"full"`` (the gateway sends rotor speeds across the delayed link: ``delay_on = "all"``) |
            ``"outer"`` (the attitude loop onboard: ``delay_on = "position"``), as ``qdelay-sitl up --split``:
            where it changes the scenario's placement and no ``controller_config`` names one, the split's own
            controller flies (``qdelay_sitl.delay.site.SPLIT_CONTROLLER``: ``measured_full`` for full).
        vehicle_id: the Zenoh key chunk ``qdelay/<vehicle_id>/...``.
        delay_measurement: a ``[delay_measurement]`` table (``qdelay_sitl.delay.measurement``): faults of the
            delay a measured-delay controller is told, e.g. ``{"scale": 0.5}``, ``{"noise_s": 0.05}``,
            ``{"absent": True}``; the injected delay itself is unchanged.
        scenario_overrides: any other scenario keys, merged over the scenario (tables key by key).
        plant / gateway: extra keys of the SITL config's ``[plant]`` / ``[gateway]`` tables.
        security: ``"open"`` (peers on loopback, no login), ``"usrpwd"`` (a ``qdelay-sitl router
            --credentials`` with the generated ACL; plant, gateway and the ground-truth tap log in, the
            tap as a read-only observer, so ``set_delay`` is refused) or ``"tls"`` (the same over mutual
            TLS with a throw-away CA; needs the ``cryptography`` package).
        vehicles: fleet size N (1..10, issue 10). N > 1 starts ``qdelay-sitl up --vehicles N`` (router, one
            plant and one gateway process; ``qdelay_sitl.testing.fleet``): vehicles ``uav1..uavN``, in real
            time, open security; ``vehicle_id`` stays ``uav1``.
        per_vehicle: the ``[[vehicle]]`` tables (``qdelay_sitl.config.fleet``), one per vehicle in order,
            each overriding ``payload_kg``, ``position_enu_m``, ``yaw_rad`` or ``delay`` for that vehicle.
        fleet_spacing_m: grid spacing of the start positions not given [m] (default 3.0).
    """

    scenario: str | Path = "sitl"
    payload_kg: float | None = None
    delay: dict | None = None
    mode: str | None = None
    controller: str | None = None
    controller_config: str | Path | None = None
    identity: str | None = None
    vehicle: str | Path | None = None
    duration_s: float | None = None
    control_dt_s: float | None = 0.004
    delay_on: str | None = None
    split: str | None = None
    vehicle_id: str = "uav1"
    delay_measurement: dict | None = None
    scenario_overrides: dict = field(default_factory=dict)
    plant: dict = field(default_factory=dict)
    gateway: dict = field(default_factory=dict)
    security: str = "open"
    vehicles: int = 1
    per_vehicle: tuple = ()
    fleet_spacing_m: float | None = None

    @property
    def run_mode(self) -> str | None:
        """The mode to write: the given one; realtime with MAVLink; else None (the scenario's ``[sitl]``
        table or the SITL default, lockstep)."""
        if self.mode is not None:
            return self.mode
        return "realtime" if self.identity not in (None, "off") or self.vehicles > 1 else None

    def check(self) -> SitlOptions:
        """Raise ``ValueError`` naming the bad field; returns self."""
        if self.mode is not None and self.mode not in MODES:
            raise ValueError(f"sitl mode must be one of {MODES}, got {self.mode!r}")
        if self.identity is not None and self.identity not in IDENTITIES:
            raise ValueError(f"sitl identity must be one of {IDENTITIES} or None, got {self.identity!r}")
        if self.controller is not None and self.controller not in CONTROLLERS:
            raise ValueError(f"sitl controller must be one of {CONTROLLERS}, got {self.controller!r}")
        if self.split is not None and self.split not in SPLITS:
            raise ValueError(f"sitl split must be one of {SPLITS} or None, got {self.split!r}")
        if self.split is not None and self.delay_on not in (None, DELAY_ON_FOR_SPLIT[self.split]):
            raise ValueError(f"sitl split={self.split!r} flies delay_on={DELAY_ON_FOR_SPLIT[self.split]!r}, "
                             f"contradicting delay_on={self.delay_on!r}; give one of them")
        if self.security not in SECURITY:
            raise ValueError(f"sitl security must be one of {SECURITY}, got {self.security!r}")
        if self.delay is not None and not isinstance(self.delay, dict):
            raise ValueError(f"sitl delay must be a profile table (dict), got {self.delay!r}")
        for name in ("payload_kg", "duration_s", "control_dt_s", "fleet_spacing_m"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int | float)):
                raise ValueError(f"sitl {name} must be a number, got {v!r}")
        self._check_fleet()
        return self

    def _check_fleet(self) -> None:
        n = self.vehicles
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_VEHICLES:
            raise ValueError(f"sitl vehicles must be an integer in 1..{MAX_VEHICLES}, got {n!r}")
        tables = self.per_vehicle
        if not isinstance(tables, list | tuple) or not all(isinstance(t, dict) for t in tables):
            raise ValueError(f"sitl per_vehicle must be a list of [[vehicle]] tables (dicts), got {tables!r}")
        if len(tables) > n:
            raise ValueError(f"sitl per_vehicle: {len(tables)} tables for {n} vehicles")
        if n > 1:
            if self.security != "open":
                raise ValueError(f"sitl security={self.security!r} serves one vehicle; a fleet is open")
            if self.mode == "lockstep":
                raise ValueError("a fleet (vehicles > 1) flies in realtime only")
            if self.vehicle_id != "uav1":
                raise ValueError(f"a fleet's vehicles are uav1..uav{n}; vehicle_id={self.vehicle_id!r} is for one")

    def with_(self, **kw) -> SitlOptions:
        return replace(self, **kw)


def _abs(p: str | Path) -> str:
    return str(Path(p).expanduser().resolve())


def _ref(p: str | Path) -> str:
    """A config reference: a ``.toml`` path made absolute (the caller's cwd), a name kept for the loader."""
    return _abs(p) if str(p).endswith(".toml") else str(p)


def _delay_table(delay: dict) -> dict:
    """The delay table with a relative trace ``path`` made absolute against the caller's cwd."""
    out = dict(delay)
    if isinstance(out.get("path"), str):
        out["path"] = _abs(out["path"])
    base = out.get("base")
    if isinstance(base, dict) and isinstance(base.get("path"), str):
        out["base"] = {**base, "path": _abs(base["path"])}
    return out


def _vehicle_table(t: dict) -> dict:
    """A ``[[vehicle]]`` table with a delay trace path made absolute (the loader checks the keys)."""
    return {**t, "delay": _delay_table(t["delay"])} if isinstance(t.get("delay"), dict) else dict(t)


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def scenario_overlay(opts: SitlOptions) -> dict:
    """The overlay scenario as a dict: ``include`` of the chosen scenario plus the changed keys."""
    src = resolve_scenario_path(str(opts.scenario))
    name = Path(opts.scenario).stem if str(opts.scenario).endswith(".toml") else str(opts.scenario)
    data: dict = {"include": _abs(src), "name": name}
    if opts.payload_kg is not None:
        data["payload_kg"] = float(opts.payload_kg)
    if opts.duration_s is not None:
        data["duration_s"] = float(opts.duration_s)
    if opts.delay_on is not None:
        data["delay_on"] = opts.delay_on
    if opts.vehicle is not None:
        data["vehicle"] = _ref(opts.vehicle)
    if opts.controller_config is not None:
        data["controller"] = _ref(opts.controller_config)
    data = _merge(data, opts.scenario_overrides)
    if opts.delay_measurement is not None:
        data["delay_measurement"] = dict(opts.delay_measurement)
    if opts.delay is not None:
        data["delay"] = _delay_table(opts.delay)
    if opts.control_dt_s is not None:
        data["sim"] = {**data.get("sim", {}), "control_dt_s": float(opts.control_dt_s)}
    return data


def _split_keys(opts: SitlOptions, overlay: dict, scen_path: Path) -> dict:
    """The scenario keys ``opts.split`` sets (``qdelay_sitl.config.sitl.split_overrides``) over the written
    overlay ``scen_path``: its ``delay_on`` and, unless one is named, the split's own controller."""
    from qdelay_sitl.config.scenarios import load_scenario
    from qdelay_sitl.config.sitl import split_overrides

    scen = load_scenario(str(scen_path))
    named = {"controller": overlay["controller"]} if "controller" in overlay else {}  # controller_config
    return split_overrides(opts.split, scen.sitl or {}, named, scen.delay_on, scen_path)


@dataclass(frozen=True)
class Written:
    """The files of one instance and what the strict loaders made of them."""

    directory: Path
    scenario_path: Path
    config_path: Path
    plant_log: Path
    gateway_log: Path
    endpoints: tuple[str, ...]  # where the ground-truth tap connects: (plant, gateway listen) or (router,)
    cfg: object  # qdelay_sitl.config.sitl.SitlConfig
    scenario: object  # qdelay_sitl.config.scenarios.Scenario
    router_args: tuple[str, ...] = ()  # secure: ``qdelay-sitl router`` arguments (a router to start first)
    observer_auth: object = None  # secure: the tap's ``ClientAuth`` (read-only observer)


def write_configs(opts: SitlOptions, directory: Path, gateway_extra: dict | None = None) -> Written:
    """Write ``scenario.toml`` and ``sitl.toml`` into ``directory`` and load them.

    Args:
        gateway_extra: keys merged into ``[gateway]`` (the MAVLink wiring puts its option here).

    Raises:
        ConfigError: a bad option value, naming the written file and the key.
        ValueError: a bad option type (``SitlOptions.check``).
    """
    opts.check()
    directory = Path(directory).resolve()
    directory.mkdir(parents=True, exist_ok=True)
    overlay = scenario_overlay(opts)
    scen_path = dump_sitl_config(overlay, directory / "scenario.toml")
    if opts.split is not None:  # resolved into the written files, which the processes read as they are
        scen_path = dump_sitl_config({**overlay, **_split_keys(opts, overlay, scen_path)}, scen_path)
    pp, gp = free_ports(2)
    plant_ep, gw_ep = f"tcp/127.0.0.1:{pp}", f"tcp/127.0.0.1:{gp}"
    plant_log, gw_log = directory / "plant.npz", directory / "gateway.npz"
    top: dict = {"scenario": str(scen_path), "vehicle_id": opts.vehicle_id}
    if opts.per_vehicle:
        top["vehicle"] = [_vehicle_table(t) for t in opts.per_vehicle]
    if opts.fleet_spacing_m is not None:
        top["fleet_spacing_m"] = float(opts.fleet_spacing_m)
    if opts.run_mode is not None:
        top["mode"] = opts.run_mode
    if opts.controller is not None:
        top["controller"] = opts.controller
    if opts.split is not None:
        top["split"] = opts.split
    net_p = {"zenoh": str(config_file("zenoh/peer-plant.json5")), "listen": [plant_ep], "connect": [gw_ep]}
    net_g = {"zenoh": str(config_file("zenoh/peer-gateway.json5")), "listen": [gw_ep], "connect": [plant_ep]}
    tap_at, router_args, tap_auth = (plant_ep, gw_ep), (), None
    if opts.security != "open":
        from qdelay_sitl.testing.secure import secure_network

        net = secure_network(directory / "secrets", [opts.vehicle_id], opts.security)
        v = opts.vehicle_id
        net_p, net_g = net.process_table(f"{v}.plant"), net.process_table(f"{v}.gateway")
        tap_at, router_args, tap_auth = (net.endpoint,), tuple(net.router_args), net.auth("kit.observer")
    plant = {**net_p, "log": str(plant_log), "exit_when_done": True, **opts.plant}
    gateway = {**net_g, "log": str(gw_log), **opts.gateway, **(gateway_extra or {})}
    cfg_path = dump_sitl_config({**top, "plant": plant, "gateway": gateway}, directory / "sitl.toml")
    cfg, scen = load_sitl_config(cfg_path)
    return Written(directory, scen_path, cfg_path, plant_log, gw_log, tap_at, cfg, scen, router_args, tap_auth)
