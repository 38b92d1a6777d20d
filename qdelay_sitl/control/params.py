"""Controller configuration -> flat parameter row (``layout.py``), with P from the Lyapunov equation.

A controller TOML (``configs/controllers/*.toml``) looks like::

    kind = "adaptive"            # adaptive | nominal | lee
    h_max_s = 0.8                # the delay bound (the paper's premise); fixed delays below must not exceed it
    m_hat_kg = 1.0               # nominal mass m_hat (eq 5)
    j_hat_kg_m2 = [0.01, 0.01, 0.01]   # nominal inertia J_hat (eq 19), diagonal
    c_hat = 0.0                  # nominal Coriolis matrix C_hat (eq 19), a number (times I) or 3x3 rows,
                                 # or "rigid_body": C_hat(w) w = w x (J_hat w), the plant's own term
    thrust = "projection"        # u1 = tau_p . (R e3) | "norm": u1 = |tau_p|
    desired_rates = "zero"       # "zero" | "finite_difference" (w_d, w_d_dot from R_d)
    desired_rates_filter_s = 0.05
    [position]                   # eqs (5)-(15)
    k1 = [1, 1, 1]               # K_1p (diagonal)
    k2 = [1, 1, 1]               # K_2p
    q = [1, 1, 1, 1, 1, 1]       # Q_p (diagonal) of A_p^T P_p + P_p A_p = -Q_p
    alpha = 2.0                  # alpha_p (> 1 in the proof, case 1)
    omega = 0.05                 # boundary-layer width omega_p
    gamma = 0.01                 # floor gamma_p
    adapt_rate = 1.0             # extension: rate on the +|s| branch; 1 = eq (15)
    adapt_rate_down = -1.0       # extension: rate on the -|s| branch; -1 = same as adapt_rate (eq 15)
    k_hat0 = 0.01                # initial k_hat_p
    k_hat_max = 1.0              # extension: projection bound, k_hat_p never above it; absent = eq (15)
    [attitude]                   # eqs (16)-(27), same keys
    [estimator]                  # extension (not in the paper): m_hat of eq (5) estimated, laws.mass_estimate
    kind = "off"                 # "off" (the paper's eq 5) | "thrust_ratio"
    filter_s = 2.0               # low-pass time constant T [s] of both filtered signals
    mass_min_kg = 0.5            # projection bounds of the estimate [kg]
    mass_max_kg = 5.0
    apply_filter_s = 0.0         # second low-pass [s] between the estimate and eq (5) (0: none)
    filter_ramp_s = 0.0          # > 0: T grows linearly from filter_start_s to filter_s over this long [s]
    filter_start_s = 0.15        # T at the estimator's first step [s] (with filter_ramp_s > 0)
    regressor_delay_s = 0.4      # regressor = the command sent this long ago, a fixed delay (absent: the
                                 # command in force by the measured delay with the predictor on, else the one sent)
    disturbance_gain = 0.0       # fraction of the specific force the mass estimate leaves unexplained (a filtered
                                 # disturbance estimate) cancelled in eq (5); 0: none
    disturbance_max_m_s2 = 2.0   # bound of that cancellation per axis [m/s^2]
    [predictor]                  # extension (not in the paper): delay-compensating predictor, predictor.py
    kind = "off"                 # "off" | "double_integrator" (outer loop, adaptive only, measured delay)
                                 # | "fixed_horizon" (the same at horizon_s: no measured delay reaches it)
    horizon_s = 0.0              # the fixed horizon of "fixed_horizon" [s]
    measured_weight = 1.0        # "double_integrator": horizon = (1 - w) horizon_s + w * told delay (1: told)
    max_delay_s = 1.5            # the measured delay echo is clipped to this [s]
    gain_delay_s = 0.0           # feedback scaled by 1 / (1 + (h / gain_delay_s)^2) at horizon h (0: none)
    echo_filter_s = 0.2          # low-pass [s] on the measured delay echo (0: the raw echo)
    [motor_predictor]            # extension (not in the paper): full split (delay on the motor commands),
    kind = "off"                 # "off" | "measured" (horizon from the plant's echo of the motor command's age)
                                 # | "fixed_horizon" (at horizon_s: no measured delay reaches it); motor_predictor.py
    horizon_s = 0.0              # the fixed horizon [s]; "measured": blended with it by measured_weight
    measured_weight = 1.0        # "measured": horizon = (1 - w) horizon_s + w * told age
    max_delay_s = 1.5            # the told age is clipped to this [s]
    echo_filter_s = 0.2          # low-pass [s] on the told age
    [gain_adaptation]            # extension: response-driven feedback reduction (gain_adapt.py; keys: extensions.py)
    [lee]                        # baseline gains (force per metre, etc.)
    kx = 4.0
    kv = 2.8
    kr = 1.0
    kw = 0.14
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from qdelay_sitl.control.extensions import (
    PREDICTORS,
    EstimatorConfig,
    GainAdaptationConfig,
    MotorPredictorConfig,
    PredictorConfig,
    estimator_config,
    estimator_row,
    gain_adaptation_config,
    gain_adaptation_row,
    motor_predictor_config,
    motor_predictor_row,
    predictor_config,
)
from qdelay_sitl.control.layout import (
    CP_ALPHA_P,
    CP_ALPHA_Q,
    CP_BTPP,
    CP_BTPQ,
    CP_CHAT,
    CP_CHAT_MODE,
    CP_DIM,
    CP_DT,
    CP_G,
    CP_GAMMA_P,
    CP_GAMMA_Q,
    CP_JHAT,
    CP_K0_P,
    CP_K0_Q,
    CP_K1P,
    CP_K1Q,
    CP_K2P,
    CP_K2Q,
    CP_KIND,
    CP_KMAX_P,
    CP_KMAX_Q,
    CP_LEE_KR,
    CP_LEE_KV,
    CP_LEE_KW,
    CP_LEE_KX,
    CP_MHAT,
    CP_MIX,
    CP_MIXINV,
    CP_OMEGA_P,
    CP_OMEGA_Q,
    CP_PRED_BLEND,
    CP_PRED_H0,
    CP_PRED_HFIX,
    CP_PRED_HMAX,
    CP_PRED_HTAU,
    CP_PRED_MODE,
    CP_RATE_DOWN_P,
    CP_RATE_DOWN_Q,
    CP_RATE_P,
    CP_RATE_Q,
    CP_RATES_MODE,
    CP_RATES_TAU,
    CP_THRUST_MODE,
    CP_WMAX,
    CP_WMIN,
    KIND_CODES,
    PRED_RING_LEN,
)
from qdelay_sitl.control.lyapunov import lyapunov_p
from qdelay_sitl.model.airframe import VehicleParams, vehicle_mixer
from qdelay_sitl.strict import Section, load_toml

KINDS = tuple(KIND_CODES)


@dataclass(frozen=True)
class LoopGains:
    """Gains of one loop (position or attitude) of the adaptive controller."""

    k1: tuple[float, float, float]
    k2: tuple[float, float, float]
    q: tuple[float, ...]
    alpha: float
    omega: float
    gamma: float
    adapt_rate: float
    adapt_rate_down: float
    k_hat0: float
    k_hat_max: float = math.inf  # projection bound of k_hat (extension; inf: the paper's law)

    def btp(self) -> np.ndarray:
        """B^T P (3x6): the rows of P that give s = B^T P e (eq 13 / 25)."""
        return lyapunov_p(np.array(self.k1), np.array(self.k2), np.array(self.q))[3:6, :]


@dataclass(frozen=True)
class ControllerConfig:
    """Everything a controller needs besides the vehicle geometry; see the module docstring."""

    kind: str
    m_hat_kg: float
    j_hat_kg_m2: tuple[float, float, float]
    c_hat: tuple[float, ...]  # 9, row major (unused when c_hat_rigid_body)
    thrust: str
    desired_rates: str
    desired_rates_filter_s: float
    position: LoopGains
    attitude: LoopGains
    lee_kx: float
    lee_kv: float
    lee_kr: float
    lee_kw: float
    source: str = "<defaults>"
    c_hat_rigid_body: bool = False
    estimator: EstimatorConfig = EstimatorConfig()
    predictor: PredictorConfig = PredictorConfig()
    h_max_s: float | None = None  # the delay bound the controller is designed for (the paper's premise)
    motor_predictor: MotorPredictorConfig = MotorPredictorConfig()
    gain_adaptation: GainAdaptationConfig = GainAdaptationConfig()  # [gain_adaptation], control/gain_adapt.py

    @property
    def delay_info(self) -> str:
        """What this controller is told about the delay: ``"none"`` (the baselines, the literal paper file),
        ``"bound"`` (only ``h_max_s`` and fixed delays derived from it) or ``"measured"`` (the plant's echo
        or an estimate reaches the predictor and the estimator's regressor)."""
        if self.kind != "adaptive":
            return "none"
        if self.predictor.kind == "double_integrator" or self.motor_predictor.kind == "measured":
            return "measured"
        if self.h_max_s is not None or "fixed_horizon" in (self.predictor.kind, self.motor_predictor.kind) or \
                self.estimator.regressor_delay_s >= 0:
            return "bound"
        return "none"

    def with_kind(self, kind: str) -> ControllerConfig:
        from dataclasses import replace

        if kind not in KINDS:
            raise ValueError(f"controller kind must be one of {KINDS}, got {kind!r}")
        return replace(self, kind=kind)

    def with_model(self, vehicle: VehicleParams) -> ControllerConfig:
        """This controller with the plant's own model: m_hat = m, J_hat = J, C_hat(w) w = w x J w (the
        paper's "exact dynamic parameters")."""
        from dataclasses import replace

        return replace(
            self, m_hat_kg=vehicle.mass_kg, j_hat_kg_m2=tuple(vehicle.inertia_kg_m2), c_hat=(0.0,) * 9,
            c_hat_rigid_body=True,
        )

    def as_dict(self) -> dict:
        """Flat, human-readable parameter set (for reports and MAVLink parameters)."""
        d = {
            "kind": self.kind,
            "m_hat_kg": self.m_hat_kg,
            "j_hat_kg_m2": list(self.j_hat_kg_m2),
            "c_hat": "rigid_body" if self.c_hat_rigid_body else list(self.c_hat),
            "thrust": self.thrust,
            "desired_rates": self.desired_rates,
        }
        for name, g in (("position", self.position), ("attitude", self.attitude)):
            for k, v in g.__dict__.items():
                d[f"{name}.{k}"] = list(v) if isinstance(v, tuple) else v
        for k, v in self.estimator.__dict__.items():
            if not (k.startswith("filter_") and k != "filter_s" and self.estimator.filter_ramp_s == 0.0):
                d[f"estimator.{k}"] = v  # the growing filter's keys only where it is on (the other files as before)
        d.update({f"predictor.{k}": v for k, v in self.predictor.__dict__.items()})
        if self.motor_predictor.kind != "off":  # absent when off: the files without it list what they did before
            for k, v in self.motor_predictor.__dict__.items():
                mp = self.motor_predictor
                if not ((k.startswith("attitude_integral") and mp.attitude_integral == 0.0)
                        or (k.startswith(("check_", "delay_check")) and mp.delay_check == "off")):
                    d[f"motor_predictor.{k}"] = v  # the integral's and the check's keys only where they are on
        if self.gain_adaptation.kind != "off":  # absent when off: the other files list what they did before
            d.update({f"gain_adaptation.{k}": v for k, v in self.gain_adaptation.__dict__.items()})
        d.update(lee_kx=self.lee_kx, lee_kv=self.lee_kv, lee_kr=self.lee_kr, lee_kw=self.lee_kw)
        d.update(h_max_s=self.h_max_s, delay_info=self.delay_info)
        return d


def _loop(sec: Section) -> LoopGains:
    g = LoopGains(
        k1=sec.vector("k1", 3, 1.0, min=0.0, min_exclusive=True),
        k2=sec.vector("k2", 3, 1.0, min=0.0, min_exclusive=True),
        q=sec.vector("q", 6, 1.0, min=0.0, min_exclusive=True),
        alpha=sec.number("alpha", 2.0, min=0.0),
        omega=sec.number("omega", 0.05, min=0.0, min_exclusive=True),
        gamma=sec.number("gamma", 0.01, min=0.0, min_exclusive=True),
        adapt_rate=sec.number("adapt_rate", 1.0, min=0.0),
        adapt_rate_down=sec.number("adapt_rate_down", -1.0, min=-1.0),
        k_hat0=sec.number("k_hat0", 0.01, min=0.0),
        k_hat_max=sec.number("k_hat_max", min=0.0, min_exclusive=True) if sec.has("k_hat_max") else math.inf,
    )
    if g.k_hat_max < g.k_hat0:
        raise sec.error("k_hat_max", f"must be >= k_hat0 ({g.k_hat0:g}), got {g.k_hat_max:g}")
    sec.done()
    return g


def _is_number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _c_hat(sec: Section) -> tuple[tuple[float, ...], bool]:
    """``c_hat``: a number (times I), 3 rows of 3 numbers or ``"rigid_body"``; finite. Returns the 9 values
    (row major) and whether it is the rigid-body term."""
    c_raw = sec.raw("c_hat", 0.0)
    rigid = c_raw == "rigid_body"
    if rigid:
        c_hat = (0.0,) * 9
    elif isinstance(c_raw, int | float) and not isinstance(c_raw, bool):
        c_hat = tuple(float(c_raw) * v for v in np.eye(3).ravel())
    elif isinstance(c_raw, list) and len(c_raw) == 3 and all(
            isinstance(r, list) and len(r) == 3 and all(_is_number(v) for v in r) for r in c_raw):
        c_hat = tuple(float(v) for r in c_raw for v in r)
    else:
        raise sec.error("c_hat", f"expected a number, 3 rows of 3 numbers or \"rigid_body\", got {c_raw!r}")
    if not all(math.isfinite(v) for v in c_hat):
        raise sec.error("c_hat", f"must be finite, got {c_raw!r}")
    return c_hat, rigid


def controller_config_from_dict(data: dict, file: str | Path = "<config>") -> ControllerConfig:
    """Parse a controller table (see module docstring); raises ``ConfigError`` naming file and key."""
    sec = Section(data, file)
    kind = sec.string("kind", "adaptive", choices=KINDS)
    c_hat, rigid = _c_hat(sec)
    est = estimator_config(sec.table("estimator"))
    pred = predictor_config(sec.table("predictor"))
    mpred = motor_predictor_config(sec.table("motor_predictor"))
    gain_ad = gain_adaptation_config(sec.table("gain_adaptation"))
    h_max = sec.number("h_max_s", min=0.0, min_exclusive=True) if sec.has("h_max_s") else None
    if h_max is not None:
        for tab, key, v in (("predictor", "horizon_s", pred.horizon_s), ("estimator", "regressor_delay_s",
                                                                         est.regressor_delay_s),
                            ("motor_predictor", "horizon_s", mpred.horizon_s),
                            ("gain_adaptation", "regressor_delay_floor_s", gain_ad.regressor_delay_floor_s)):
            if v > h_max:
                raise sec.table(tab).error(key, f"must be <= h_max_s ({h_max:g}), got {v:g}")
    lee = sec.table("lee")
    cfg = ControllerConfig(
        kind=kind,
        m_hat_kg=sec.number("m_hat_kg", 1.0, min=0.0, min_exclusive=True),
        j_hat_kg_m2=sec.vector("j_hat_kg_m2", 3, 0.01, min=0.0, min_exclusive=True),
        c_hat=c_hat,
        thrust=sec.string("thrust", "projection", choices=("projection", "norm")),
        desired_rates=sec.string("desired_rates", "zero", choices=("zero", "finite_difference")),
        desired_rates_filter_s=sec.number("desired_rates_filter_s", 0.05, min=0.0),
        position=_loop(sec.table("position")),
        attitude=_loop(sec.table("attitude")),
        lee_kx=lee.number("kx", 4.0, min=0.0),
        lee_kv=lee.number("kv", 2.8, min=0.0),
        lee_kr=lee.number("kr", 1.0, min=0.0),
        lee_kw=lee.number("kw", 0.14, min=0.0),
        source=str(file),
        c_hat_rigid_body=rigid,
        estimator=est,
        predictor=pred,
        h_max_s=h_max,
        motor_predictor=mpred,
        gain_adaptation=gain_ad,
    )
    lee.done()
    sec.done()
    return cfg


def load_controller_config(path: str | Path) -> ControllerConfig:
    return controller_config_from_dict(load_toml(path), path)


def controller_row(cfg: ControllerConfig, vehicle_nominal: VehicleParams, control_dt_s: float) -> np.ndarray:
    """The flat parameter row for the numba kernels.

    ``vehicle_nominal`` supplies what the controller knows of the airframe: gravity, mixer geometry
    (l, C_T, C_M of eq 4) and rotor limits. Mass and inertia come from ``cfg`` (m_hat, J_hat), never
    from the true vehicle.
    """
    cp = np.zeros(CP_DIM)
    cp[CP_KIND] = KIND_CODES[cfg.kind]
    cp[CP_DT] = control_dt_s
    cp[CP_G] = vehicle_nominal.gravity_m_s2
    cp[CP_MHAT] = cfg.m_hat_kg
    cp[CP_JHAT : CP_JHAT + 3] = cfg.j_hat_kg_m2
    cp[CP_CHAT : CP_CHAT + 9] = cfg.c_hat
    cp[CP_CHAT_MODE] = 1.0 if cfg.c_hat_rigid_body else 0.0
    estimator_row(cp, cfg.estimator)
    cp[CP_PRED_HFIX] = cfg.predictor.horizon_s
    cp[CP_PRED_BLEND] = cfg.predictor.measured_weight
    # the baselines (nominal, lee) are told nothing about the delay: no predictor, no reference preview
    cp[CP_PRED_MODE] = float(PREDICTORS.index(cfg.predictor.kind)) if cfg.kind == "adaptive" else 0.0
    ring_s = max(cfg.predictor.max_delay_s if cfg.predictor.kind != "off" else 0.0, cfg.estimator.regressor_delay_s)
    if ring_s / control_dt_s > PRED_RING_LEN - 2:
        raise ValueError(
            f"predictor.max_delay_s / estimator.regressor_delay_s = {ring_s:g} s needs more than the "
            f"{PRED_RING_LEN - 2} "
            f"commands the predictor ring keeps at a {control_dt_s:g} s control period"
        )
    cp[CP_PRED_HMAX] = cfg.predictor.max_delay_s
    motor_predictor_row(cp, cfg.motor_predictor, cfg.kind == "adaptive", control_dt_s)
    gain_adaptation_row(cp, cfg.gain_adaptation, cfg.kind == "adaptive")
    cp[CP_PRED_H0] = cfg.predictor.gain_delay_s
    cp[CP_PRED_HTAU] = cfg.predictor.echo_filter_s
    for base, g in (
        ((CP_K1P, CP_K2P, CP_BTPP, CP_ALPHA_P, CP_OMEGA_P, CP_GAMMA_P, CP_RATE_P, CP_K0_P, CP_RATE_DOWN_P,
          CP_KMAX_P), cfg.position),
        ((CP_K1Q, CP_K2Q, CP_BTPQ, CP_ALPHA_Q, CP_OMEGA_Q, CP_GAMMA_Q, CP_RATE_Q, CP_K0_Q, CP_RATE_DOWN_Q,
          CP_KMAX_Q), cfg.attitude),
    ):
        k1, k2, btp, alpha, omega, gamma, rate, k0, rate_down, k_max = base
        cp[rate_down] = g.adapt_rate_down
        cp[k_max] = g.k_hat_max
        cp[k1 : k1 + 3] = g.k1
        cp[k2 : k2 + 3] = g.k2
        cp[btp : btp + 18] = g.btp().ravel()
        cp[alpha], cp[omega], cp[gamma], cp[rate], cp[k0] = g.alpha, g.omega, g.gamma, g.adapt_rate, g.k_hat0
    cp[CP_THRUST_MODE] = 0.0 if cfg.thrust == "projection" else 1.0
    cp[CP_RATES_MODE] = 0.0 if cfg.desired_rates == "zero" else 1.0
    cp[CP_RATES_TAU] = cfg.desired_rates_filter_s
    cp[CP_LEE_KX], cp[CP_LEE_KV], cp[CP_LEE_KR], cp[CP_LEE_KW] = cfg.lee_kx, cfg.lee_kv, cfg.lee_kr, cfg.lee_kw
    cp[CP_MIXINV : CP_MIXINV + 16] = np.linalg.inv(vehicle_mixer(vehicle_nominal)).ravel()
    cp[CP_MIX : CP_MIX + 16] = vehicle_mixer(vehicle_nominal).ravel()
    cp[CP_WMIN] = vehicle_nominal.rotor_speed_min_rad_s
    cp[CP_WMAX] = vehicle_nominal.rotor_speed_max_rad_s
    return cp
