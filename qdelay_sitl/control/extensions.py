"""The extensions' config tables (``[estimator]``, ``[predictor]``, ``[motor_predictor]`` of a controller TOML;
``params.py`` documents every key): dataclasses and their strict parsing."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qdelay_sitl.control.layout import (
    CP_DCHK_BIAS_DB,
    CP_DCHK_FIT,
    CP_DCHK_MEMORY,
    CP_DCHK_MODE,
    CP_DCHK_SCALE_DB,
    CP_DCHK_STEADY,
    CP_DCHK_STEP,
    CP_DCHK_WARMUP,
    CP_DOB_GAIN,
    CP_DOB_MAX,
    CP_EST_APPLY_TAU,
    CP_EST_DELAY,
    CP_EST_MMAX,
    CP_EST_MMIN,
    CP_EST_MODE,
    CP_EST_RAMP,
    CP_EST_T0,
    CP_EST_TAU,
    CP_GA_DOWN,
    CP_GA_EST_DELAY,
    CP_GA_K1F,
    CP_GA_K2F,
    CP_GA_MODE,
    CP_GA_RHO0,
    CP_GA_SIGMA,
    CP_GA_TE,
    CP_GA_THP,
    CP_GA_UP,
    CP_JEST_APPLY,
    CP_JEST_FAST,
    CP_JEST_MAX,
    CP_JEST_MEMORY,
    CP_JEST_MODE,
    CP_JEST_SLOW,
    CP_KI_Q,
    CP_KI_QMAX,
    CP_MPRED_BLEND,
    CP_MPRED_HFIX,
    CP_MPRED_HMAX,
    CP_MPRED_HTAU,
    CP_MPRED_MODE,
    DCHK_CANDIDATES,
    PRED_RING_LEN,
)
from qdelay_sitl.strict import Section

ESTIMATORS = ("off", "thrust_ratio")
PREDICTORS = ("off", "double_integrator", "fixed_horizon")
MOTOR_PREDICTORS = ("off", "measured", "fixed_horizon")
INERTIA_ESTIMATES = ("off", "band_pass")
DELAY_CHECKS = ("off", "rates")
GAIN_ADAPTATIONS = ("off", "ringing")
CHECK_WHILE_CHANGING = ("as_told", "landing_offset", "affine_fit")


@dataclass(frozen=True)
class EstimatorConfig:
    """The thrust-to-acceleration mass estimate (``laws.mass_estimate``), an extension of eq (5)."""

    kind: str = "off"
    filter_s: float = 2.0
    mass_min_kg: float = 0.5
    mass_max_kg: float = 5.0
    apply_filter_s: float = 0.0
    regressor_delay_s: float = -1.0  # >= 0: regressor = the command sent this long ago (fixed); < 0: measured
    disturbance_gain: float = 0.0  # fraction of the unexplained specific force cancelled in eq (5)
    disturbance_max_m_s2: float = 2.0  # bound of that cancellation per axis
    # > 0: the filter time constant grows linearly from filter_start_s to filter_s over this time [s] after the
    # estimator's first step (fast while the commands still sit near the trim, slow and delay-robust after)
    filter_ramp_s: float = 0.0
    filter_start_s: float = 0.0


@dataclass(frozen=True)
class PredictorConfig:
    """The delay-compensating predictor of the outer loop (``control/predictor.py``), an extension."""

    kind: str = "off"
    max_delay_s: float = 1.5
    gain_delay_s: float = 0.0
    echo_filter_s: float = 0.2
    horizon_s: float = 0.0  # the fixed horizon of kind "fixed_horizon" [s] (told no delay, only its bound)
    measured_weight: float = 1.0  # double_integrator: horizon = (1 - w) horizon_s + w * the told delay


def estimator_config(est_sec: Section) -> EstimatorConfig:
    """The ``[estimator]`` table (every key checked)."""
    est = EstimatorConfig(
        kind=est_sec.string("kind", "off", choices=ESTIMATORS),
        filter_s=est_sec.number("filter_s", 2.0, min=0.0, min_exclusive=True),
        mass_min_kg=est_sec.number("mass_min_kg", 0.5, min=0.0, min_exclusive=True),
        mass_max_kg=est_sec.number("mass_max_kg", 5.0, min=0.0, min_exclusive=True),
        apply_filter_s=est_sec.number("apply_filter_s", 0.0, min=0.0),
        regressor_delay_s=est_sec.number("regressor_delay_s", -1.0, min=0.0) if est_sec.has("regressor_delay_s")
        else -1.0,
        disturbance_gain=est_sec.number("disturbance_gain", 0.0, min=0.0, max=1.0),
        disturbance_max_m_s2=est_sec.number("disturbance_max_m_s2", 2.0, min=0.0),
        filter_ramp_s=est_sec.number("filter_ramp_s", 0.0, min=0.0),
        filter_start_s=est_sec.number("filter_start_s", 0.0, min=0.0),
    )
    est_sec.done()
    if est.mass_min_kg >= est.mass_max_kg:
        raise est_sec.error("mass_min_kg", "must be below mass_max_kg")
    if est.filter_ramp_s > 0.0 and not 0.0 < est.filter_start_s <= est.filter_s:
        raise est_sec.error("filter_start_s", f"must be in (0, filter_s = {est.filter_s:g}] with filter_ramp_s > 0, "
                            f"got {est.filter_start_s:g}")
    return est


def estimator_row(cp: np.ndarray, est: EstimatorConfig) -> None:
    """Write ``est`` into the parameter row ``cp`` (``laws.mass_estimate`` reads it)."""
    cp[CP_EST_MODE] = float(ESTIMATORS.index(est.kind))
    cp[CP_EST_TAU], cp[CP_EST_MMIN], cp[CP_EST_MMAX] = est.filter_s, est.mass_min_kg, est.mass_max_kg
    cp[CP_EST_APPLY_TAU], cp[CP_EST_DELAY] = est.apply_filter_s, est.regressor_delay_s
    cp[CP_DOB_GAIN], cp[CP_DOB_MAX] = est.disturbance_gain, est.disturbance_max_m_s2
    cp[CP_EST_T0], cp[CP_EST_RAMP] = est.filter_start_s, est.filter_ramp_s


def predictor_config(pred_sec: Section) -> PredictorConfig:
    """The ``[predictor]`` table (every key checked)."""
    pred = PredictorConfig(
        kind=pred_sec.string("kind", "off", choices=PREDICTORS),
        max_delay_s=pred_sec.number("max_delay_s", 1.5, min=0.0, min_exclusive=True),
        gain_delay_s=pred_sec.number("gain_delay_s", 0.0, min=0.0),
        echo_filter_s=pred_sec.number("echo_filter_s", 0.2, min=0.0),
        horizon_s=pred_sec.number("horizon_s", 0.0, min=0.0),
        measured_weight=pred_sec.number("measured_weight", 1.0, min=0.0, max=1.0),
    )
    if pred.horizon_s > pred.max_delay_s:
        raise pred_sec.error("horizon_s", f"must be <= max_delay_s ({pred.max_delay_s:g}), got {pred.horizon_s:g}")
    pred_sec.done()
    return pred


@dataclass(frozen=True)
class MotorPredictorConfig:
    """The full-split predictor (``control/motor_predictor.py``): the rigid-body state at the time the motor
    command takes effect, from the motor commands in flight (delay on the motor commands), an extension."""

    kind: str = "off"
    horizon_s: float = 0.0  # "fixed_horizon": the horizon; "measured": the bound's horizon it is blended with
    measured_weight: float = 1.0  # "measured": horizon = (1 - w) horizon_s + w * the told age
    max_delay_s: float = 1.5  # the told age is clipped to this [s]
    echo_filter_s: float = 0.2  # low-pass [s] on the told age (0: raw)
    inertia_estimate: str = "off"  # "off" (J_hat) | "band_pass": motor_predictor.inertia_estimate
    inertia_fast_s: float = 0.05
    inertia_slow_s: float = 1.0
    inertia_memory_s: float = 10.0
    inertia_max_ratio: float = 5.0
    inertia_apply_s: float = 0.5
    attitude_integral: float = 0.0  # k_iq [1/s^3]: u_q += k_iq * integral of e_1q (eq 21); 0 = the paper's law
    attitude_integral_max: float = 0.0  # bound of that integral per axis [rad s]
    delay_check: str = "off"  # "off" | "rates": the told age corrected by the delay the rates show (delay_check.py)
    check_memory_s: float = 1.0
    check_fit_s: float = 10.0
    check_scale_band: float = 0.1
    check_bias_band_s: float = 0.02
    check_step_s: float = 0.025
    check_warmup_s: float = 2.0
    check_steady_only: bool = False
    check_while_changing: str = "as_told"  # "as_told" | "landing_offset" | "affine_fit": while the fit stands aside


def motor_predictor_config(sec: Section) -> MotorPredictorConfig:
    """The ``[motor_predictor]`` table (every key checked)."""
    mp = MotorPredictorConfig(
        kind=sec.string("kind", "off", choices=MOTOR_PREDICTORS),
        horizon_s=sec.number("horizon_s", 0.0, min=0.0),
        measured_weight=sec.number("measured_weight", 1.0, min=0.0, max=1.0),
        max_delay_s=sec.number("max_delay_s", 1.5, min=0.0, min_exclusive=True),
        echo_filter_s=sec.number("echo_filter_s", 0.2, min=0.0),
        inertia_estimate=sec.string("inertia_estimate", "off", choices=INERTIA_ESTIMATES),
        inertia_fast_s=sec.number("inertia_fast_s", 0.05, min=0.0, min_exclusive=True),
        inertia_slow_s=sec.number("inertia_slow_s", 1.0, min=0.0, min_exclusive=True),
        inertia_memory_s=sec.number("inertia_memory_s", 10.0, min=0.0, min_exclusive=True),
        inertia_max_ratio=sec.number("inertia_max_ratio", 5.0, min=1.0),
        inertia_apply_s=sec.number("inertia_apply_s", 0.5, min=0.0),
        attitude_integral=sec.number("attitude_integral", 0.0, min=0.0),
        attitude_integral_max=sec.number("attitude_integral_max", 0.0, min=0.0),
        delay_check=sec.string("delay_check", "off", choices=DELAY_CHECKS),
        check_memory_s=sec.number("check_memory_s", 1.0, min=0.0, min_exclusive=True),
        check_fit_s=sec.number("check_fit_s", 10.0, min=0.0, min_exclusive=True),
        check_scale_band=sec.number("check_scale_band", 0.1, min=0.0),
        check_bias_band_s=sec.number("check_bias_band_s", 0.02, min=0.0),
        check_step_s=sec.number("check_step_s", 0.025, min=0.0, min_exclusive=True),
        check_warmup_s=sec.number("check_warmup_s", 2.0, min=0.0),
        check_steady_only=sec.boolean("check_steady_only", False),
        check_while_changing=sec.string("check_while_changing", "as_told", choices=CHECK_WHILE_CHANGING),
    )
    if mp.delay_check != "off" and mp.kind != "measured":
        raise sec.error("delay_check", "checks a told age: needs kind = \"measured\"")
    if mp.delay_check != "off" and mp.max_delay_s / mp.check_step_s + 1 > DCHK_CANDIDATES:
        raise sec.error("check_step_s", f"max_delay_s / check_step_s + 1 must be <= {DCHK_CANDIDATES}")
    if mp.check_while_changing != "as_told" and not (mp.check_steady_only and mp.delay_check != "off"):
        raise sec.error("check_while_changing", "acts while the fit stands aside: needs check_steady_only = true")
    if mp.inertia_slow_s <= mp.inertia_fast_s:
        raise sec.error("inertia_slow_s", "must be above inertia_fast_s")
    if mp.horizon_s > mp.max_delay_s:
        raise sec.error("horizon_s", f"must be <= max_delay_s ({mp.max_delay_s:g}), got {mp.horizon_s:g}")
    sec.done()
    return mp


def motor_predictor_row(cp: np.ndarray, mp: MotorPredictorConfig, adaptive: bool, control_dt_s: float) -> None:
    """Write ``mp`` into the parameter row ``cp`` (off for the baselines: they are told nothing)."""
    cp[CP_MPRED_MODE] = float(MOTOR_PREDICTORS.index(mp.kind)) if adaptive else 0.0
    cp[CP_MPRED_HFIX], cp[CP_MPRED_HMAX], cp[CP_MPRED_HTAU] = mp.horizon_s, mp.max_delay_s, mp.echo_filter_s
    cp[CP_MPRED_BLEND] = mp.measured_weight
    cp[CP_JEST_MODE] = float(INERTIA_ESTIMATES.index(mp.inertia_estimate)) if adaptive and mp.kind != "off" else 0.0
    cp[CP_JEST_FAST], cp[CP_JEST_SLOW], cp[CP_JEST_MEMORY] = mp.inertia_fast_s, mp.inertia_slow_s, mp.inertia_memory_s
    cp[CP_JEST_MAX], cp[CP_JEST_APPLY] = mp.inertia_max_ratio, mp.inertia_apply_s
    on = adaptive and mp.kind != "off"
    cp[CP_KI_Q], cp[CP_KI_QMAX] = (mp.attitude_integral, mp.attitude_integral_max) if on else (0.0, 0.0)
    cp[CP_DCHK_MODE] = float(DELAY_CHECKS.index(mp.delay_check)) if on else 0.0
    cp[CP_DCHK_MEMORY], cp[CP_DCHK_FIT], cp[CP_DCHK_STEP] = mp.check_memory_s, mp.check_fit_s, mp.check_step_s
    cp[CP_DCHK_SCALE_DB], cp[CP_DCHK_BIAS_DB] = mp.check_scale_band, mp.check_bias_band_s
    cp[CP_DCHK_WARMUP], cp[CP_DCHK_STEADY] = mp.check_warmup_s, float(mp.check_steady_only) * (
        1.0 + CHECK_WHILE_CHANGING.index(mp.check_while_changing))
    if mp.kind != "off" and mp.max_delay_s / control_dt_s > PRED_RING_LEN - 2:
        raise ValueError(f"motor_predictor.max_delay_s = {mp.max_delay_s:g} s needs more than the "
                         f"{PRED_RING_LEN - 2} commands the ring keeps at a {control_dt_s:g} s control period")


@dataclass(frozen=True)
class GainAdaptationConfig:
    """The response-driven feedback reduction of the outer loop (``control/gain_adapt.py``), an extension."""

    kind: str = "off"
    k1_floor: tuple[float, float, float] = (1.0, 1.0, 1.0)  # the floor's K_1p
    k2_floor: tuple[float, float, float] = (1.0, 1.0, 1.0)  # the floor's K_2p
    highpass_s: float = 0.5  # T_h [s]: the detector sees s - LPF_{T_h}(s)
    energy_s: float = 1.0  # T_e [s]: low-pass of |s_hp|^2
    threshold: float = 0.02  # sigma_0: RMS of s_hp above which rho falls
    rate_down: float = 1.0  # gamma_down [1/s]
    rate_up: float = 0.02  # gamma_up [1/s]
    rho0: float = 1.0  # rho at the first step
    regressor_delay_floor_s: float = -1.0  # >= 0: the estimator's fixed regressor delay at rho = 0 (< 0: unchanged)


def gain_adaptation_config(sec: Section) -> GainAdaptationConfig:
    """The ``[gain_adaptation]`` table (every key checked)."""
    ga = GainAdaptationConfig(
        kind=sec.string("kind", "off", choices=GAIN_ADAPTATIONS),
        k1_floor=sec.vector("k1_floor", 3, 1.0, min=0.0),
        k2_floor=sec.vector("k2_floor", 3, 1.0, min=0.0),
        highpass_s=sec.number("highpass_s", 0.5, min=0.0, min_exclusive=True),
        energy_s=sec.number("energy_s", 1.0, min=0.0, min_exclusive=True),
        threshold=sec.number("threshold", 0.02, min=0.0, min_exclusive=True),
        rate_down=sec.number("rate_down", 1.0, min=0.0),
        rate_up=sec.number("rate_up", 0.02, min=0.0),
        rho0=sec.number("rho0", 1.0, min=0.0, max=1.0),
        regressor_delay_floor_s=sec.number("regressor_delay_floor_s", min=0.0) if sec.has("regressor_delay_floor_s")
        else -1.0,
    )
    sec.done()
    return ga


def gain_adaptation_row(cp: np.ndarray, ga: GainAdaptationConfig, adaptive: bool) -> None:
    """Write ``ga`` into the parameter row ``cp`` (off for the baselines: they fly their gains as they are)."""
    cp[CP_GA_MODE] = float(GAIN_ADAPTATIONS.index(ga.kind)) if adaptive else 0.0
    cp[CP_GA_K1F : CP_GA_K1F + 3], cp[CP_GA_K2F : CP_GA_K2F + 3] = ga.k1_floor, ga.k2_floor
    cp[CP_GA_THP], cp[CP_GA_TE], cp[CP_GA_SIGMA] = ga.highpass_s, ga.energy_s, ga.threshold
    cp[CP_GA_DOWN], cp[CP_GA_UP], cp[CP_GA_RHO0] = ga.rate_down, ga.rate_up, ga.rho0
    cp[CP_GA_EST_DELAY] = ga.regressor_delay_floor_s
