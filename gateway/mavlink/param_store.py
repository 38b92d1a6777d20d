"""Parameter store for the MAVLink parameter protocol (pure, no I/O).

Every parameter has a type (MAV_PARAM_TYPE REAL32 or INT32), a range and an ``apply`` callback; a
PARAM_SET that is non-finite, out of range, not an integer for an INT32, or refused by its callback
changes nothing and returns the reason. Values on the wire (PARAM_VALUE.param_value, a float) are
encoded PX4's way (INT32 bytes reinterpreted, capability PARAM_ENCODE_BYTEWISE) or ArduPilot's way
(numeric cast, PARAM_ENCODE_C_CAST).

Names: flight settings use PX4's names in SI units (for both identities); the controller's
parameters (paper eqs 5-27: alpha, omega, gamma, K_1, K_2, Q, m_hat, J_hat) are ``QD_*``.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass, replace

MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9


class ParamError(ValueError):
    """A parameter value or name that cannot be accepted (message says why)."""


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name (<= 16 chars), default, inclusive range, MAV_PARAM_TYPE, description."""

    name: str
    default: float
    min: float
    max: float
    kind: int = MAV_PARAM_TYPE_REAL32
    doc: str = ""
    choices: tuple[int, ...] | None = None


def encode_value(value: float, kind: int, bytewise: bool) -> float:
    """Value -> PARAM_VALUE.param_value float."""
    if kind == MAV_PARAM_TYPE_INT32 and bytewise:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_value(wire: float, kind: int, bytewise: bool) -> float:
    """PARAM_SET.param_value float -> value (NaN and Inf pass through, for validation to refuse)."""
    if kind == MAV_PARAM_TYPE_INT32 and bytewise:
        return float(struct.unpack("<i", struct.pack("<f", wire))[0])
    return float(wire)


class ParamStore:
    """Ordered parameter set with validation and change callbacks."""

    def __init__(self) -> None:
        self._specs: dict[str, ParamSpec] = {}
        self._values: dict[str, float] = {}
        self._apply: dict[str, Callable[[str, float], None]] = {}
        self._order: list[str] = []

    def add(self, spec: ParamSpec, apply: Callable[[str, float], None], value: float | None = None) -> None:
        """Register ``spec``; ``apply(name, value)`` is called on every accepted change (may raise
        ``ValueError`` to refuse it)."""
        if len(spec.name) > 16 or not spec.name:
            raise ParamError(f"parameter name {spec.name!r} must be 1..16 characters")
        if spec.name in self._specs:
            raise ParamError(f"parameter {spec.name} defined twice")
        self._specs[spec.name] = spec
        self._values[spec.name] = float(spec.default if value is None else value)
        self._apply[spec.name] = apply
        self._order.append(spec.name)

    def __len__(self) -> int:
        return len(self._order)

    def names(self) -> list[str]:
        return list(self._order)

    def index(self, name: str) -> int:
        return self._order.index(name)

    def spec(self, name: str) -> ParamSpec:
        try:
            return self._specs[name]
        except KeyError:
            raise ParamError(f"unknown parameter {name!r}") from None

    def get(self, name: str) -> float:
        self.spec(name)
        return self._values[name]

    def by_index(self, i: int) -> tuple[str, float]:
        if not 0 <= i < len(self._order):
            raise ParamError(f"parameter index {i} out of range 0..{len(self._order) - 1}")
        name = self._order[i]
        return name, self._values[name]

    def validate(self, name: str, value: float) -> float:
        """The value as stored, or ``ParamError`` saying what is wrong."""
        spec = self.spec(name)
        if not isinstance(value, int | float) or isinstance(value, bool) or not math.isfinite(value):
            raise ParamError(f"{name}: value must be finite, got {value}")
        if spec.kind == MAV_PARAM_TYPE_INT32 and value != int(value):
            raise ParamError(f"{name}: integer expected, got {value}")
        if not spec.min <= value <= spec.max:
            raise ParamError(f"{name}: {value:g} outside [{spec.min:g}, {spec.max:g}]")
        if spec.choices is not None and int(value) not in spec.choices:
            raise ParamError(f"{name}: {value:g} not one of {spec.choices}")
        return float(value)

    def set(self, name: str, value: float) -> float:
        """Validate, apply, store; returns the stored value. On any error nothing changes."""
        v = self.validate(name, value)
        try:
            self._apply[name](name, v)
        except ValueError as exc:
            raise ParamError(f"{name}: refused: {exc}") from None
        self._values[name] = v
        return v


# ---------------------------------------------------------------- flight settings (PX4 names, SI units)
FLIGHT_PARAMS: tuple[tuple[ParamSpec, str], ...] = (
    (ParamSpec("MIS_TAKEOFF_ALT", 2.5, 0.5, 100.0, doc="takeoff height above home [m]"), "takeoff_alt_m"),
    (ParamSpec("COM_OF_LOSS_T", 1.0, 0.1, 60.0, doc="offboard loss timeout [s]"), "offboard_loss_timeout_s"),
    (ParamSpec("MPC_LAND_SPEED", 0.7, 0.1, 3.0, doc="landing descent speed [m/s]"), "land_speed_m_s"),
    (ParamSpec("RTL_RETURN_ALT", 10.0, 1.0, 500.0, doc="RTL height above home [m]"), "rtl_alt_m"),
    (
        ParamSpec("COM_DISARM_LAND", 2.0, 0.0, 20.0, doc="disarm delay after landing [s]"),
        "disarm_after_land_s",
    ),
    (
        ParamSpec("COM_DISARM_PRFLT", 10.0, 0.0, 60.0, doc="disarm if no takeoff [s], 0 off"),
        "disarm_preflight_s",
    ),
    (
        ParamSpec("GF_MAX_HOR_DIST", 200.0, 0.0, 1e5, doc="geofence radius about home [m], 0 off"),
        "fence_radius_m",
    ),
    (
        ParamSpec("GF_MAX_VER_DIST", 100.0, 0.0, 1e4, doc="geofence height above home [m], 0 off"),
        "fence_alt_max_m",
    ),
    (
        ParamSpec(
            "GF_ACTION",
            3,
            0,
            5,
            MAV_PARAM_TYPE_INT32,
            "0 none 1 warn 2 hold 3 RTL 5 land",
            choices=(0, 1, 2, 3, 5),
        ),
        "fence_action",
    ),
    (ParamSpec("NAV_ACC_RAD", 0.5, 0.05, 10.0, doc="acceptance radius [m]"), "acceptance_radius_m"),
    (
        ParamSpec("GUID_TIMEOUT", 3.0, 0.1, 60.0, doc="GUIDED velocity target timeout [s]"),
        "guided_velocity_timeout_s",
    ),
)
LIMIT_PARAMS: tuple[tuple[ParamSpec, str], ...] = (
    (ParamSpec("MPC_XY_VEL_MAX", 3.0, 0.1, 20.0, doc="shaper horizontal speed [m/s]"), "v_xy_max_m_s"),
    (ParamSpec("MPC_Z_VEL_MAX_UP", 2.0, 0.1, 10.0, doc="shaper climb speed [m/s]"), "v_up_max_m_s"),
    (ParamSpec("MPC_Z_VEL_MAX_DN", 1.0, 0.1, 10.0, doc="shaper descent speed [m/s]"), "v_down_max_m_s"),
    (ParamSpec("MPC_ACC_HOR_MAX", 2.0, 0.1, 20.0, doc="shaper horizontal accel [m/s^2]"), "a_xy_max_m_s2"),
    (ParamSpec("MPC_ACC_VERT_MAX", 2.0, 0.1, 20.0, doc="shaper vertical accel [m/s^2]"), "a_z_max_m_s2"),
    (ParamSpec("QD_SHAPE_BW", 2.0, 0.1, 20.0, doc="shaper bandwidth c [rad/s]"), "bandwidth_rad_s"),
    (ParamSpec("QD_YAWRATE_MAX", 0.3, 0.05, 10.0, doc="shaper yaw rate [rad/s]"), "yaw_rate_max_rad_s"),
)


def bind_flight_settings(store: ParamStore, manager) -> None:
    """Expose the flight manager's settings (and shaper limits) as parameters, written live."""

    def apply_setting(name: str, value: float) -> None:
        attr = dict((s.name, a) for s, a in FLIGHT_PARAMS)[name]
        cur = getattr(manager.settings, attr)
        setattr(manager.settings, attr, type(cur)(value))

    def apply_limit(name: str, value: float) -> None:
        attr = dict((s.name, a) for s, a in LIMIT_PARAMS)[name]
        manager.set_limits(replace(manager.settings.limits, **{attr: value}))

    for spec, attr in FLIGHT_PARAMS:
        store.add(spec, apply_setting, getattr(manager.settings, attr))
    for spec, attr in LIMIT_PARAMS:
        store.add(spec, apply_limit, getattr(manager.settings.limits, attr))


# ---------------------------------------------------------------- controller (paper eqs 5-27)
_AXES = ("X", "Y", "Z")


def controller_param_specs(cfg) -> list[tuple[ParamSpec, float]]:
    """(spec, current value) for each tunable of a ``ControllerConfig`` (position loop ``QD_P_*``,
    attitude loop ``QD_A_*``, nominal model ``QD_M_HAT``, ``QD_J_HAT_*``). Ranges as the config loader's."""
    out: list[tuple[ParamSpec, float]] = [
        (ParamSpec("QD_M_HAT", 1.0, 1e-3, 100.0, doc="nominal mass m_hat [kg], eq (5)"), cfg.m_hat_kg)
    ]
    for i, ax in enumerate(_AXES):
        out.append(
            (
                ParamSpec(f"QD_J_HAT_{ax}", 0.01, 1e-6, 10.0, doc="nominal inertia [kg m^2]"),
                cfg.j_hat_kg_m2[i],
            )
        )
    for tag, g in (("P", cfg.position), ("A", cfg.attitude)):
        out.append((ParamSpec(f"QD_{tag}_ALPHA", 2.0, 0.0, 1e3, doc="alpha, eq (14)/(26)"), g.alpha))
        out.append((ParamSpec(f"QD_{tag}_OMEGA", 0.05, 1e-6, 1e3, doc="omega, eq (14)/(26)"), g.omega))
        out.append((ParamSpec(f"QD_{tag}_GAMMA", 0.01, 1e-6, 1e3, doc="gamma, eq (15)/(27)"), g.gamma))
        for i, ax in enumerate(_AXES):
            out.append((ParamSpec(f"QD_{tag}_K1_{ax}", 1.0, 1e-3, 1e4, doc="K_1 diagonal"), g.k1[i]))
        for i, ax in enumerate(_AXES):
            out.append((ParamSpec(f"QD_{tag}_K2_{ax}", 1.0, 1e-3, 1e4, doc="K_2 diagonal"), g.k2[i]))
        for i in range(6):
            out.append((ParamSpec(f"QD_{tag}_Q{i + 1}", 1.0, 1e-6, 1e4, doc="Q diagonal, eq (13)/(25)"), g.q[i]))
    return out


def controller_with(cfg, name: str, value: float):
    """A copy of ``cfg`` with controller parameter ``name`` set to ``value`` (pure)."""
    if name == "QD_M_HAT":
        return replace(cfg, m_hat_kg=value)
    if name.startswith("QD_J_HAT_"):
        j = list(cfg.j_hat_kg_m2)
        j[_AXES.index(name[-1])] = value
        return replace(cfg, j_hat_kg_m2=tuple(j))
    tag, field = name[3], name[5:]
    loop_name = {"P": "position", "A": "attitude"}[tag]
    g = getattr(cfg, loop_name)
    if field in ("ALPHA", "OMEGA", "GAMMA"):
        g = replace(g, **{field.lower(): value})
    elif field[:2] in ("K1", "K2"):
        vec = list(getattr(g, field[:2].lower()))
        vec[_AXES.index(field[-1])] = value
        g = replace(g, **{field[:2].lower(): tuple(vec)})
    elif field.startswith("Q"):
        vec = list(g.q)
        vec[int(field[1:]) - 1] = value
        g = replace(g, q=tuple(vec))
    else:
        raise ParamError(f"unknown controller parameter {name}")
    return replace(cfg, **{loop_name: g})


def bind_controller(store: ParamStore, get_cfg: Callable[[], object], set_cfg: Callable[[object], None]) -> None:
    """Expose a controller configuration as ``QD_*`` parameters; a change builds the new config with
    :func:`controller_with` and hands it to ``set_cfg`` (e.g. ``Controller.set_config``, live)."""

    def apply(name: str, value: float) -> None:
        set_cfg(controller_with(get_cfg(), name, value))

    for spec, value in controller_param_specs(get_cfg()):
        store.add(spec, apply, value)
