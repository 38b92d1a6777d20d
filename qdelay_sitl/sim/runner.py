"""Batched in-process closed loop (no network): controller -> delay line -> plant, in lockstep.

All runs of a batch share the control/physics steps and the reference; everything else (vehicle,
disturbance, controller kind and gains, delay profile, where the delay acts) is per run. The loop
itself is one numba kernel, parallel over runs, so a sweep costs little more than its longest run.

Delay semantics (``qdelay_sitl.delay``): the command computed at control step k is sent at t_k and
arrives at t_k + h_k; at every control step the newest arrived command is applied and held (zero-order
hold). ``delay_on = "all"`` delays the motor commands (eq 2 literally: both tau_p and tau_q);
``delay_on = "position"`` delays the position loop's output (tau_p, psi_d) and runs the attitude loop
and mixer undelayed on the current state. Before the first command arrives the plant holds the
controller's trim: thrust m_hat g, level, zero torques (the paper does not say; a DDE solver's constant
history would do the same).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numba import prange

from qdelay_sitl.config.scenarios import Scenario, nominal_vehicle, scenario_controller
from qdelay_sitl.control.laws import full_controller, position_loop
from qdelay_sitl.control.layout import CP_DT, CS_DIM, CS_KP, CS_KQ, CS_MEST, PRED_RING_LEN
from qdelay_sitl.control.params import controller_row
from qdelay_sitl.control.predictor import delay_echo, horizon_steps
from qdelay_sitl.delay.site import DELAY_ON_CODES, MOTORS_DELAYED
from qdelay_sitl.jit import kernel
from qdelay_sitl.model.dynamics import PlantParams, plant_params
from qdelay_sitl.sim.metrics import SETTLE_S, rmse_per_axis
from qdelay_sitl.sim.metrics import diverged as diverged_metric
from qdelay_sitl.sim.results import RunResult
from qdelay_sitl.sim.step import (
    held_rotor_command,
    initial_hold,
    initial_state,
    physics_substeps,
    scenario_disturbance,
)
from qdelay_sitl.sim.trajectories import reference_grid

#: A run that left its bound keeps flying (its metrics count it out) until its error exceeds this many
#: bounds or goes non-finite, so that leaving the bound through a steady offset ("left the bound") is told
#: apart from blowing up ("diverged"); ``RunResult.outcome`` carries the verdict.
BLOWUP_FACTOR = 5.0
#: ... or until it has stayed out, within that, for this long [s] ("left the bound": a steady offset).
OUT_FOR_S = 5.0


@kernel(parallel=True)
def _simulate(
    x: np.ndarray,  # (N, 13) in/out
    rotor: np.ndarray,  # (N, 4) in/out
    cp: np.ndarray,  # (N, CP_DIM)
    cs: np.ndarray,  # (N, CS_DIM) in/out
    delay_on: np.ndarray,  # (N,) 0 all, 1 position
    ref_p: np.ndarray,  # (K, 3)
    ref_v: np.ndarray,
    ref_a: np.ndarray,
    ref_yaw: np.ndarray,  # (K,)
    applied: np.ndarray,  # (N, K) index of the command applied at step k (-1: none yet)
    substeps: int,
    dt_phys: float,
    log_every: int,
    bound_m: np.ndarray,  # (N,)
    pp: PlantParams,
    log_p: np.ndarray,  # (N, L, 3)
    log_q: np.ndarray,  # (N, L, 4)
    log_k: np.ndarray,  # (N, L, 3) k_hat_p, k_hat_q, mass estimate [kg]
    log_rotor: np.ndarray,  # (N, L, 4)
    log_idx: np.ndarray,  # (N, L)
    stopped_at: np.ndarray,  # (N,) control step where a run left its bound (-1: never)
    blown_at: np.ndarray,  # (N,) control step where it stopped flying after leaving the bound (-1: never)
    settled_out: np.ndarray,  # (N,) 1 if it stopped because it stayed out OUT_FOR_S without blowing up
    ring_all: np.ndarray,  # (N, ring_len, 4) in/out: commands sent, by step modulo ring_len
    current_all: np.ndarray,  # (N, 4) in/out: command being held
    cur_idx_all: np.ndarray,  # (N,) in/out: index of the command being held
    echo_all: np.ndarray,  # (N,) in/out: delay echo [s] of the command being held (wire STATE's)
    k_begin: int,
    k_end: int,
) -> None:
    n_runs = x.shape[0]
    for n in prange(n_runs):
        ring = ring_all[n]
        current = current_all[n]
        cur_idx = cur_idx_all[n]
        rotor_cmd = np.zeros(4)
        xn = x[n]
        echo = -1.0 if cur_idx < 0 else echo_all[n]
        for k in range(k_begin, k_end):
            if blown_at[n] < 0:
                if delay_on[n] == MOTORS_DELAYED:
                    ring[k % ring.shape[0]] = full_controller(
                        cp[n], cs[n], xn, ref_p[k], ref_v[k], ref_a[k], ref_yaw[k]
                    )
                else:
                    delay_echo(cs[n], echo, cp[n])  # the plant's delay echo with the state, as over the wire
                    kr = k + horizon_steps(cp[n], cs[n])  # the predictor's reference time t + h (else k)
                    tau = position_loop(cp[n], cs[n], xn, ref_p[kr], ref_v[kr], ref_a[kr])
                    ring[k % ring.shape[0], 0:3] = tau
                    ring[k % ring.shape[0], 3] = ref_yaw[k]
                idx = applied[n, k]
                if idx > cur_idx:
                    current[:] = ring[idx % ring.shape[0]]
                    cur_idx = idx
                    echo = (k - idx) * cp[n, CP_DT]  # age of the command in force when it took effect
                held_rotor_command(delay_on[n], cp[n], cs[n], xn, current, rotor_cmd)
                err = physics_substeps(xn, rotor[n], rotor_cmd, k, substeps, dt_phys, pp, n, ref_p[k])
                if stopped_at[n] < 0 and not (err <= bound_m[n]):  # catches NaN too
                    stopped_at[n] = k
                if not (err <= BLOWUP_FACTOR * bound_m[n]):
                    blown_at[n] = k
                elif stopped_at[n] >= 0 and (k - stopped_at[n]) * substeps * dt_phys >= OUT_FOR_S:
                    settled_out[n] = 1
                    blown_at[n] = k  # out long enough without blowing up: stop flying it
            if k % log_every == 0:
                li = k // log_every
                if li < log_p.shape[1]:
                    if stopped_at[n] < 0:
                        log_p[n, li] = xn[0:3]
                        log_q[n, li] = xn[6:10]
                        log_k[n, li, 0] = cs[n, CS_KP]
                        log_k[n, li, 1] = cs[n, CS_KQ]
                        log_k[n, li, 2] = cs[n, CS_MEST]
                        log_rotor[n, li] = rotor[n]
                        log_idx[n, li] = cur_idx
                    else:
                        log_p[n, li] = np.nan
                        log_q[n, li] = np.nan
                        log_k[n, li] = np.nan
                        log_rotor[n, li] = np.nan
                        log_idx[n, li] = -1
        cur_idx_all[n] = cur_idx
        echo_all[n] = echo


@dataclass(frozen=True)
class RunSpec:
    """One run of a batch: a scenario, the controller kind to fly it with, and where the delay acts."""

    scenario: Scenario
    controller: str
    delay_on: str | None = None  # None: the scenario's own

    @property
    def effective_delay_on(self) -> str:
        return self.delay_on or self.scenario.delay_on


def run_batch(specs: list[RunSpec], *, progress: bool = False) -> list[RunResult]:
    """Run all ``specs`` in one batch. They must share duration, control step and physics step."""
    from qdelay_sitl.delay import profile_from_config, schedule

    if not specs:
        return []
    s0 = specs[0].scenario
    for sp in specs:
        s = sp.scenario
        if (s.duration_s, s.control_dt_s, s.physics_dt_s, s.log_dt_s, s.trajectory) != (
            s0.duration_s, s0.control_dt_s, s0.physics_dt_s, s0.log_dt_s, s0.trajectory
        ):
            raise ValueError(f"{s.name}: a batch shares duration, steps, log rate and trajectory")
    wall0 = time.perf_counter()
    n = len(specs)
    dtc = s0.control_dt_s
    k_steps = int(round(s0.duration_s / dtc))
    # The reference is sampled at each control step's start, as a digital controller sees it, and
    # PRED_RING_LEN steps past the end as well: the predictor reads the reference at t + h.
    t_ctrl, ref_p, ref_v, ref_a, ref_yaw = reference_grid(s0, extra_steps=PRED_RING_LEN)
    log_every = max(1, int(round(s0.log_dt_s / dtc)))
    n_log = (k_steps + log_every - 1) // log_every

    vehicles, dists, x0s, rows, hold0, codes, bounds, delays, lost = [], [], [], [], [], [], [], [], []
    max_delay = 0.0
    seq = np.arange(k_steps)
    for sp in specs:
        s = sp.scenario
        cfg = scenario_controller(s).with_kind(sp.controller)
        vn = nominal_vehicle(s)
        vehicles.append(s.vehicle)
        dists.append(scenario_disturbance(s))
        x0s.append(initial_state(s, ref_p0_enu_m=ref_p[0], ref_v0_enu_m_s=ref_v[0]))
        rows.append(controller_row(cfg, vn, dtc))
        code = DELAY_ON_CODES[sp.effective_delay_on]
        codes.append(code)
        hold0.append(initial_hold(s, cfg, sp.effective_delay_on))
        bounds.append(s.divergence_bound_m)
        prof = profile_from_config(s.delay, s.base_dir, source=s.source)
        delays.append(prof.delays_s(t_ctrl, seq))
        lost.append(prof.lost(seq))
        max_delay = max(max_delay, float(prof.max_delay_s))
    delay_arr = np.array(delays)
    lost_arr = np.array(lost, dtype=bool)
    applied = schedule(t_ctrl, delay_arr, lost_arr, t_ctrl).astype(np.int64)
    ring_len = int(math.ceil(max_delay / dtc)) + 3

    x = np.array(x0s)
    rotor = np.array(hold0) * 0.0
    for i, code in enumerate(codes):
        rotor[i] = hold0[i] if code == MOTORS_DELAYED else 0.0
    pp = plant_params(
        vehicles, dists, [math.nan if sp.scenario.ground_z_m is None else sp.scenario.ground_z_m for sp in specs]
    )
    cp = np.array(rows)
    cs = np.zeros((n, CS_DIM))
    log_p = np.zeros((n, n_log, 3))
    log_q = np.zeros((n, n_log, 4))
    log_k = np.zeros((n, n_log, 3))
    log_rotor = np.zeros((n, n_log, 4))
    log_idx = np.zeros((n, n_log), np.int64)
    stopped = np.full(n, -1, np.int64)
    blown = np.full(n, -1, np.int64)
    settled_out = np.zeros(n, np.int64)
    bar = None
    if progress:
        from qdelay_sitl.sim.progress import SimProgress

        bar = SimProgress(total_s=s0.duration_s * n, desc=f"{n} runs")
    ring = np.zeros((n, ring_len, 4))
    current = np.array(hold0, np.float64)
    cur_idx = np.full(n, -1, np.int64)
    echo = np.full(n, -1.0)
    codes_arr = np.array(codes, np.int64)
    bounds_arr = np.array(bounds)
    chunk = max(1, int(round(1.0 / dtc)))  # one sim-second per kernel call, so the bar moves
    for k0 in range(0, k_steps, chunk):
        k1 = min(k_steps, k0 + chunk)
        _simulate(
            x, rotor, cp, cs, codes_arr, ref_p, ref_v, ref_a, ref_yaw, applied, s0.substeps,
            s0.physics_dt_s, log_every, bounds_arr, pp, log_p, log_q, log_k, log_rotor, log_idx, stopped,
            blown, settled_out,
            ring, current, cur_idx, echo, k0, k1,
        )
        if bar is not None:
            bar.update_to(k1 * dtc * n)
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - wall0

    from qdelay_sitl.model.rotations import quat_to_euler_zyx

    t_log = t_ctrl[::log_every][:n_log]
    p_ref_log = ref_p[::log_every][:n_log]
    yaw_ref_log = ref_yaw[::log_every][:n_log]
    results = []
    for i, sp in enumerate(specs):
        s = sp.scenario
        yaw = np.array([quat_to_euler_zyx(q)[2] if np.all(np.isfinite(q)) else np.nan for q in log_q[i]])
        idx = log_idx[i]
        dl = np.where(idx >= 0, delay_arr[i][np.clip(idx, 0, None)], np.nan)
        div = bool(stopped[i] >= 0) or diverged_metric(log_p[i], p_ref_log, s.divergence_bound_m)
        rmse = rmse_per_axis(log_p[i], p_ref_log, t_log, s.metrics_t_start_s)
        settle = max(s.metrics_t_start_s, SETTLE_S)
        rmse_settled = rmse_per_axis(log_p[i], p_ref_log, t_log, settle) if t_log[-1] >= settle else rmse
        blew_up = blown[i] >= 0 and not settled_out[i]
        outcome = ("diverged" if blew_up else "left the bound") if div else "bounded"
        results.append(
            RunResult(
                scenario=s.name, table=s.table, row=s.row, controller=sp.controller,
                delay_on=sp.effective_delay_on, t_s=t_log, p_enu_m=log_p[i], p_ref_enu_m=p_ref_log,
                yaw_rad=yaw, yaw_ref_rad=yaw_ref_log, k_hat_p=log_k[i, :, 0], k_hat_q=log_k[i, :, 1],
                m_hat_est_kg=log_k[i, :, 2],
                rotor_speed_rad_s=log_rotor[i], delay_s=dl,
                rmse_m=tuple(float(v) for v in rmse) if not div else (math.nan,) * 3,
                paper_rmse_m=s.paper_rmse_m, diverged=div, outcome=outcome,
                rmse_settled_m=tuple(float(v) for v in rmse_settled) if not div else (math.nan,) * 3,
                settle_s=settle,
                meta={
                    "wall_s_batch": wall, "batch_size": n,
                    "stopped_at_s": float(stopped[i] * dtc) if stopped[i] >= 0 else None,
                    "blown_at_s": float(blown[i] * dtc) if blew_up else None,
                    "controller_params": scenario_controller(s).with_kind(sp.controller).as_dict(),
                },
            )
        )
    return results
