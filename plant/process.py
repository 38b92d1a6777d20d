"""``qdelay-plant --config FILE``: the simulated quadrotor as a Zenoh process (issue 3).

Publishes ``qdelay/<vehicle>/state`` once per control step, receives rotor commands (split "full") or
outer commands (split "outer", attitude loop onboard) on ``.../motors`` / ``.../outer``, applies them
through the delay line, declares ``.../alive/plant``, publishes ``.../link`` statistics, accepts a new
delay profile on ``.../delay/set`` (TOML text of a profile table) while running. Split "outer": takes
the attitude-loop parameters the gateway sends on ``.../onboard/config`` (checked, applied at the next
control-step boundary; a bad sample is dropped, counted and logged once) and publishes the onboard
loop's status (config applied, k_hat_q, actual rotor speeds) on ``.../onboard/status`` at
``ONBOARD_STATUS_RATE_HZ`` (wall clock).

Modes:
* ``lockstep``: control step k is simulated only once the command for state k arrived (the state is
  re-sent every ``resend_s`` until it does); injected delay in sim time. Deterministic.
* ``realtime``: physics paced by the wall clock (one RK4 step per ``physics_dt_s``); commands enter
  the delay line at their measured arrival time, the injected delay adds on top, the line is read
  every physics step (split "full") or control step (split "outer").

The command watchdog runs on arrival times (wall clock), so long injected delays never trip it. When it
expires the rotors go to the configured failsafe (realtime) and the plant says so; lockstep holds sim
time instead (nothing to simulate without commands) and also reports it. In realtime the injected loss is
decided when a command reaches the plant, before the watchdog and the delay line: a lost command never
arrived, so a loss burst longer than the watchdog trips the failsafe and short losses do not (in lockstep
a lost command still completes its step with the held command, as in the in-process runner).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import threading
import time
import tomllib
from pathlib import Path

import numpy as np
import zenoh

from plant.core import PlantCore
from plant.crash import divergence_ends_session, session_ground_z_m
from plant.link import AGE_BIN_EDGES_S, AgeStats, CommandTracker, Watchdog
from qdelay_sitl import keys, wire
from qdelay_sitl.affinity import colocate_lockstep
from qdelay_sitl.config.sitl import check_no_conflict, cli_overrides, load_sitl_config
from qdelay_sitl.config.strict import ConfigError
from qdelay_sitl.delay import DelayLine, profile_from_config
from qdelay_sitl.procutil import add_process_arguments, setup_logging, stop_event_on_signals
from qdelay_sitl.zenoh_session import close_quietly, open_session

GATEWAY_WAIT_LOG_S = 5.0
ONBOARD_STATUS_RATE_HZ = 50.0  # onboard status publication rate (wall clock), split "outer"


def _percentiles(a, qs=(50, 99)) -> list[float]:
    a = np.asarray(a, float)
    return [float(np.percentile(a, q)) if a.size else math.nan for q in qs]


class PlantNode:
    def __init__(self, cfg, scen, stop: threading.Event, log) -> None:
        self.cfg, self.scen, self.stop, self.log = cfg, scen, stop, log
        ps = cfg.plant
        self.realtime = cfg.mode == "realtime"
        cmd_profile = profile_from_config(scen.delay, scen.base_dir, source=scen.source)
        if ps.delay_path == "state":
            cmd_profile = None
        self.core = PlantCore(scen, cfg.split, cmd_profile, pop_every_substep=self.realtime,
                              controller_kind=cfg.controller)
        if ps.delay_path == "state":
            self.core.line = DelayLine(None)
        if self.realtime:  # a vehicle that comes down rests on the ground; the session goes on (plant/crash.py)
            self.core.pp.ground_z[0] = session_ground_z_m(scen.ground_z_m, self.core.ref_p, self.core.x)
            self.core.divergence_stops = divergence_ends_session(cfg.gateway.mavlink)
        # load the numba kernels now (a first call costs ~0.3 s warm, tens of seconds cold), not inside the
        # paced loop, where a cold compile also delayed a Ctrl-C past the launcher's 1.5 s: lockstep's step
        # and realtime's per-substep physics are different kernels
        warm = PlantCore(scen, cfg.split, None, controller_kind=cfg.controller)
        warm.push_command(0, warm.hold0)
        warm.step_lockstep()
        warm.physics(0, warm.begin_step())
        self.state_line = None
        if ps.delay_path in ("state", "both"):
            self.state_line = DelayLine(
                profile_from_config(ps.state_delay, cfg.source.resolve().parent, source=cfg.source,
                                    key="plant.state_delay"))
        self.vh = wire.vehicle_hash(cfg.vehicle_id)
        self.cmd_kind = wire.Kind.ROTOR if cfg.split == "full" else wire.Kind.OUTER
        v = scen.vehicle
        self.failsafe_rotor = (np.full(4, v.rotor_speed_min_rad_s) if ps.failsafe == "cut"
                               else np.full(4, v.hover_rotor_speed_rad_s))
        self.lock = threading.RLock()  # re-entered: a lockstep step runs inside the command callback
        self.cv = threading.Condition(self.lock)
        self.pending: dict[int, np.ndarray] = {}
        self.tracker = CommandTracker()
        self.watchdog = Watchdog(ps.watchdog_s)
        self.ages = AgeStats()
        self.decode = wire.DecodeCounter(log)
        self.config_refused = wire.DecodeCounter(log)  # onboard configs that decoded but were refused
        self.config_rejected = 0  # onboard config samples dropped (malformed or refused)
        self._last_status = 0.0
        self.status_pub = None
        self.in_failsafe = False
        self.failsafe_events = 0
        self.gateway_alive = threading.Event()
        self.t0 = time.monotonic()
        self.delay_errors: list[float] = []
        self.period_lateness: list[float] = []
        self.state_intervals: list[float] = []
        self._last_link = 0.0
        self._link_seq = 0
        self.session = None
        self.handshake = False
        self._progress = 0.0

    # ---- Zenoh callbacks (Zenoh threads) -------------------------------------------------------------
    def _on_command(self, sample: zenoh.Sample) -> None:
        now = time.monotonic()
        try:
            msg = wire.decode(sample.payload, expect_kind=self.cmd_kind, expect_vehicle=self.vh)
        except wire.WireError as e:
            with self.lock:
                self.decode.failed(str(sample.key_expr), e)
            return
        with self.cv:
            fresh = self.tracker.arrived(msg.seq)  # transport: duplicates, reordering, gaps
            live = self.realtime and not self.handshake
            if fresh and live and self.core.line.drop_lost(msg.seq):
                return  # injected loss: this command never arrived, so the watchdog sees the gap
            self.watchdog.arrived(now)
            if self.in_failsafe:
                self.in_failsafe = False
                self.core.failsafe = None
                self.log.warning("commands resumed (seq %d): leaving failsafe", msg.seq)
            self.ages.answered(msg.seq, now)
            if not fresh:
                return
            if self.handshake:
                self.pending[msg.seq] = msg.values
                self.cv.notify()
            elif self.realtime:
                self.core.push_command(msg.seq, msg.values, t_arrival_s=now - self.t0, loss_drawn=True)
            else:
                self._lockstep_advance(msg.seq, msg.values)

    def _on_gateway_alive(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self.gateway_alive.set()
            self.log.info("gateway alive (%s)", sample.key_expr)
        else:
            self.gateway_alive.clear()
            self.log.warning("gateway liveliness lost (%s)", sample.key_expr)

    def _on_delay_set(self, sample: zenoh.Sample) -> None:
        text = sample.payload.to_bytes().decode("utf-8", errors="replace")
        try:
            table = tomllib.loads(text)
            prof = profile_from_config(table, self.cfg.source.resolve().parent,
                                       source=str(sample.key_expr), key="delay")
        except (tomllib.TOMLDecodeError, ConfigError) as e:
            with self.lock:
                self.decode.failed(str(sample.key_expr), e)
            return
        with self.lock:
            self.core.set_profile(prof)
        self.log.info("delay profile changed: %s", prof.describe())

    def _on_onboard_config(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            msg = wire.decode(sample.payload, expect_kind=wire.Kind.ONBOARD_CONFIG, expect_vehicle=self.vh)
        except wire.WireError as e:
            with self.lock:
                self.decode.failed(key, e)
                self.config_rejected += 1
            return
        with self.lock:
            try:
                self.core.offer_onboard_config(msg.seq, msg.config)
            except ValueError as e:
                self.config_refused.failed(key, ValueError(f"onboard config #{msg.seq} refused, not applied: {e}"))
                self.config_rejected += 1

    # ---- helpers ----------------------------------------------------------------------------------------
    def _publish_state(self, now_wall: float) -> None:
        core = self.core
        k = core.k
        x = core.state_for_step()
        echo = core.line.stats.last_delay_s  # the delay echo: age of the command in force when it took effect
        echo = echo if math.isfinite(echo) and echo >= 0.0 else wire.NO_ECHO
        if self.state_line is not None:
            t_line = now_wall - self.t0 if self.realtime else core.t_s
            self.state_line.push(k, core.t_s, np.append(x, echo), t_line)
            delayed = self.state_line.pop_applied(t_line)
            x, echo = (self._x_initial, wire.NO_ECHO) if delayed is None else (delayed[:13], float(delayed[13]))
        self.state_pub.put(wire.encode_state(self.vh, k, core.t_s, x, delay_echo_s=echo))
        with self.lock:
            self.ages.sent(k, now_wall)

    def _check_watchdog(self, now_wall: float) -> None:
        if not self.in_failsafe and self.watchdog.expired(now_wall):
            self.in_failsafe = True
            self.failsafe_events += 1
            if self.realtime:
                self.core.failsafe = self.failsafe_rotor
            self.log.error(
                "FAILSAFE: no command for %.3f s (watchdog %.3f s): rotors -> %s %s",
                now_wall - self.watchdog.last_arrival_s, self.watchdog.timeout_s, self.cfg.plant.failsafe,
                "(sim time held)" if not self.realtime else f"{self.failsafe_rotor[0]:.1f} rad/s",
            )

    def _link_stats(self) -> wire.LinkStats:
        st = self.core.line.stats
        return wire.LinkStats(
            received=self.tracker.received, applied=st.applied, late=st.superseded,
            lost=self.tracker.lost + st.lost, duplicated=self.tracker.duplicated + st.duplicated,
            out_of_order=self.tracker.out_of_order + st.out_of_order, decode_errors=self.decode.count,
            flags=wire.FLAG_FAILSAFE if self.in_failsafe else 0, applied_delay_s=st.last_injected_delay_s,
            age_last_s=self.ages.last_s, age_p50_s=self.ages.percentile(50),
            age_p99_s=self.ages.percentile(99),
        )

    def _maybe_link(self, now_wall: float, force: bool = False) -> None:
        if force or now_wall - self._last_link >= 1.0 / self.cfg.plant.link_rate_hz:
            self._last_link = now_wall
            with self.lock:
                stats = self._link_stats()
            self.link_pub.put(wire.encode_link(self.vh, self._link_seq, self.core.t_s, stats))
            self._link_seq += 1

    def _maybe_status(self, now_wall: float) -> None:
        """Split "outer": the onboard loop's status for the gateway, at ``ONBOARD_STATUS_RATE_HZ``."""
        if self.status_pub is None or now_wall - self._last_status < 1.0 / ONBOARD_STATUS_RATE_HZ:
            return
        self._last_status = now_wall
        with self.lock:
            status = self.core.onboard_status(self.config_rejected)
            k, t = self.core.k, self.core.t_s
        try:
            self.status_pub.put(wire.encode_onboard_status(self.vh, k, t, status))
        except ValueError:  # a diverged run: nothing finite to report (the divergence test stops it)
            pass

    def _log_events(self) -> None:
        for text in self.core.events:
            self.log.info("%s", text)
        self.core.events.clear()

    def _wait_for_gateway(self) -> bool:
        waited = 0.0
        while not self.stop.is_set():
            if self.gateway_alive.wait(0.1):
                return True
            waited += 0.1
            if waited >= GATEWAY_WAIT_LOG_S:
                self.log.info("waiting for the gateway (qdelay/%s/alive/gateway) ...", self.cfg.vehicle_id)
                waited = 0.0
        return False

    # ---- loops ------------------------------------------------------------------------------------------
    def _lockstep_advance(self, seq: int, values: np.ndarray) -> None:
        """Called with the lock held when the command for state ``seq`` arrives (Zenoh thread): simulate
        control step k = seq and send the next state from right here, so a lockstep step costs no thread
        hand-off (the main thread only re-sends and watches)."""
        core = self.core
        if seq != core.k or core.done or self.stop.is_set():
            return
        core.push_command(seq, values)
        core.step_lockstep()
        if core.events:
            self._log_events()
        self._progress = time.monotonic()
        if core.done:
            self.cv.notify_all()
            return
        self._publish_state(self._progress)
        self._maybe_link(self._progress)
        self._maybe_status(self._progress)

    def _run_lockstep(self) -> None:
        core = self.core
        resend = self.cfg.plant.resend_s
        now = time.monotonic()
        self.watchdog.arm(now)
        with self.cv:
            self._progress = now
            self._publish_state(now)
            while not core.done and not self.stop.is_set():
                k = core.k
                self.cv.wait(resend)
                now = time.monotonic()
                if core.k == k and not core.done and now - self._progress >= resend:
                    self._check_watchdog(now)
                    self._publish_state(now)  # command lost or gateway not listening yet: ask again
                    self._maybe_link(now)

    def _handshake(self) -> bool:
        """Realtime start: re-send state 0 until its command comes back, so the wall clock starts only
        once the command path works end to end (routes between fresh sessions take a moment)."""
        self.handshake = True
        while not self.stop.is_set():
            self._publish_state(time.monotonic())
            with self.cv:
                if self.cv.wait_for(lambda: 0 in self.pending, self.cfg.plant.resend_s):
                    break
        with self.cv:
            self.handshake = False
            self.pending.clear()
            self.tracker = CommandTracker()
            self.ages = AgeStats()
        return not self.stop.is_set()

    def _run_realtime(self) -> None:
        if not self._handshake():
            return
        core = self.core
        total = core.k_steps * core.substeps
        dtp, sub = core.dtp, core.substeps
        self.t0 = time.monotonic()
        self.watchdog.arm(self.t0)
        cmd = None
        last_state_wall = math.nan
        last_applied = -1
        i = 0
        while i < total and not core.done and not self.stop.is_set():
            target = self.t0 + i * dtp
            d = target - time.monotonic()
            if d > 0:
                time.sleep(d)
            wall = time.monotonic()
            now = wall - self.t0
            j = i % sub
            if j == 0:
                self._publish_state(wall)
                self.period_lateness.append(now - core.t_s)
                if math.isfinite(last_state_wall):
                    self.state_intervals.append(wall - last_state_wall)
                last_state_wall = wall
            with self.lock:
                if j == 0:
                    self._check_watchdog(wall)
                    cmd = core.begin_step(now)
                    if core.events:
                        self._log_events()
                cmd = core.physics(j, cmd, now)
                st = core.line.stats
                if st.last_seq != last_applied and st.last_seq >= 0:
                    last_applied = st.last_seq
                    due = st.last_seq * core.dtc + st.last_delay_s
                    self.delay_errors.append(now - due)
                if j == sub - 1:
                    core.end_step()
            if j == sub - 1:
                self._maybe_link(wall)
                self._maybe_status(wall)
            i += 1

    def run(self) -> int:
        cfg, log = self.cfg, self.log
        vid = cfg.vehicle_id
        self._x_initial = self.core.state_for_step()
        self.session = open_session(cfg.plant.zenoh, listen=cfg.plant.listen, connect=cfg.plant.connect,
                                    low_latency=not self.realtime, auth=cfg.plant.auth)
        s = self.session
        colocate_lockstep(cfg.lockstep_cpu, vid, cfg.mode, log)  # with the gateway, on one CPU
        cc = zenoh.CongestionControl.BLOCK
        try:
            self.state_pub = s.declare_publisher(keys.state(vid), congestion_control=cc, express=True)
            self.link_pub = s.declare_publisher(keys.link(vid), congestion_control=cc)
            s.declare_subscriber(keys.command(vid, cfg.split),
                                 zenoh.handlers.Callback(self._on_command, indirect=False))
            s.declare_subscriber(keys.delay_set(vid), zenoh.handlers.Callback(self._on_delay_set))
            if cfg.split == "outer":
                self.status_pub = s.declare_publisher(keys.onboard_status(vid), congestion_control=cc)
                s.declare_subscriber(keys.onboard_config(vid), zenoh.handlers.Callback(self._on_onboard_config))
            s.liveliness().declare_subscriber(keys.alive(vid, "gateway"),
                                              zenoh.handlers.Callback(self._on_gateway_alive), history=True)
            token = s.liveliness().declare_token(keys.alive(vid, "plant"))
            log.info("plant up: vehicle %s, scenario %s, mode %s, split %s, %d steps of %.4f s, delay %s",
                     vid, self.scen.name, cfg.mode, cfg.split, self.core.k_steps, self.core.dtc,
                     self.core.profile.describe() if self.core.profile else "none")
            if self.realtime:
                log.info("ground at z = %.3f m: a vehicle that comes down rests there and the session goes on%s",
                         self.core.pp.ground_z[0],
                         "" if self.core.divergence_stops else " (no divergence stop: a ground station flies it)")
            if not self._wait_for_gateway():
                return 0
            wall0, cpu0 = time.monotonic(), time.process_time()
            if self.realtime:
                self._run_realtime()
            else:
                self._run_lockstep()
            wall, cpu = time.monotonic() - wall0, time.process_time() - cpu0
            self._maybe_link(time.monotonic(), force=True)
            self._report(wall, cpu)
            token.undeclare()
        finally:
            close_quietly(s)
        return 0

    def _report(self, wall: float, cpu: float) -> None:
        core, log = self.core, self.log
        sim = core.k * core.dtc
        with self.lock:
            stats = self._link_stats()
        age50, age99 = _percentiles(self.ages.samples)
        err50, err99 = _percentiles(self.delay_errors)
        iv = np.asarray(self.state_intervals) - core.dtc
        jit50, jit99 = _percentiles(np.abs(iv))
        meta = {
            "mode": self.cfg.mode, "split": self.cfg.split, "scenario": self.scen.name,
            "controller": self.cfg.controller or self.scen.controller.kind,
            "steps": core.k, "k_steps": core.k_steps,
            "complete": core.k >= core.k_steps or core.stopped_at >= 0,
            "stopped_at_step": core.stopped_at, "log_every": core.log_every,
            "sim_s": sim, "wall_s": wall, "cpu_s": cpu,
            "realtime_factor": sim / wall if wall > 0 else math.nan,
            "age_p50_s": age50, "age_p99_s": age99, "delay_error_p50_s": err50, "delay_error_p99_s": err99,
            "period_jitter_p50_s": jit50, "period_jitter_p99_s": jit99,
            "failsafe_events": self.failsafe_events,
            "onboard_config_seq": core.onboard_config_seq,
            "onboard_configs_applied": core.onboard_configs_applied,
            "onboard_config_rejected": self.config_rejected,
            "link": stats.__dict__,
        }
        log.info(
            "flight %s: %d/%d steps, sim %.3f s in wall %.3f s (%.1fx), cpu %.3f s; age p50 %.3f ms"
            " p99 %.3f ms; delay error p50 %.3f ms p99 %.3f ms; period jitter p50 %.3f ms p99 %.3f ms;"
            " onboard configs applied %d (last #%d), dropped %d; link %s",
            "done" if meta["complete"] else "stopped", core.k, core.k_steps, sim, wall,
            meta["realtime_factor"], cpu, 1e3 * age50, 1e3 * age99, 1e3 * err50, 1e3 * err99, 1e3 * jit50,
            1e3 * jit99, core.onboard_configs_applied, core.onboard_config_seq, self.config_rejected, stats,
        )
        path = self.cfg.plant.log
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            arrays = core.log.as_arrays()
            tmp = path.with_name(path.name + ".tmp.npz")
            np.savez(tmp, **arrays, ages_s=self.ages.samples, age_hist_counts=self.ages.counts,
                     age_bin_edges_s=AGE_BIN_EDGES_S, delay_errors_s=np.asarray(self.delay_errors),
                     state_intervals_s=np.asarray(self.state_intervals), meta=json.dumps(meta))
            os.replace(tmp, path)
            log.info("flight log written to %s", path)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="qdelay-plant", description="Simulated quadrotor over Zenoh (issue 3).")
    add_process_arguments(p)
    p.add_argument("--out", type=Path, help="write the flight log (plant.npz) in this directory")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    log = setup_logging("plant", args.log_level)
    stop = stop_event_on_signals()
    try:
        cfg, scen = load_sitl_config(args.config, scenario=args.scenario, controller=args.controller,
                                     extra=cli_overrides(args, "plant"),
                                     mode=args.mode)
        check_no_conflict(cfg)
        node = PlantNode(cfg, scen, stop, log)
    except ConfigError as e:
        log.error("bad configuration: %s", e)
        return 2
    try:
        return node.run()
    except ConfigError as e:
        log.error("bad configuration: %s", e)
        return 2
    except Exception:
        log.exception("plant failed")
        return 1


if __name__ == "__main__":
    sys.exit(main())
