"""The plant's end-of-flight report, an object each vehicle's node (``plant.node.PlantNode``) owns: the
columns measured during a realtime flight (delay errors [s], state intervals [s], period lateness [s] = wall
time of each control step's first tick minus its sim time; bounded memory, ``qdelay_sitl/spill.py``), then
one summary log line and the flight log ``plant.npz`` (state log, command ages [s], those columns, meta)."""

from __future__ import annotations

import json
import math

import numpy as np

from plant.link import AGE_BIN_EDGES_S
from qdelay_sitl.outdir import write_or_rescue
from qdelay_sitl.spill import SpillColumn, save_npz


def _percentiles(a, qs=(50, 99)) -> list[float]:
    a = np.asarray(a, float)
    return [float(np.percentile(a, q)) if a.size else math.nan for q in qs]


class FlightReport:
    """The report of one vehicle's flight (``cfg``, ``scen``: its SITL config and scenario, ``log``: its
    logger) and the columns realtime stepping appends to (``plant/realtime.py``)."""

    def __init__(self, cfg, scen, log) -> None:
        self.cfg, self.scen, self.log = cfg, scen, log
        self.delay_errors = SpillColumn(float)  # bounded memory in a session of any length (spill.py)
        self.period_lateness = SpillColumn(float)
        self.state_intervals = SpillColumn(float)
        self.transport = "zenoh"  # the lockstep link the states and commands took (plant/lockstep_link.py)
        self.states_resent = 0  # lockstep: states re-sent after resend_s without an answer (plant/node.py)

    def write(self, core, ages, stats, failsafe_events: int, config_rejected: int, wall: float,
              cpu: float) -> None:
        """The report of the flight ``core`` (a ``PlantCore``) flew: command ``ages`` (``AgeStats``), the last
        link statistics ``stats``, the failsafe events and onboard configs dropped, ``wall`` / ``cpu`` [s]."""
        log = self.log
        sim = core.k * core.dtc
        age50, age99 = _percentiles(ages.samples)
        err50, err99 = _percentiles(self.delay_errors)
        iv = np.asarray(self.state_intervals) - core.dtc
        jit50, jit99 = _percentiles(np.abs(iv))
        meta = {
            "mode": self.cfg.mode, "transport": self.transport, "split": self.cfg.split, "scenario": self.scen.name,
            "controller": self.cfg.controller or self.scen.controller.kind,
            "steps": core.k, "k_steps": core.k_steps,
            "complete": core.complete,
            "stopped_at_step": core.stopped_at, "log_every": core.log_every,
            "sim_s": sim, "wall_s": wall, "cpu_s": cpu,
            "realtime_factor": sim / wall if wall > 0 else math.nan,
            "age_p50_s": age50, "age_p99_s": age99, "delay_error_p50_s": err50, "delay_error_p99_s": err99,
            "period_jitter_p50_s": jit50, "period_jitter_p99_s": jit99,
            "failsafe_events": failsafe_events, "vehicle_id": self.cfg.vehicle_id,
            "onboard_config_seq": core.onboard_config_seq,
            "onboard_configs_applied": core.onboard_configs_applied,
            "onboard_config_rejected": config_rejected,
            "link": stats.__dict__,
            "states_resent": self.states_resent,
        }
        log.info(
            "flight %s: %d/%s steps, sim %.3f s in wall %.3f s (%.1fx), cpu %.3f s; age p50 %.3f ms"
            " p99 %.3f ms; delay error p50 %.3f ms p99 %.3f ms; period jitter p50 %.3f ms p99 %.3f ms;"
            " onboard configs applied %d (last #%d), dropped %d; link %s",
            "done" if meta["complete"] else "stopped", core.k, core.k_steps or "no end", sim, wall,
            meta["realtime_factor"], cpu, 1e3 * age50, 1e3 * age99, 1e3 * err50, 1e3 * err99, 1e3 * jit50,
            1e3 * jit99, core.onboard_configs_applied, core.onboard_config_seq, config_rejected, stats,
        )
        path = self.cfg.plant.log
        if path is not None:
            def write(p):
                p.parent.mkdir(parents=True, exist_ok=True)
                save_npz(p, **core.log.columns(), ages_s=ages.column, age_hist_counts=ages.counts,
                         age_bin_edges_s=AGE_BIN_EDGES_S, delay_errors_s=self.delay_errors,
                         state_intervals_s=self.state_intervals,
                         period_lateness_s=self.period_lateness, meta=json.dumps(meta))

            written = write_or_rescue(path, write, log, "flight log")  # a failed write keeps the flight
            log.info("flight log written to %s", written)
