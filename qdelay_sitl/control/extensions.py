"""The extensions' config tables (``[estimator]``, ``[predictor]`` of a controller TOML; ``params.py``
documents every key): dataclasses and their strict parsing."""

from __future__ import annotations

from dataclasses import dataclass

from qdelay_sitl.strict import Section

ESTIMATORS = ("off", "thrust_ratio")
PREDICTORS = ("off", "double_integrator", "fixed_horizon")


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
    )
    est_sec.done()
    if est.mass_min_kg >= est.mass_max_kg:
        raise est_sec.error("mass_min_kg", "must be below mass_max_kg")
    return est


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
