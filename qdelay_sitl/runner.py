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

from plant.dynamics import Disturbance, PlantParams, hover_state, plant_params, plant_step
from qdelay_sitl.control.laws import attitude_loop, full_controller, position_loop
from qdelay_sitl.control.layout import CP_DT, CS_DIM, CS_KP, CS_KQ, CS_MEST, PRED_RING_LEN
from qdelay_sitl.control.params import ControllerConfig, controller_row
from qdelay_sitl.control.predictor import delay_echo, horizon_steps
from qdelay_sitl.jit import kernel
from qdelay_sitl.metrics import SETTLE_S, rmse_per_axis
from qdelay_sitl.metrics import diverged as diverged_metric
from qdelay_sitl.results import RunResult
from qdelay_sitl.scenarios import Scenario, nominal_vehicle, scenario_controller
from qdelay_sitl.trajectories import TRAJECTORIES
from qdelay_sitl.vehicle import vehicle_mixer

DELAY_ON_CODES = {"all": 0, "position": 1}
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
                if delay_on[n] == 0:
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
                if delay_on[n] == 0:
                    rotor_cmd[:] = current
                else:
                    rotor_cmd[:] = attitude_loop(cp[n], cs[n], xn, current[0:3], current[3])
                t = k * substeps * dt_phys
                for j in range(substeps):
                    plant_step(xn, rotor[n], rotor_cmd, t + j * dt_phys, dt_phys, pp, n)
                err = 0.0
                for i in range(3):
                    err += (xn[i] - ref_p[k, i]) ** 2
                if stopped_at[n] < 0 and not (math.sqrt(err) <= bound_m[n]):  # catches NaN too
                    stopped_at[n] = k
                if not (math.sqrt(err) <= BLOWUP_FACTOR * bound_m[n]):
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


def _disturbance(name: str, phase_rad: float = 0.0) -> Disturbance:
    return Disturbance.paper(phase_rad) if name == "paper" else Disturbance()


def initial_state(
    scenario: Scenario,
    *,
    ref_p0_enu_m: np.ndarray | None = None,
    ref_v0_enu_m_s: np.ndarray | None = None,
) -> np.ndarray:
    """Initial state x0 (13,) of a run: level at the initial yaw, at the configured position or the
    reference's start position [m], moving with the configured velocity or the reference's start
    velocity [m/s] (so a run starts on its trajectory).

    ``ref_p0_enu_m`` / ``ref_v0_enu_m_s``: the reference at t = 0 when the caller has it already;
    otherwise the trajectory is evaluated over the whole control grid, exactly as ``run_batch`` does
    (vectorised evaluation, so the first sample is bit-identical).
    """
    s = scenario
    if ref_p0_enu_m is None or ref_v0_enu_m_s is None:
        k_steps = int(round(s.duration_s / s.control_dt_s))
        ref_p, ref_v, _, _ = TRAJECTORIES[s.trajectory](np.arange(k_steps) * s.control_dt_s)
        ref_p0_enu_m, ref_v0_enu_m_s = ref_p[0], ref_v[0]
    p0 = s.initial_position_enu_m if s.initial_position_enu_m is not None else tuple(ref_p0_enu_m)
    x0 = hover_state(p0, s.initial_yaw_rad)
    x0[3:6] = s.initial_velocity_enu_m_s if s.initial_velocity_enu_m_s is not None else ref_v0_enu_m_s
    return x0


def initial_hold(scenario: Scenario, controller_cfg: ControllerConfig, delay_on: str) -> np.ndarray:
    """Command held before the first one arrives: the controller's trim (thrust m_hat g, level, zero
    torques; the paper leaves this open). ``delay_on = "all"``: (4,) rotor speeds [rad/s] through the
    inverse mixer (4); ``"position"``: (tau_p = (0, 0, m_hat g) [N], psi_d = initial yaw [rad])."""
    s = scenario
    code = DELAY_ON_CODES[delay_on]
    vn = nominal_vehicle(s)
    trim = np.array([controller_cfg.m_hat_kg * vn.gravity_m_s2, 0.0, 0.0, 0.0])
    if code == 0:
        return np.sqrt(np.clip(np.linalg.inv(vehicle_mixer(vn)) @ trim, 0.0, None))
    return np.array([0.0, 0.0, trim[0], s.initial_yaw_rad])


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
    t_ctrl = np.arange(k_steps) * dtc
    # The reference is sampled at the end of each control step's hold... no: at the step's start, as a
    # digital controller sees it.
    # Sampled PRED_RING_LEN steps past the end as well: the predictor reads the reference at t + h.
    ref_p, ref_v, ref_a, ref_yaw = TRAJECTORIES[s0.trajectory](np.arange(k_steps + PRED_RING_LEN) * dtc)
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
        dists.append(_disturbance(s.disturbance, s.disturbance_phase_rad))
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
        rotor[i] = hold0[i] if code == 0 else 0.0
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
        from qdelay_sitl.progress import SimProgress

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

    from qdelay_sitl.rotations import quat_to_euler_zyx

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
