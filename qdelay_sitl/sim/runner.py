"""Batched in-process closed loop (no network): controller -> delay line -> plant, in lockstep.

All runs of a batch share the control/physics steps and the reference; everything else (vehicle,
disturbance, controller kind and gains, delay profile, where the delay acts) is per run. The loop
itself is a numba kernel: ``_simulate``, parallel over runs, for a batch, so a sweep costs little more
than its longest run; ``_fly_runs``, serial, for a batch of one (``qdelay-sitl run``: nothing parallel to
compile, load or start).

Delay semantics (``qdelay_sitl.delay``): the command computed at control step k is sent at t_k and
arrives at t_k + h_k; at every control step the newest arrived command is applied and held (zero-order
hold). ``delay_on = "all"`` delays the motor commands (eq 2 literally: both tau_p and tau_q);
``delay_on = "position"`` delays the position loop's output (tau_p, psi_d) and runs the attitude loop
and mixer undelayed on the current state. Before the first command arrives the plant holds the
controller's trim: thrust m_hat g, level, zero torques (the paper does not say; a DDE solver's constant
history would do the same).
The state path (``delay_state_share`` > 0, ``delay/directions.py``): every step, the controller reads the
newest state sample arrived (h_s old) and no sooner; the onboard attitude loop ("position") reads the current state.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numba import prange

from qdelay_sitl.config.scenarios import Scenario, controller_airframe, scenario_controller
from qdelay_sitl.control.layout import CP_DT, CS_DIM, CS_KP, CS_KQ, CS_MEST, PRED_RING_LEN
from qdelay_sitl.control.params import controller_row
from qdelay_sitl.control.step import command, tell_echo
from qdelay_sitl.delay.directions import link_delays
from qdelay_sitl.delay.site import DELAY_ON_CODES, MOTORS_DELAYED
from qdelay_sitl.jit import kernel
from qdelay_sitl.model.dynamics import PlantParams, plant_params
from qdelay_sitl.model.rotations import quat_to_euler_zyx
from qdelay_sitl.sim.links import StatePath, commands_unsent, measurement_rows, state_path
from qdelay_sitl.sim.metrics import SETTLE_S, rmse_per_axis
from qdelay_sitl.sim.metrics import diverged as diverged_metric
from qdelay_sitl.sim.results import RunResult
from qdelay_sitl.sim.step import (
    BLOWN_UP,
    initial_hold,
    initial_state,
    left_bound_at,
    log_sample_index,
    plant_steps,
    scenario_disturbance,
)
from qdelay_sitl.trajectories import reference_grid

#: A run that left its bound keeps flying (its metrics count it out) until its error exceeds
#: ``BLOWUP_FACTOR`` bounds or goes non-finite (``step.bound_verdict``), or until it has stayed out, within
#: that, for this long [s]: leaving the bound through a steady offset ("left the bound") is told apart from
#: blowing up ("diverged"); ``RunResult.outcome`` carries the verdict.
OUT_FOR_S = 5.0


@kernel
def _told(echo, meas_n, k) -> float:
    """The delay echo [s] the controller is told at step ``k``: ``meas_n`` = (absent, scale, additive error
    per step...) of ``DelayMeasurement`` (``delay/measurement.py``); negative: none."""
    if meas_n[0] != 0.0 or echo < 0.0:
        return -1.0
    add = meas_n[2 + k % (meas_n.shape[0] - 2)]
    told = meas_n[1] * echo + add
    if told != told:  # NaN: a round-trip estimate before its first ping returned (told nothing yet)
        return -1.0
    return told if told > 0.0 else 0.0


@kernel
def _send_command(code, cp_n, cs_n, xn, ring, k, ks, ref_p, ref_v, ref_a, ref_yaw, echo, meas_n) -> None:
    """Run ``n``'s controller at control step ``k`` on the state sample of step ``ks`` (``k`` unless the
    state path is delayed) and store what it sends in ring slot ``k``: the rotor speeds [rad/s] (delay on
    the motors) or the position loop's (tau_p [N], psi_d [rad]) (``control/step.py``: the told echo, as over
    the wire, gives the horizon d; the reference is the sample's at t_ks + d dt, as the gateway asks for it
    at the sample's stamp)."""
    d = tell_echo(code, cp_n, cs_n, _told(echo, meas_n, k))
    kr = ks + d
    command(code, cp_n, cs_n, xn, ref_p[kr], ref_v[kr], ref_a[kr], ref_yaw[kr], d, ring[k % ring.shape[0]])


@kernel
def _state_seen(n, k, xn, echo, seen, sring, sheld, sinfo) -> int:
    """Publish run ``n``'s state sample ``k`` (the state ``xn`` and its delay echo [s]) into its state path
    and hold the newest one arrived (``links.StatePath``) in ``sheld[n]`` (13 state values, then the echo
    it carried). Returns its index (-1: none has arrived yet, and nothing is sent)."""
    slot = k % sring.shape[1]
    sring[n, slot, 0:13] = xn
    sring[n, slot, 13] = echo
    j = seen[n, k]
    if j > sinfo[n, 1]:
        sheld[n, :] = sring[n, j % sring.shape[1]]
        sinfo[n, 1] = j
    return sinfo[n, 1]


@kernel
def _check_bound(n, k, verdict, substeps, dt_phys, stopped_at, blown_at, settled_out) -> None:
    """Mark run ``n`` at step ``k`` by the plant step's ``verdict`` (``step.bound_verdict``): left its bound
    (``stopped_at``: ``step.left_bound_at``, the plant process's rule), blew up or stayed out ``OUT_FOR_S``
    (``blown_at``; ``settled_out`` for the latter). The run flies on past its bound (the plant process stops
    there instead)."""
    stopped_at[n] = left_bound_at(stopped_at[n], k, verdict, True)  # NaN too (a non-IN_BOUND verdict)
    if verdict >= BLOWN_UP:
        blown_at[n] = k
    elif stopped_at[n] >= 0 and (k - stopped_at[n]) * substeps * dt_phys >= OUT_FOR_S:
        settled_out[n] = 1
        blown_at[n] = k  # out long enough without blowing up: stop flying it


@kernel
def _log_sample(n, li, in_bound, xn, cs_n, rotor_n, cur_idx, log_p, log_q, log_yaw, log_k, log_rotor,
                log_idx) -> None:
    """Log sample ``li`` of run ``n``: position, attitude (and its Z-Y-X yaw: here, not per sample from
    Python afterwards), gains, rotor speeds and the index of the held command while it is within its bound,
    NaN (index -1) once it left it."""
    if in_bound:
        log_p[n, li] = xn[0:3]
        log_q[n, li] = xn[6:10]
        q_finite = True
        for j in range(6, 10):
            q_finite = q_finite and math.isfinite(xn[j])
        log_yaw[n, li] = quat_to_euler_zyx(xn[6:10])[2] if q_finite else np.nan
        log_k[n, li, 0] = cs_n[CS_KP]
        log_k[n, li, 1] = cs_n[CS_KQ]
        log_k[n, li, 2] = cs_n[CS_MEST]
        log_rotor[n, li] = rotor_n
        log_idx[n, li] = cur_idx
    else:
        log_p[n, li] = np.nan
        log_q[n, li] = np.nan
        log_yaw[n, li] = np.nan
        log_k[n, li] = np.nan
        log_rotor[n, li] = np.nan
        log_idx[n, li] = -1


@kernel
def _fly_runs(n_begin, n_end, x, rotor, cp, cs, delay_on, ref_p, ref_v, ref_a, ref_yaw, applied, substeps, dt_phys,
              log_every, bound_m, pp, log_p, log_q, log_yaw, log_k, log_rotor, log_idx, stopped_at, blown_at,
              settled_out, ring_all, current_all, cur_idx_all, echo_all, meas, seen, sring, sheld, sinfo, k_begin,
              k_end) -> None:
    """Control steps ``k_begin``..``k_end`` of runs ``n_begin``..``n_end`` of the batch, run by run, serial:
    the closed loop. A batch of one (``qdelay-sitl run``) calls it directly, without the parallel loop's
    start-up per call, its compile or its load; ``_simulate`` calls it per run, in parallel.

    In/out: x (N, 13), rotor (N, 4) [rad/s], cs (N, CS_DIM), ring_all (N, ring_len, 4) commands sent by
    step modulo ring_len, current_all (N, 4) the command held, cur_idx_all (N,) its index, echo_all (N,)
    its delay echo [s] (wire STATE's). In: meas (N, 2 + M) what the controller is told of that echo
    (``_told``); the state path (``links.StatePath``): seen (N, K) the state sample read at step k, in/out
    sring, sheld, sinfo (``_state_seen``; sinfo[n, 0] = 0: the current state is read); cp (N, CP_DIM),
    delay_on (N,) 0 all / 1 position, ref_* (K, 3)
    / (K,), applied (N, K) index of the command applied at step k (-1: none yet), bound_m (N,) [m].
    Out: log_p/q/yaw/k/rotor/idx (N, L, ...) (k: k_hat_p, k_hat_q, mass estimate [kg]); stopped_at (N,) step
    where a run left its bound, blown_at (N,) where it stopped flying (-1: never), settled_out (N,) 1 if it
    stopped because it stayed out OUT_FOR_S without blowing up. Run n reads and writes row n only.
    """
    for n in range(n_begin, n_end):
        ring, current, cur_idx, xn = ring_all[n], current_all[n], cur_idx_all[n], x[n]
        rotor_cmd = np.zeros(4)
        echo = -1.0 if cur_idx < 0 else echo_all[n]
        # a control step's plant step ticks and starts at physics step 0; typed as the plant process passes
        # them (bool, int64), not as literals, so that plant_steps compiles once for both callers
        tick, j_first = np.bool_(True), np.int64(0)
        for k in range(k_begin, k_end):
            if blown_at[n] < 0:
                ks = k if sinfo[n, 0] == 0 else _state_seen(n, k, xn, echo, seen, sring, sheld, sinfo)
                if sinfo[n, 0] == 0:
                    _send_command(delay_on[n], cp[n], cs[n], xn, ring, k, k, ref_p, ref_v, ref_a, ref_yaw, echo,
                                  meas[n])
                elif ks >= 0:  # the newest state sample arrived (held while none newer comes)
                    _send_command(delay_on[n], cp[n], cs[n], sheld[n, 0:13], ring, k, ks, ref_p, ref_v, ref_a,
                                  ref_yaw, sheld[n, 13], meas[n])
                idx = applied[n, k]
                if idx > cur_idx:
                    current[:] = ring[idx % ring.shape[0]]
                    cur_idx = idx
                    echo = (k - idx) * cp[n, CP_DT]  # age of the command in force when it took effect
                verdict = plant_steps(delay_on[n], tick, cp[n], cs[n], xn, rotor[n], current, rotor_cmd, k, j_first,
                                      substeps, substeps, dt_phys, pp, n, ref_p[k], bound_m[n])
                _check_bound(n, k, verdict, substeps, dt_phys, stopped_at, blown_at, settled_out)
            li = log_sample_index(k, log_every)  # the plant process's log grid (step.py)
            if 0 <= li < log_p.shape[1]:
                _log_sample(n, li, stopped_at[n] < 0, xn, cs[n], rotor[n], cur_idx,
                            log_p, log_q, log_yaw, log_k, log_rotor, log_idx)
        cur_idx_all[n] = cur_idx
        echo_all[n] = echo


@kernel(parallel=True)
def _simulate(x, rotor, cp, cs, delay_on, ref_p, ref_v, ref_a, ref_yaw, applied, substeps, dt_phys, log_every,
              bound_m, pp, log_p, log_q, log_yaw, log_k, log_rotor, log_idx, stopped_at, blown_at, settled_out,
              ring_all, current_all, cur_idx_all, echo_all, meas, seen, sring, sheld, sinfo, k_begin, k_end) -> None:
    """``_fly_runs`` over all N runs, parallel over runs (a batch of more than one; the arrays as there): the
    closed loop exists once, and this loop flies it as fast per run as the loop written out here did (one
    variant's 33 paper runs, side by side), while a batch of one, which this loop flew 2x slower than the
    serial kernel, calls ``_fly_runs`` directly."""
    for n in prange(x.shape[0]):
        # int64, as a batch of one passes it: the parallel loop's index is unsigned, and an unsigned n would
        # compile every callee a second time for that type
        i = np.int64(n)
        _fly_runs(i, i + 1, x, rotor, cp, cs, delay_on, ref_p, ref_v, ref_a, ref_yaw, applied, substeps, dt_phys,
                  log_every, bound_m, pp, log_p, log_q, log_yaw, log_k, log_rotor, log_idx, stopped_at, blown_at,
                  settled_out, ring_all, current_all, cur_idx_all, echo_all, meas, seen, sring, sheld, sinfo, k_begin,
                  k_end)


@dataclass(frozen=True)
class RunSpec:
    """One run of a batch: a scenario, the controller kind to fly it with, and where the delay acts."""

    scenario: Scenario
    controller: str
    delay_on: str | None = None  # None: the scenario's own

    @property
    def effective_delay_on(self) -> str:
        return self.delay_on or self.scenario.delay_on


@dataclass
class _Batch:
    """The inputs of one batch: the shared grid (K control steps, L log samples) and, stacked over the N
    runs, what the kernel flies."""

    specs: list[RunSpec]
    k_steps: int
    log_every: int
    n_log: int
    t_ctrl: np.ndarray  # (K + PRED_RING_LEN,) [s]
    ref: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]  # p [m], v [m/s], a [m/s^2] (., 3), yaw [rad]
    delays: np.ndarray  # (N, K) injected delay of each command [s]
    applied: np.ndarray  # (N, K) index of the command applied at step k (-1: none yet)
    ring_len: int
    x0: np.ndarray  # (N, 13)
    hold0: list[np.ndarray]  # trim command held before the first arrives
    rows: np.ndarray  # (N, CP_DIM) controller parameter rows
    codes: np.ndarray  # (N,) where the delay acts (DELAY_ON_CODES)
    bounds: np.ndarray  # (N,) divergence bound [m]
    pp: PlantParams  # of the N vehicles
    meas: np.ndarray  # (N, 2 + M) the delay measurement faults: absent, scale, additive error per step [s]
    state: StatePath  # which state sample the controller reads at each step (links.StatePath)


def _check_shared(specs: list[RunSpec]) -> None:
    s0 = specs[0].scenario
    if math.isinf(s0.duration_s):
        raise ValueError(f"{s0.name}: duration_s = inf (a ground-station session with no end) cannot be "
                         "flown in-process; give it a duration (e.g. --duration 60)")
    for sp in specs:
        s = sp.scenario
        if (s.duration_s, s.control_dt_s, s.physics_dt_s, s.log_dt_s, s.trajectory) != (
            s0.duration_s, s0.control_dt_s, s0.physics_dt_s, s0.log_dt_s, s0.trajectory
        ):
            raise ValueError(f"{s.name}: a batch shares duration, steps, log rate and trajectory")


def _prepare(specs: list[RunSpec]) -> _Batch:
    """The shared grid, each run's vehicle, controller row, initial state and trim, and its delay schedule."""
    from qdelay_sitl.delay import profile_from_config, schedule

    s0 = specs[0].scenario
    dtc = s0.control_dt_s
    k_steps = int(round(s0.duration_s / dtc))
    # The reference is sampled at each control step's start, as a digital controller sees it, and
    # PRED_RING_LEN steps past the end as well: the predictor reads the reference at t + h.
    t_ctrl, ref_p, ref_v, ref_a, ref_yaw = reference_grid(s0, extra_steps=PRED_RING_LEN)
    log_every = max(1, int(round(s0.log_dt_s / dtc)))
    vehicles, dists, x0s, rows, hold0, codes, bounds, links, meas = [], [], [], [], [], [], [], [], []
    max_delay = 0.0
    seq = np.arange(k_steps)
    for sp in specs:
        s = sp.scenario
        cfg = scenario_controller(s).with_kind(sp.controller)
        vn = controller_airframe(s)
        vehicles.append(s.vehicle)
        dists.append(scenario_disturbance(s))
        x0s.append(initial_state(s, ref_p0_enu_m=ref_p[0], ref_v0_enu_m_s=ref_v[0]))
        rows.append(controller_row(cfg, vn, dtc))
        codes.append(DELAY_ON_CODES[sp.effective_delay_on])
        hold0.append(initial_hold(s, cfg, sp.effective_delay_on))
        bounds.append(s.divergence_bound_m)
        prof = profile_from_config(s.delay, s.base_dir, source=s.source)
        links.append(link_delays(prof, t_ctrl, seq, s.delay_state_share))  # both directions (delay/directions.py)
        max_delay = max(max_delay, float(prof.max_delay_s))
        meas.append(s.delay_measurement)
    delay_arr = np.array([ln.h_cmd_s for ln in links])
    seen = state_path(t_ctrl, links, dtc)
    applied = schedule(t_ctrl, delay_arr, commands_unsent(links, seen), t_ctrl).astype(np.int64)
    grounds = [math.nan if sp.scenario.ground_z_m is None else sp.scenario.ground_z_m for sp in specs]
    return _Batch(
        specs=specs, k_steps=k_steps, log_every=log_every, n_log=(k_steps + log_every - 1) // log_every,
        t_ctrl=t_ctrl, ref=(ref_p, ref_v, ref_a, ref_yaw), delays=delay_arr, applied=applied,
        ring_len=int(math.ceil(max_delay / dtc)) + 3, x0=np.array(x0s), hold0=hold0, rows=np.array(rows),
        codes=np.array(codes, np.int64), bounds=np.array(bounds), pp=plant_params(vehicles, dists, grounds),
        meas=measurement_rows(meas, t_ctrl[:k_steps], dtc, links), state=seen,
    )


def _fly(b: _Batch, progress: bool) -> dict[str, np.ndarray]:
    """Run the kernel over the whole batch, one sim-second per call (so a progress bar moves): ``_fly_runs``
    for a batch of one, ``_simulate`` for more."""
    s0 = b.specs[0].scenario
    n, dtc, n_log = len(b.specs), s0.control_dt_s, b.n_log
    x = b.x0.copy()
    rotor = np.array(b.hold0) * 0.0
    for i, code in enumerate(b.codes):
        rotor[i] = b.hold0[i] if code == MOTORS_DELAYED else 0.0
    cs = np.zeros((n, CS_DIM))
    out = {"p": np.zeros((n, n_log, 3)), "q": np.zeros((n, n_log, 4)), "yaw": np.zeros((n, n_log)),
           "k": np.zeros((n, n_log, 3)),
           "rotor": np.zeros((n, n_log, 4)), "idx": np.zeros((n, n_log), np.int64),
           "stopped": np.full(n, -1, np.int64), "blown": np.full(n, -1, np.int64),
           "settled_out": np.zeros(n, np.int64)}
    bar = None
    if progress:
        from qdelay_sitl.sim.progress import SimProgress

        bar = SimProgress(total_s=s0.duration_s * n, desc=f"{n} runs")
    ring = np.zeros((n, b.ring_len, 4))
    current = np.array(b.hold0, np.float64)
    cur_idx = np.full(n, -1, np.int64)
    echo = np.full(n, -1.0)
    args = (x, rotor, b.rows, cs, b.codes, *b.ref, b.applied, s0.substeps, s0.physics_dt_s, b.log_every,
            b.bounds, b.pp, out["p"], out["q"], out["yaw"], out["k"], out["rotor"], out["idx"], out["stopped"],
            out["blown"], out["settled_out"], ring, current, cur_idx, echo, b.meas, b.state.seen,
            *b.state.arrays(n))
    try:
        chunk = max(1, int(round(1.0 / dtc)))  # a sim-second per call (so a progress bar moves)
        for k0 in range(0, b.k_steps, chunk):
            k1 = min(b.k_steps, k0 + chunk)
            if n == 1:
                _fly_runs(0, 1, *args, k0, k1)
            else:
                _simulate(*args, k0, k1)
            if bar is not None:
                bar.update_to(k1 * dtc * n)
    finally:
        if bar is not None:
            bar.close()
    return out


def _result(b: _Batch, i: int, out: dict[str, np.ndarray], wall: float) -> RunResult:
    """Run ``i``'s result: its logs on the log grid, its metrics and its outcome."""
    sp = b.specs[i]
    s, dtc, n_log = sp.scenario, sp.scenario.control_dt_s, b.n_log
    t_log = b.t_ctrl[:: b.log_every][:n_log]
    p_ref_log = b.ref[0][:: b.log_every][:n_log]
    log_p, log_k, stopped, blown = out["p"][i], out["k"][i], out["stopped"][i], out["blown"][i]
    yaw = out["yaw"][i]
    idx = out["idx"][i]
    dl = np.where(idx >= 0, b.delays[i][np.clip(idx, 0, None)], np.nan)
    div = bool(stopped >= 0) or diverged_metric(log_p, p_ref_log, s.divergence_bound_m)
    rmse = rmse_per_axis(log_p, p_ref_log, t_log, s.metrics_t_start_s)
    settle = max(s.metrics_t_start_s, SETTLE_S)
    rmse_settled = rmse_per_axis(log_p, p_ref_log, t_log, settle) if t_log[-1] >= settle else rmse
    blew_up = blown >= 0 and not out["settled_out"][i]
    outcome = ("diverged" if blew_up else "left the bound") if div else "bounded"
    return RunResult(
        scenario=s.name, table=s.table, row=s.row, controller=sp.controller,
        delay_on=sp.effective_delay_on, t_s=t_log, p_enu_m=log_p, p_ref_enu_m=p_ref_log,
        yaw_rad=yaw, yaw_ref_rad=b.ref[3][:: b.log_every][:n_log], k_hat_p=log_k[:, 0], k_hat_q=log_k[:, 1],
        m_hat_est_kg=log_k[:, 2],
        rotor_speed_rad_s=out["rotor"][i], delay_s=dl,
        rmse_m=tuple(float(v) for v in rmse) if not div else (math.nan,) * 3,
        paper_rmse_m=s.paper_rmse_m, diverged=div, outcome=outcome,
        rmse_settled_m=tuple(float(v) for v in rmse_settled) if not div else (math.nan,) * 3,
        settle_s=settle,
        meta={
            "wall_s_batch": wall, "batch_size": len(b.specs),
            "stopped_at_s": float(stopped * dtc) if stopped >= 0 else None,
            "blown_at_s": float(blown * dtc) if blew_up else None,
            "controller_params": scenario_controller(s).with_kind(sp.controller).as_dict(),
        },
    )


def run_batch(specs: list[RunSpec], *, progress: bool = False) -> list[RunResult]:
    """Run all ``specs`` in one batch. They must share duration, control step and physics step."""
    if not specs:
        return []
    _check_shared(specs)
    wall0 = time.perf_counter()
    batch = _prepare(specs)
    out = _fly(batch, progress)
    wall = time.perf_counter() - wall0
    return [_result(batch, i, out, wall) for i in range(len(specs))]
