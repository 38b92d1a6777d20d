"""One vehicle of the plant process (issue 3; issue 10: a process simulates one or several): its Zenoh
callbacks, its ``PlantCore``, delay line, watchdog, tracker, link statistics, publishers, liveliness token and
lockstep loop. The process shell (``plant/process.py``) owns the session, the signals and the one paced
realtime loop that ticks every vehicle (``plant/realtime.py``); see there for the modes.

The command watchdog runs on arrival times (wall clock), so long injected delays never trip it. When it
expires the rotors go to the configured failsafe (realtime) and the plant says so; lockstep holds sim
time instead (nothing to simulate without commands) and also reports it. In realtime the injected loss is
decided when a command reaches the plant, before the watchdog and the delay line: a lost command never
arrived, so a loss burst longer than the watchdog trips the failsafe and short losses do not (in lockstep
a lost command still completes its step with the held command, as in the in-process runner).
"""

from __future__ import annotations

import threading
import time
import tomllib

import numpy as np
import zenoh

from plant.core import GridProfile, PlantCore
from plant.crash import divergence_ends_session, session_ground_z_m
from plant.deadlines import DeadlineWatch
from plant.flight_report import FlightReport
from plant.link import AgeStats, CommandTracker, Watchdog
from plant.publishing import StatePublisher, Telemetry
from qdelay_sitl import wire
from qdelay_sitl.delay import DelayLine, profile_from_config
from qdelay_sitl.delay.directions import direction_profiles
from qdelay_sitl.strict import ConfigError
from qdelay_sitl.wire import keys
from qdelay_sitl.zenoh_session import undeclare_quietly

GATEWAY_WAIT_LOG_S = 5.0


class PlantNode:
    """One vehicle of the plant process: its Zenoh callbacks, core and lockstep loop. It owns its state
    publisher (with the state delay line) and telemetry (``plant/publishing.py``) and its flight report
    (``flight_report.py``); realtime stepping (``realtime.py``) drives it through ``RealtimeNode``."""

    def __init__(self, cfg, scen, stop: threading.Event, log, warm: bool = True) -> None:
        self.cfg, self.scen, self.stop, self.log = cfg, scen, stop, log
        ps = cfg.plant
        self.realtime = cfg.mode == "realtime"
        # the scenario's delay_state_share of [delay] rides the state path, the rest the command path, as the
        # in-process runner splits it (delay/directions.py); [plant] delay_path = "state" | "both" instead
        # puts [plant] state_delay on the state path (sitl.py refuses the two together)
        cmd_profile, state_profile = direction_profiles(
            profile_from_config(scen.delay, scen.base_dir, source=scen.source), scen.delay_state_share)
        if ps.delay_path == "state":
            cmd_profile = None
        self.core = PlantCore(scen, cfg.split, cmd_profile, pop_every_substep=self.realtime,
                              controller_kind=cfg.controller)
        if cmd_profile is None:  # all of the delay on the state path: none on the commands
            self.core.set_profile(None)
        if self.realtime:  # a vehicle that comes down rests on the ground; the session goes on (plant/crash.py)
            self.core.pp.ground_z[0] = session_ground_z_m(scen.ground_z_m, self.core.ref_p, self.core.x)
            self.core.divergence_stops = divergence_ends_session(cfg.mavlink)
        # load the numba kernels now (a first call costs ~0.3 s warm, tens of seconds cold), not inside the
        # paced loop, where a cold compile also delayed a Ctrl-C past the launcher's 1.5 s: the plant step and
        # the bound verdict (lockstep's step), and the distance realtime's end of a step computes
        if warm:  # once per process (the kernels are the process's): a fleet warms with its first vehicle
            w = PlantCore(scen, cfg.split, None, controller_kind=cfg.controller)
            w.push_command(0, w.hold0)
            w.step_lockstep()
            w.physics(0, w.begin_step())
            w.end_step()
        if ps.delay_path in ("state", "both"):
            state_profile = profile_from_config(ps.state_delay, cfg.source.resolve().parent, source=cfg.source,
                                                key="plant.state_delay")
        state_line = None  # on the control grid, as the command line (GridProfile: the runner's expressions)
        if state_profile is not None:
            state_line = DelayLine(GridProfile(state_profile, self.core.k_steps, self.core.dtc))
        self.vh = wire.vehicle_hash(cfg.vehicle_id)
        self.states = StatePublisher(self.vh, state_line)
        self.telemetry = Telemetry(self.vh, ps.link_rate_hz)
        self.report = FlightReport(cfg, scen, log)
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
        self.in_failsafe = False
        self.failsafe_events = 0
        self.gateway_alive = threading.Event()
        self.t0 = time.monotonic()
        self.session = None
        self.handshake = False
        self._progress = 0.0
        self.released = False  # set (under the lock) before the session closes: callbacks publish nothing after
        self.deadlines: DeadlineWatch | None = None  # realtime: from the flight's start (start_clock)

    # ---- Zenoh callbacks (Zenoh threads) -------------------------------------------------------------
    def _on_command(self, sample: zenoh.Sample) -> None:
        self.on_command_bytes(sample.payload, sample.key_expr)

    def on_command_bytes(self, payload, key) -> None:
        """A command sample (wire bytes) received on ``key`` (a Zenoh key, or the local lockstep link)."""
        now = time.monotonic()
        try:
            msg = wire.decode(payload, expect_kind=self.cmd_kind, expect_vehicle=self.vh)
        except wire.WireError as e:
            with self.lock:
                self.decode.failed(str(key), e)
            return
        with self.cv:
            if self.released:  # the flight is over (its report is being written) or the session closes
                return
            fresh = self.tracker.arrived(msg.seq)  # transport: duplicates, reordering, gaps
            live = self.realtime and not self.handshake
            if fresh and live and self.core.line.drop_lost(msg.seq):
                return  # injected loss: this command never arrived, so the watchdog sees the gap
            self.watchdog.arrived(now)
            if self.in_failsafe:
                self.in_failsafe = False
                self.core.failsafe = None
                self.log.warning("commands resumed (seq %d): leaving failsafe", msg.seq)
            age = self.ages.answered(msg.seq, now)
            if self.deadlines is not None and live:  # realtime, once the flight's clock runs
                self.deadlines.command(age)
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
        cmd, state = direction_profiles(prof, self.scen.delay_state_share)
        with self.lock:
            self.core.set_profile(cmd)
            if state is not None and self.states.line is not None:
                self.states.line.profile = GridProfile(state, self.core.k_steps, self.core.dtc)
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

    # ---- what goes out ---------------------------------------------------------------------------------
    def publish_state(self, now_wall: float) -> bool:
        """The state of control step ``core.k`` with its delay echo (the age of the command in force when it
        took effect), through the state line on its clock (flight wall time in realtime, sim time in
        lockstep; the realtime start handshake goes past it); its send time counted for the command ages.
        False: the state line delivered nothing yet, nothing went out and nothing is owed (the watchdog
        counts from the first state sent)."""
        core = self.core
        k = core.k
        t_line = now_wall - self.t0 if self.realtime else core.t_s
        sent = self.states.publish(k, core.t_s, core.state_for_step(), core.line.stats.last_delay_s, t_line,
                                   direct=self.handshake)
        with self.lock:
            if not sent:
                self.watchdog.owe_nothing()
                return False
            self.ages.sent(k, now_wall)
            self.watchdog.sent(now_wall, core.dtc if self.realtime and not self.handshake else None)
        return True

    def link_stats(self) -> wire.LinkStats:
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
        if self.telemetry.link_due(now_wall, force):
            with self.lock:
                stats = self.link_stats()
            self.telemetry.put_link(self.core.t_s, stats)

    def _maybe_status(self, now_wall: float) -> None:
        """Split "outer": the onboard loop's status for the gateway, when due."""
        if not self.telemetry.status_due(now_wall):
            return
        with self.lock:
            status = self.core.onboard_status(self.config_rejected)
            k, t = self.core.k, self.core.t_s
        self.telemetry.put_status(k, t, status)

    def publish_telemetry(self, now_wall: float) -> None:
        self._maybe_link(now_wall)
        self._maybe_status(now_wall)

    # ---- realtime start (plant/realtime.py) -----------------------------------------------------------
    def handshake_begin(self) -> None:
        self.handshake = True

    def handshake_answered(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for the command answering state 0; True once it came."""
        with self.cv:
            return self.cv.wait_for(lambda: 0 in self.pending, timeout_s)

    def handshake_end(self) -> None:
        with self.cv:
            self.handshake = False
            self.pending.clear()
            self.tracker = CommandTracker()
            self.ages = AgeStats()

    def start_clock(self, t0: float) -> None:
        """The wall clock of the flight starts at ``t0`` (monotonic [s]): the watchdog armed, deadlines kept."""
        self.t0 = t0
        self.watchdog.arm(t0)
        self.deadlines = DeadlineWatch(self.core.dtc, t0)

    # ---- helpers ----------------------------------------------------------------------------------------
    def check_watchdog(self, now_wall: float) -> None:
        if not self.in_failsafe and self.watchdog.expired(now_wall):
            self.in_failsafe = True
            self.failsafe_events += 1
            if self.realtime:
                self.core.failsafe = self.failsafe_rotor
            wd = self.watchdog
            own = f" ({wd.excused_s:.3f} s of it the plant's own stall, not counted)" if wd.excused_s > 0 else ""
            self.log.error(
                "FAILSAFE: no command for %.3f s (watchdog %.3f s): rotors -> %s %s%s",
                now_wall - wd.last_arrival_s, wd.timeout_s, self.cfg.plant.failsafe,
                "(sim time held)" if not self.realtime else f"{self.failsafe_rotor[0]:.1f} rad/s", own,
            )

    def log_events(self) -> None:
        for text in self.core.events:
            self.log.info("%s", text)
        self.core.events.clear()

    def wait_for_gateway(self) -> bool:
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
        if seq != core.k or core.done or self.stop.is_set() or self.released:
            return
        core.push_command(seq, values)
        core.step_lockstep()
        if core.events:
            self.log_events()
        self._progress = time.monotonic()
        if core.done:
            self.cv.notify_all()
            return
        self._lockstep_publish(self._progress)
        self._maybe_link(self._progress)
        self._maybe_status(self._progress)

    def _lockstep_publish(self, now: float) -> None:
        """Send the state of step ``core.k``; while the state line has delivered none yet, the gateway has
        nothing to answer, so those steps are flown on the held trim without a command (the in-process
        runner's ``commands_unsent``) until one goes out or the flight ends."""
        core = self.core
        while not self.publish_state(now) and not core.done:
            core.step_lockstep()
            if core.events:
                self.log_events()
        if core.done:
            self.cv.notify_all()

    def run_lockstep(self) -> None:
        core = self.core
        resend = self.cfg.plant.resend_s
        now = time.monotonic()
        self.watchdog.arm(now)
        with self.cv:
            self._progress = now
            self._lockstep_publish(now)
            while not core.done and not self.stop.is_set():
                k = core.k
                self.cv.wait(resend)
                now = time.monotonic()
                if core.k == k and not core.done and now - self._progress >= resend:
                    self.check_watchdog(now)
                    self.publish_state(now)  # command lost or gateway not listening yet: ask again
                    self.report.states_resent += 1  # its answer, if the first one also comes, is a duplicate
                    self._maybe_link(now)

    # ---- on the process's session ---------------------------------------------------------------------
    def declare(self, s: zenoh.Session) -> None:
        """Declare this vehicle's publishers, subscribers and liveliness token on session ``s`` and log its
        ready line (``plant up: vehicle <id>``)."""
        cfg, log = self.cfg, self.log
        vid = cfg.vehicle_id
        self.session = s
        self.states.declare(s, vid)
        self.telemetry.declare(s, vid, onboard_status=cfg.split == "outer")
        s.declare_subscriber(keys.command(vid, cfg.split), zenoh.handlers.Callback(self._on_command, indirect=False))
        s.declare_subscriber(keys.delay_set(vid), zenoh.handlers.Callback(self._on_delay_set))
        if cfg.split == "outer":
            s.declare_subscriber(keys.onboard_config(vid), zenoh.handlers.Callback(self._on_onboard_config))
        s.liveliness().declare_subscriber(keys.alive(vid, "gateway"),
                                          zenoh.handlers.Callback(self._on_gateway_alive), history=True)
        self.token = s.liveliness().declare_token(keys.alive(vid, "plant"))
        log.info("plant up: vehicle %s, scenario %s, mode %s, split %s, %s of %.4f s, delay %s",
                 vid, self.scen.name, cfg.mode, cfg.split, self.core.length_text, self.core.dtc,
                 self.core.profile.describe() if self.core.profile else "none")
        if self.realtime:
            log.info("ground at z = %.3f m: a vehicle that comes down rests there and the session goes on%s",
                     self.core.pp.ground_z[0],
                     "" if self.core.divergence_stops else " (no divergence stop: a ground station flies it)")

    def finish(self, wall: float, cpu: float) -> None:
        """After the flight: commands stop counting (a command arriving now no longer changes the tracker,
        the ages or the delay line, which the report reads: one appended while a column was copied broke
        the report at the end of a 30 min soak), the last link statistics, the report and log, and the
        token withdrawn (the gateway's --result waits for it going, after the log is written)."""
        with self.lock:
            self.released = True
        self._maybe_link(time.monotonic(), force=True)
        with self.lock:
            stats = self.link_stats()
        self.report.write(self.core, self.ages, stats, self.failsafe_events, self.config_rejected, wall, cpu)
        self.release()

    def release(self) -> None:
        """Before the session closes: callbacks publish nothing any more (a put racing the close raises in
        a Zenoh thread; the gateway's hung its exit) and the liveliness token is withdrawn."""
        with self.lock:
            self.released = True
        token, self.token = getattr(self, "token", None), None
        undeclare_quietly(token)
