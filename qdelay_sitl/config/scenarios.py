"""Scenarios: what to fly, on which vehicle, with which delay and disturbance.

Addressable by name (``table1/0.3`` -> ``configs/scenarios/table1/0.3.toml``, looked up as
``qdelay_sitl.config.paths`` says: ``$QDELAY_SITL_CONFIG_DIR``, ``./configs``, the shipped configs) or by a
TOML path. A scenario file may ``include`` another; tables merge key by key, the including file wins.
``include``, ``vehicle`` and ``controller`` take a path ending in ``.toml`` (relative to the file that
names it) or a name (``include = "table2/0.2"``, ``vehicle = "paper"``, ``controller = "robust"``), so a
scenario of one's own can build on a shipped one. Keys (all checked, unknown keys are errors)::

    include = "../paper_base.toml"   # or a scenario name: include = "table2/0.2"
    name = "table2/0.2"          # defaults to the name it was addressed by
    table = 2                    # the paper's table (0: not a paper row)
    row = "0.2"
    paper_rmse_m = [0.0570, 0.0829, 0.0844]
    trajectory = "paper"         # qdelay_sitl.trajectories.TRAJECTORIES
    vehicle = "../../vehicles/paper.toml"       # or a name: vehicle = "paper"
    controller = "../../controllers/robust.toml" # or a name: controller = "robust"
    model = "nominal"            # "nominal": the controller file's m_hat, J_hat, C_hat | "exact": the
                                 # plant's own (m_hat = m, J_hat = J, C_hat(w) w = w x J w)
    payload_kg = 0.0
    disturbance = "none"         # "none" | "paper"
    disturbance_phase_rad = 0.0  # phase of the paper's cosines (0 in the paper)
    duration_s = 60.0            # inf: no end, until stopped (realtime ground-station sessions only)
    ground_z_m = 0.0             # optional flat ground [m] (absent: no ground, as in the paper runs)
    delay_on = "position"        # "all" (eq 2 literally: motor commands delayed) | "position"
    delay_state_share = 0.0      # share of [delay] on the state path (0: eq 2, command path only; 1: state
                                 # path only; 0.5: half each; qdelay_sitl.delay.directions), in-process and SITL alike
    [delay]                      # a delay profile table, see qdelay_sitl.delay.profile_from_config
    kind = "constant"
    delay_s = 0.2
    [sim]
    physics_dt_s = 0.001
    control_dt_s = 0.001
    log_dt_s = 0.01
    [initial]
    position_enu_m = [1.0, -1.0, 0.0]   # default: the trajectory's start p_d(0)
    velocity_enu_m_s = [0.0, 0.0, 0.0]  # default: the trajectory's start v_d(0) (on the trajectory)
    yaw_rad = 0.0
    [metrics]
    t_start_s = 0.0
    divergence_bound_m = 10.0
    [sitl]                       # read by the processes (issue 3), passed through untouched here
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from pathlib import Path

from qdelay_sitl.config import paths as config_paths
from qdelay_sitl.control.params import ControllerConfig, load_controller_config
from qdelay_sitl.delay.measurement import DelayMeasurement, delay_measurement_from_section
from qdelay_sitl.delay.site import DELAY_ON_CODES
from qdelay_sitl.limits import DELAY_LINE_SLOTS, MAX_CONTROL_STEPS, MAX_LOG_DT_S, MAX_PAYLOAD_KG
from qdelay_sitl.model.airframe import VehicleParams
from qdelay_sitl.strict import ConfigError, Section, load_toml

# The shipped configs (package data), for joining paths of shipped files; lookups of names go through
# ``config_paths`` (the layers over these).
CONFIG_DIR = config_paths.shipped_dir()
SCENARIO_DIR = CONFIG_DIR / "scenarios"

MODELS = ("nominal", "exact")

PAPER_ROWS = {
    1: ("0", "0.3", "0.7"),
    2: ("0", "0.2", "0.4", "variable"),
    3: ("0", "0.2", "0.4", "variable"),
}


def paper_scenario_names() -> list[str]:
    """The 11 rows of Tables 1-3, in the paper's order."""
    return [f"table{t}/{r}" for t, rows in PAPER_ROWS.items() for r in rows]


@dataclass(frozen=True)
class Scenario:
    """A resolved scenario: every path loaded, every key checked."""

    name: str
    table: int
    row: str
    paper_rmse_m: tuple[float, float, float] | None
    trajectory: str
    vehicle: VehicleParams
    controller: ControllerConfig
    payload_kg: float
    disturbance: str
    duration_s: float
    delay_on: str
    delay: dict
    physics_dt_s: float
    control_dt_s: float
    log_dt_s: float
    initial_position_enu_m: tuple[float, float, float] | None
    initial_yaw_rad: float
    initial_velocity_enu_m_s: tuple[float, float, float] | None
    metrics_t_start_s: float
    divergence_bound_m: float
    base_dir: Path
    source: Path
    sitl: dict = field(default_factory=dict)
    ground_z_m: float | None = None
    model: str = "nominal"
    disturbance_phase_rad: float = 0.0
    # a fleet vehicle's start offset from the base scenario's start (qdelay_sitl.config.fleet): its
    # trajectory is the scenario's translated by it [m, ENU]; (0, 0, 0) for every single-vehicle scenario
    reference_offset_enu_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # faults of the delay a measured-delay controller is told ([delay_measurement]; None: the echo as it is)
    delay_measurement: DelayMeasurement | None = None
    # share of the injected delay on the state path (qdelay_sitl.delay.directions; 0: eq (2), command path only)
    delay_state_share: float = 0.0

    @property
    def substeps(self) -> int:
        return int(round(self.control_dt_s / self.physics_dt_s))


# Tables an including file replaces whole: a delay profile of another kind shares no keys.
_REPLACED_TABLES = ("delay",)


def _merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict) and k not in _REPLACED_TABLES:
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _ref(base_dir: Path, value: str, kind: str) -> str:
    """A file reference in a scenario: a ``.toml`` path (relative to ``base_dir``) or a name of ``kind``.

    Raises:
        ConfigError: the file does not exist / the name is unknown (message starts with ``value``).
    """
    try:
        if not value.endswith(".toml"):
            return str(config_paths.resolve(kind, value))
        p = config_paths.resolve_relative(base_dir, value)
    except ConfigError as e:
        raise ConfigError(e.file, e.key, f"{value}: {e.message}") from None
    if not p.is_file():
        raise ConfigError(p, None, f"{value}: file not found ({p})")
    return str(p)


def _ref_key(sec: Section, key: str, base_dir: Path, kind: str) -> Path:
    value = sec.string(key)
    try:
        return Path(_ref(base_dir, value, kind))
    except ConfigError as e:
        raise sec.error(key, e.message) from None


def _load_with_includes(path: Path, seen: tuple[Path, ...] = ()) -> dict:
    path = path.resolve()
    if path in seen:
        raise ConfigError(path, "include", "include cycle")
    data = load_toml(path)
    # Paths are relative to the file that names them, so make them absolute before merging.
    for key, kind in (("vehicle", "vehicles"), ("controller", "controllers")):
        if isinstance(data.get(key), str):
            try:
                data[key] = _ref(path.parent, data[key], kind)
            except ConfigError as e:
                raise ConfigError(path, key, e.message) from None  # the file and key that name it
    if isinstance(data.get("delay"), dict) and isinstance(data["delay"].get("path"), str):
        data["delay"]["path"] = str(config_paths.resolve_relative(path.parent, data["delay"]["path"]))
    inc = data.pop("include", None)
    if inc is None:
        return data
    if not isinstance(inc, str):
        raise ConfigError(path, "include", f"expected a scenario name or a .toml path, got {inc!r}")
    try:
        inc_path = Path(_ref(path.parent, inc, "scenarios"))
    except ConfigError as e:
        raise ConfigError(path, "include", e.message) from None
    try:
        base = _load_with_includes(inc_path, seen + (path,))
    except ConfigError as e:
        if e.file != str(inc_path) or e.key != "<root>":
            raise
        raise ConfigError(e.file, None, f"{e.message} (included by {path})") from None
    return _merge(base, data)


def resolve_scenario_path(name_or_path: str) -> Path:
    """``table1/0.3`` -> its TOML (through the config layers); a ``.toml`` path is returned as is.

    Raises:
        ConfigError: no such file or name (the message lists the known names).
    """
    return config_paths.resolve("scenarios", name_or_path, what="scenario")


def resolve_controller_config(name_or_path: str) -> Path:
    """``robust`` -> ``controllers/robust.toml`` through the config layers; a ``.toml`` path is returned
    resolved.

    Raises:
        ConfigError: neither a known name nor an existing file (the message lists the names).
    """
    return config_paths.resolve("controllers", name_or_path, what="controller config").resolve()


def load_vehicle(path: Path, payload_kg: float) -> VehicleParams:
    """Read ``configs/vehicles/*.toml`` and add ``payload_kg`` (inertia scaled, see VehicleParams)."""
    sec = Section(load_toml(path), path)
    v = VehicleParams(
        name=sec.string("name"),
        mass_kg=sec.number("mass_kg", min=0.0, min_exclusive=True),
        inertia_kg_m2=(0.0, 0.0, 0.0),
        arm_length_m=sec.number("arm_length_m", min=0.0, min_exclusive=True),
        thrust_coeff=sec.number("thrust_coeff", min=0.0, min_exclusive=True),
        moment_coeff_m=sec.number("moment_coeff_m", min=0.0, min_exclusive=True),
        rotor_speed_min_rad_s=sec.number("rotor_speed_min_rad_s", 0.0, min=0.0),
        rotor_speed_max_rad_s=sec.number("rotor_speed_max_rad_s", min=0.0, min_exclusive=True),
        rotor_time_constant_s=sec.number("rotor_time_constant_s", 0.0, min=0.0),
        gravity_m_s2=sec.number("gravity_m_s2", 9.81, min=0.0),
    )
    ref = sec.table("inertia_reference", required=True)
    ref_mass = ref.number("mass_kg", min=0.0, min_exclusive=True)
    ref_j = ref.vector("inertia_kg_m2", 3, min=0.0, min_exclusive=True)
    ref.done()
    sec.done()
    if v.rotor_speed_min_rad_s >= v.rotor_speed_max_rad_s:
        raise ConfigError(path, "rotor_speed_min_rad_s", "must be below rotor_speed_max_rad_s")
    return v.with_payload(payload_kg, ref_mass, ref_j)


def _duration(sec: Section) -> float:
    """``duration_s`` [s]: > 0, or ``inf`` = no end (a ground-station session runs until SIGINT/SIGTERM;
    only realtime ground-station sessions accept it, ``qdelay_sitl/config/sitl.py``)."""
    if sec.raw("duration_s", 60.0) == math.inf:
        return math.inf
    return sec.number("duration_s", 60.0, min=0.0, min_exclusive=True)


def _sim_steps(simsec: Section, path: Path) -> tuple[float, float, float]:
    """``[sim]``: physics, control and log steps [s]; the control step a whole multiple of the physics step."""
    physics_dt = simsec.number("physics_dt_s", 0.001, min=1e-5, max=0.1)
    control_dt = simsec.number("control_dt_s", 0.001, min=1e-5, max=0.5)
    log_dt = simsec.number("log_dt_s", 0.01, min=1e-5, max=MAX_LOG_DT_S)
    simsec.done()
    if abs(control_dt / physics_dt - round(control_dt / physics_dt)) > 1e-9 or control_dt < physics_dt:
        raise ConfigError(path, "sim.control_dt_s", "must be a whole multiple of sim.physics_dt_s")
    return physics_dt, control_dt, log_dt


def _initial(init: Section) -> tuple[tuple | None, float, tuple | None]:
    """``[initial]``: start position (ENU) [m] or None, yaw [rad], velocity (ENU) [m/s] or None."""
    pos0 = init.vector("position_enu_m", 3) if init.has("position_enu_m") else None
    yaw0 = init.number("yaw_rad", 0.0)
    vel0 = init.vector("velocity_enu_m_s", 3) if init.has("velocity_enu_m_s") else None
    init.done()
    return pos0, yaw0, vel0


def _metrics(met: Section) -> tuple[float, float]:
    """``[metrics]``: start of the RMSE window [s] and the divergence bound [m]."""
    t_start = met.number("t_start_s", 0.0, min=0.0)
    bound = met.number("divergence_bound_m", 10.0, min=0.0, min_exclusive=True)
    met.done()
    return t_start, bound


def _check_fits(path: Path, duration: float, control_dt: float, log_dt: float, t_start: float,
                max_delay: float) -> None:
    """What the run will do with its steps, log period, metrics window and delay, checked before it starts
    (``qdelay_sitl.limits``): at least one and at most ``MAX_CONTROL_STEPS`` control steps, a logged
    sample inside the metrics window, a largest delay the delay line holds at this control rate."""
    if math.isfinite(duration):
        steps = round(duration / control_dt)
        if steps < 1:
            raise ConfigError(path, "duration_s", f"must be at least one control step (sim.control_dt_s = "
                                                  f"{control_dt:g} s), got {duration:g} s")
        if steps > MAX_CONTROL_STEPS:
            raise ConfigError(path, "duration_s", f"must be <= {MAX_CONTROL_STEPS * control_dt:g} s at "
                              f"sim.control_dt_s = {control_dt:g} s ({MAX_CONTROL_STEPS} control steps, each with "
                              f"its reference in memory), got {duration:g} s; a longer flight: a realtime session "
                              "with duration_s = inf")
        every = max(1, round(log_dt / control_dt))
        last_log = ((steps - 1) // every) * every * control_dt
        if t_start > last_log + 1e-9:
            raise ConfigError(path, "metrics.t_start_s", f"must be <= {last_log:g} s, the run's last logged "
                              f"sample (duration_s = {duration:g} s, sim.log_dt_s = {log_dt:g} s), got {t_start:g}")
    hold = DELAY_LINE_SLOTS * control_dt
    if max_delay > hold:
        raise ConfigError(path, "delay", f"the largest delay of this profile, {max_delay:g} s, must be <= "
                          f"{hold:g} s: the delay line holds {DELAY_LINE_SLOTS} commands, at sim.control_dt_s = "
                          f"{control_dt:g} s")


def _check_predictor_fits(ctrl: ControllerConfig, control_dt: float) -> None:
    """The predictor keeps ``PRED_RING_LEN - 2`` commands in flight: its ``max_delay_s`` must fit at this
    control rate (``control.params.controller_row`` would refuse it only when the run is prepared)."""
    from qdelay_sitl.control.layout import PRED_RING_LEN

    most = (PRED_RING_LEN - 2) * control_dt
    if ctrl.predictor.kind != "off" and ctrl.predictor.max_delay_s > most * (1 + 1e-12):
        raise ConfigError(ctrl.source, "predictor.max_delay_s", f"must be <= {most:g} s at sim.control_dt_s = "
                          f"{control_dt:g} s (the predictor keeps {PRED_RING_LEN - 2} commands), got "
                          f"{ctrl.predictor.max_delay_s:g}")


def _controller(path: Path, kind: str | None, model: str, vehicle: VehicleParams) -> ControllerConfig:
    """The controller file at ``path``, of ``kind`` if given; ``model = "exact"``: the true vehicle's model."""
    ctrl = load_controller_config(path)
    if kind is not None:
        ctrl = ctrl.with_kind(kind)
    if model == "exact":
        ctrl = ctrl.with_model(vehicle)
    return ctrl


def load_scenario(name_or_path: str, *, controller_kind: str | None = None, overrides: dict | None = None) -> Scenario:
    """Load and check a scenario. ``overrides`` is merged over the file (e.g. ``{"delay_on": "all"}``)."""
    from qdelay_sitl.trajectories import TRAJECTORIES

    path = resolve_scenario_path(name_or_path)
    data = _load_with_includes(path)
    if overrides:
        data = _merge(data, overrides)
    base = path.resolve().parent
    sec = Section(data, path)
    default_name = name_or_path if not name_or_path.endswith(".toml") else Path(name_or_path).stem
    name = sec.string("name", default_name)
    table = sec.integer("table", 0, min=0, max=3)
    row = sec.string("row", name)
    paper = sec.vector("paper_rmse_m", 3, None) if sec.has("paper_rmse_m") else None
    if not sec.has("paper_rmse_m"):
        sec.raw("paper_rmse_m", None)
    trajectory = sec.string("trajectory", "paper", choices=tuple(TRAJECTORIES))
    # names or paths (already absolute unless an override gave one relative to this file)
    vehicle_path = _ref_key(sec, "vehicle", base, "vehicles")
    controller_path = _ref_key(sec, "controller", base, "controllers")
    model = sec.string("model", "nominal", choices=MODELS)
    payload = sec.number("payload_kg", 0.0, min=0.0, max=MAX_PAYLOAD_KG)
    disturbance = sec.string("disturbance", "none", choices=("none", "paper"))
    dist_phase = sec.number("disturbance_phase_rad", 0.0)
    duration = _duration(sec)
    delay_on = sec.string("delay_on", "position", choices=tuple(DELAY_ON_CODES))
    state_share = sec.number("delay_state_share", 0.0, min=0.0, max=1.0)
    ground = sec.number("ground_z_m") if sec.has("ground_z_m") else None
    delay = sec.raw("delay", {"kind": "constant", "delay_s": 0.0})
    if not isinstance(delay, dict):
        raise sec.error("delay", "expected a table")
    physics_dt, control_dt, log_dt = _sim_steps(sec.table("sim"), path)
    pos0, yaw0, vel0 = _initial(sec.table("initial"))
    t_start, bound = _metrics(sec.table("metrics"))
    sitl = sec.raw("sitl", {})
    measurement = delay_measurement_from_section(sec.table("delay_measurement"))
    sec.done()
    vehicle = load_vehicle(vehicle_path, payload)
    ctrl = _controller(controller_path, controller_kind, model, vehicle)
    _check_predictor_fits(ctrl, control_dt)
    from qdelay_sitl.delay import profile_from_config

    prof = profile_from_config(delay, base, source=path)  # validate now: a broken delay table fails at load
    _check_fits(path, duration, control_dt, log_dt, t_start, prof.max_delay_s)
    return Scenario(
        name=name, table=table, row=row, paper_rmse_m=paper, trajectory=trajectory, vehicle=vehicle,
        controller=ctrl, payload_kg=payload, disturbance=disturbance, duration_s=duration, delay_on=delay_on,
        delay=delay, physics_dt_s=physics_dt, control_dt_s=control_dt, log_dt_s=log_dt,
        initial_position_enu_m=pos0, initial_yaw_rad=yaw0, initial_velocity_enu_m_s=vel0, metrics_t_start_s=t_start,
        divergence_bound_m=bound, base_dir=base, source=path, sitl=sitl, ground_z_m=ground, model=model,
        disturbance_phase_rad=dist_phase, delay_measurement=measurement, delay_state_share=state_share,
    )


def scenario_controller(s: Scenario, cfg: ControllerConfig | None = None) -> ControllerConfig:
    """``cfg`` (default: the scenario's own controller) with the model the scenario states: as configured
    (``model = "nominal"``) or the plant's own m, J and rigid-body Coriolis term (``"exact"``)."""
    cfg = s.controller if cfg is None else cfg
    return cfg.with_model(s.vehicle) if s.model == "exact" else cfg


def controller_airframe(s: Scenario) -> VehicleParams:
    """The airframe the controller is built on: the true vehicle ``s.vehicle`` itself, of which the
    controller reads only gravity, the mixer geometry (l, C_T, C_M of eq 4) and the rotor limits; its mass
    and inertia are the controller config's model (m_hat, J_hat), never this vehicle's
    (``control.params.controller_row``)."""
    return s.vehicle

