"""Turn the logs of a two-process flight (plant and gateway ``.npz``) into a ``RunResult`` shaped exactly
like the in-process runner's (same log grid, same metrics), so ``fly`` writes what ``run`` writes.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from qdelay_sitl.model.rotations import quat_to_euler_zyx
from qdelay_sitl.sim.metrics import diverged as diverged_metric
from qdelay_sitl.sim.metrics import rmse_per_axis
from qdelay_sitl.sim.results import RunResult
from qdelay_sitl.trajectories import reference_grid


def _pad(a: np.ndarray, n: int) -> np.ndarray:
    """``a`` cut or NaN-padded to ``n`` rows (a run that stopped early logs fewer samples)."""
    a = np.asarray(a, float)
    if len(a) >= n:
        return a[:n]
    pad = np.full((n - len(a),) + a.shape[1:], np.nan)
    return np.concatenate([a, pad])


def result_from_logs(scenario, controller: str, delay_on: str, plant_log: Path, gateway_log: Path | None,
                     mode: str) -> RunResult:
    """Build the ``RunResult`` of one flight from its logs (see ``plant/process.py``, ``gateway/process.py``)."""
    pl = np.load(plant_log)
    meta = json.loads(str(pl["meta"]))
    t_ctrl, ref_p, _, _, ref_yaw = reference_grid(scenario)
    log_every = int(meta["log_every"])
    n_log = (len(t_ctrl) + log_every - 1) // log_every
    t_log = t_ctrl[::log_every][:n_log]
    p_ref = ref_p[::log_every][:n_log]
    yaw_ref = ref_yaw[::log_every][:n_log]
    p = _pad(pl["p_enu_m"], n_log)
    q = _pad(pl["q_wxyz"], n_log)
    yaw = np.array([quat_to_euler_zyx(qi)[2] if np.all(np.isfinite(qi)) else np.nan for qi in q])
    k_p = np.full(n_log, np.nan)
    k_q = _pad(pl["k_hat_q"], n_log)
    if gateway_log is not None and Path(gateway_log).exists():
        gl = np.load(gateway_log)
        seq = gl["seq"]
        by_seq = {int(s): i for i, s in enumerate(seq)}
        steps = np.arange(n_log) * log_every
        valid = np.isfinite(p[:, 0])
        for li, k in enumerate(steps):
            i = by_seq.get(int(k))
            if i is not None and valid[li]:
                k_p[li] = gl["k_hat_p"][i]
                if delay_on == "all":
                    k_q[li] = gl["k_hat_q"][i]
    stopped = int(meta["stopped_at_step"])
    div = stopped >= 0 or diverged_metric(p, p_ref, scenario.divergence_bound_m) or not meta["complete"]
    rmse = (math.nan,) * 3 if div else tuple(float(v) for v in rmse_per_axis(p, p_ref, t_log,
                                                                               scenario.metrics_t_start_s))
    return RunResult(
        scenario=scenario.name, table=scenario.table, row=scenario.row, controller=controller,
        delay_on=delay_on, t_s=t_log, p_enu_m=p, p_ref_enu_m=p_ref, yaw_rad=yaw, yaw_ref_rad=yaw_ref,
        k_hat_p=k_p, k_hat_q=k_q, rotor_speed_rad_s=_pad(pl["rotor_rad_s"], n_log),
        delay_s=_pad(pl["injected_delay_s"], n_log), rmse_m=rmse, paper_rmse_m=scenario.paper_rmse_m,
        diverged=bool(div),
        meta={
            "mode": mode, "transport": meta.get("transport", "zenoh"),  # lockstep_link (plant/lockstep_link.py)
            "wall_s": meta["wall_s"], "cpu_s_plant": meta["cpu_s"],
            "realtime_factor": meta["realtime_factor"], "stopped_at_s":
                float(stopped * scenario.control_dt_s) if stopped >= 0 else None,
            "state_to_command_age_p50_s": meta["age_p50_s"], "state_to_command_age_p99_s": meta["age_p99_s"],
            "injected_delay_error_p50_s": meta["delay_error_p50_s"],
            "injected_delay_error_p99_s": meta["delay_error_p99_s"],
            "control_period_jitter_p50_s": meta["period_jitter_p50_s"],
            "control_period_jitter_p99_s": meta["period_jitter_p99_s"],
            "age_histogram": {"bin_edges_s": [float(e) for e in pl["age_bin_edges_s"]],
                              "counts": [int(c) for c in pl["age_hist_counts"]]},
            "link": meta["link"], "failsafe_events": meta["failsafe_events"],
        },
    )
