"""What a worker runs: a batch of run specs -> one row each, through the in-process batched runner.

``run_chunk`` is the one task of every executor (this process, a local Dask cluster, a remote one), so a
run's row depends only on its spec: the runner's kernel flies each run on its own (no run reads another's
state), whatever batch it shares. A batch that raises is retried run by run, and a run that still raises
is a row with ``status = "failed"`` and its error. Kernels are loaded (numba cache) or compiled once per
process by ``warm_up``, before the first task times anything.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import threading
import time
import traceback

import numpy as np

#: Outcome columns of a row, in table order (after the spec columns).
OUTCOME_COLUMNS = ("status", "error", "outcome", "diverged", "rmse_x_m", "rmse_y_m", "rmse_z_m", "rmse_3d_m",
                   "rmse_settled_x_m", "rmse_settled_y_m", "rmse_settled_z_m", "rmse_settled_3d_m", "max_error_m",
                   "k_hat_p_final", "k_hat_p_max", "k_hat_q_final", "m_hat_final_kg", "stopped_at_s", "wall_s")

_warm_lock = threading.Lock()
_warm = False


def warm_up() -> float:
    """Load or compile the runner's kernels in this process (once); returns the seconds it took."""
    global _warm
    with _warm_lock:
        if _warm:
            return 0.0
        from qdelay_sitl.config.scenarios import load_scenario
        from qdelay_sitl.sim.runner import RunSpec, run_batch

        t0 = time.perf_counter()
        s = load_scenario("table3/0", overrides={"duration_s": 0.01})
        run_batch([RunSpec(s, "adaptive", "position"), RunSpec(s, "adaptive", "all")])
        _warm = True
        return time.perf_counter() - t0


@functools.lru_cache(maxsize=256)
def _base(scenario: str, kind: str | None, config: str, duration_s: float | None, payload_kg: float | None):
    """The scenario with what changes its vehicle or controller model (files read once per process and key)."""
    from qdelay_sitl.config.scenarios import load_scenario

    over: dict = {"controller": config}
    if duration_s is not None:
        over["duration_s"] = duration_s
    if payload_kg is not None:
        over["payload_kg"] = payload_kg
    return load_scenario(scenario, controller_kind=kind, overrides=over)


def scenario_of(spec: dict):
    """The spec's ``RunSpec``: its scenario (through the config layers) with the spec's values; the delay and
    disturbance replace the loaded scenario's (the runner reads them when it flies, and checks the delay)."""
    from qdelay_sitl.sim.runner import RunSpec

    scen = _base(spec["scenario"], spec["controller_kind"], spec["controller_config"], spec.get("duration_s"),
                 spec.get("payload_kg"))
    changes = {k: spec[k] for k in ("disturbance", "disturbance_phase_rad", "delay_on") if spec.get(k) is not None}
    delay = json.loads(spec["delay"]) if spec.get("delay") is not None else dict(scen.delay)
    if spec.get("jitter_s"):
        delay["jitter"] = {"kind": "uniform", "width_s": spec["jitter_s"], "seed": spec["seed"]}
    if spec.get("loss"):
        delay["loss"] = {"probability": spec["loss"], "seed": (spec["seed"] + 1) % 2**32}
    if delay != scen.delay:
        changes["delay"] = delay
    if spec.get("delay_measurement") is not None:
        from qdelay_sitl.delay.measurement import delay_measurement_from_section
        from qdelay_sitl.strict import Section

        table = json.loads(spec["delay_measurement"])
        changes["delay_measurement"] = delay_measurement_from_section(Section(table, "<campaign>",
                                                                              "axes.delay_measurement"))
    scen = dataclasses.replace(scen, **changes) if changes else scen
    return RunSpec(scen, scen.controller.kind, spec.get("delay_on"))


def _norm3(v) -> float:
    return float(math.sqrt(sum(float(x) ** 2 for x in v))) if v is not None else math.nan


def outcome_row(r, wall_s: float) -> dict:
    """The outcome columns of one ``RunResult``."""
    err = np.linalg.norm(r.p_enu_m - r.p_ref_enu_m, axis=1)
    finite = err[np.isfinite(err)]
    settled = r.rmse_settled_m if r.rmse_settled_m is not None else (math.nan,) * 3
    kp = r.k_hat_p[np.isfinite(r.k_hat_p)]
    kq = r.k_hat_q[np.isfinite(r.k_hat_q)]
    m = r.m_hat_est_kg[np.isfinite(r.m_hat_est_kg)] if r.m_hat_est_kg.size else np.zeros(0)
    last = lambda a: float(a[-1]) if a.size else math.nan  # noqa: E731
    return {
        "status": "ok", "error": None, "outcome": r.outcome, "diverged": bool(r.diverged),
        "rmse_x_m": r.rmse_m[0], "rmse_y_m": r.rmse_m[1], "rmse_z_m": r.rmse_m[2], "rmse_3d_m": _norm3(r.rmse_m),
        "rmse_settled_x_m": settled[0], "rmse_settled_y_m": settled[1], "rmse_settled_z_m": settled[2],
        "rmse_settled_3d_m": _norm3(settled),
        "max_error_m": float(finite.max()) if finite.size else math.nan,
        "k_hat_p_final": last(kp), "k_hat_p_max": float(kp.max()) if kp.size else math.nan,
        "k_hat_q_final": last(kq), "m_hat_final_kg": last(m),
        "stopped_at_s": r.meta.get("stopped_at_s"), "wall_s": wall_s,
    }


def failed_row(exc: BaseException, wall_s: float) -> dict:
    row = dict.fromkeys(OUTCOME_COLUMNS)
    last = traceback.format_exception_only(type(exc), exc)[-1].strip()
    row.update(status="failed", error=last, wall_s=wall_s)
    return row


def _fly(specs: list[dict]) -> list[dict]:
    from qdelay_sitl.sim.runner import run_batch

    runs = [scenario_of(s) for s in specs]
    t0 = time.perf_counter()
    results = run_batch(runs)
    wall = (time.perf_counter() - t0) / len(specs)  # the runner's share of each run (the rest is the task's)
    return [outcome_row(r, wall) for r in results]


def _one_by_one(specs: list[dict]) -> list[dict]:
    rows = []
    for s in specs:
        t0 = time.perf_counter()
        try:
            rows.append(_fly([s])[0])
        except Exception as exc:  # noqa: BLE001 - a run that raises is a failed row, never a lost one
            rows.append(failed_row(exc, time.perf_counter() - t0))
    return rows


def _threads(numba_threads: int | None) -> None:
    if numba_threads:
        import numba

        numba.set_num_threads(min(numba_threads, numba.config.NUMBA_NUM_THREADS))


def run_specs(specs: list, numba_threads: int | None = None) -> list:
    """The runner's ``run_batch`` of ``RunSpec``s on a worker (``engine.batches``: reproduce, margin)."""
    from qdelay_sitl.sim.runner import run_batch

    _threads(numba_threads)
    warm_up()
    return run_batch(specs)


def run_chunk(specs: list[dict], numba_threads: int | None = None) -> list[dict]:
    """Fly ``specs`` (run specs with ``key``) as one batch; returns ``{**spec, **outcome}`` per run, in order.

    Runs of different grids (run length, steps, trajectory) are flown in one batch per grid."""
    _threads(numba_threads)
    warm_up()
    groups: dict[tuple, list[int]] = {}
    for i, s in enumerate(specs):
        groups.setdefault((s["scenario"], s.get("duration_s")), []).append(i)
    rows: list[dict | None] = [None] * len(specs)
    for idx in groups.values():
        part = [specs[i] for i in idx]
        try:
            out = _fly(part)
        except Exception:  # noqa: BLE001 - find which run raises: the others still count
            out = _one_by_one(part)
        for i, o in zip(idx, out, strict=True):
            rows[i] = {**specs[i], **o}
    return rows  # type: ignore[return-value]
