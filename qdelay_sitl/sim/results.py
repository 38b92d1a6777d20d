"""What one closed-loop run produces, independent of how it was run (in-process or over Zenoh)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class RunResult:
    """Time series and summary of one run. Arrays are sampled at the log rate (K samples).

    Attributes:
        scenario: scenario name, e.g. ``"table3/variable"`` (or the TOML path's stem).
        table / row: the paper's table number (0 when not a paper row) and row label (``"0.3"``, ``"variable"``).
        controller: ``"adaptive"``, ``"nominal"`` or ``"lee"``.
        delay_on: ``"all"`` or ``"position"``.
        t_s: (K,) sim time [s].
        p_enu_m / p_ref_enu_m: (K, 3) actual and desired position [m].
        yaw_rad / yaw_ref_rad: (K,) actual and desired yaw [rad].
        k_hat_p / k_hat_q: (K,) adaptive switching gains of eqs (15), (27) (0 for baselines without them).
        rotor_speed_rad_s: (K, 4) rotor speeds actually applied to the plant [rad/s].
        delay_s: (K,) injected delay of the command applied at each sample [s] (NaN before any arrived).
        rmse_m: per-axis RMSE of position [m] over the metric window (``metrics.py``).
        paper_rmse_m: the paper's value for this row, or None.
        diverged: True if the run left the divergence bound (``metrics.py``) or produced non-finite state.
        meta: free-form details (parameters used, wall time, mode).
        outcome: ``"bounded"``, ``"left the bound"`` (out through a steady offset) or ``"diverged"``
            (``metrics.exit_kind``); ``diverged`` is True for both of the latter.
        rmse_settled_m / settle_s: per-axis RMSE [m] over ``t >= settle_s`` (after the start-up transient).
        m_hat_est_kg: (K,) mass used in eq (5) [kg]: m_hat, or the estimate of the thrust-to-acceleration
            extension (``laws.mass_estimate``) when it is on. Empty when the runner did not log it.
    """

    scenario: str
    table: int
    row: str
    controller: str
    delay_on: str
    t_s: np.ndarray
    p_enu_m: np.ndarray
    p_ref_enu_m: np.ndarray
    yaw_rad: np.ndarray
    yaw_ref_rad: np.ndarray
    k_hat_p: np.ndarray
    k_hat_q: np.ndarray
    rotor_speed_rad_s: np.ndarray
    delay_s: np.ndarray
    rmse_m: tuple[float, float, float]
    paper_rmse_m: tuple[float, float, float] | None
    diverged: bool
    meta: dict = field(default_factory=dict)
    m_hat_est_kg: np.ndarray = field(default_factory=lambda: np.zeros(0))
    outcome: str = ""  # "bounded" | "left the bound" | "diverged" (metrics.exit_kind); "" = not classified
    rmse_settled_m: tuple[float, float, float] | None = None  # per-axis RMSE over t >= settle_s [m]
    settle_s: float | None = None

    def summary(self) -> dict:
        """The entry written to results.json (``{"runs": [summary, ...]}``)."""
        return {
            "scenario": self.scenario,
            "table": self.table,
            "row": self.row,
            "controller": self.controller,
            "delay_on": self.delay_on,
            "rmse_m": [float(v) for v in self.rmse_m],
            "paper_rmse_m": None if self.paper_rmse_m is None else [float(v) for v in self.paper_rmse_m],
            "diverged": bool(self.diverged),
            "outcome": self.outcome or ("diverged" if self.diverged else "bounded"),
            "rmse_settled_m": None if self.rmse_settled_m is None else [float(v) for v in self.rmse_settled_m],
            "settle_s": self.settle_s,
        }
