"""The plant's realtime mode (mixin of ``plant.process.PlantNode``): the start handshake and the loop
paced by the wall clock, one RK4 step per ``physics_dt_s``; the delay line is read every physics step
(split "full") or control step (split "outer")."""

from __future__ import annotations

import math
import time

from plant.link import AgeStats, CommandTracker


class RealtimeLoop:
    """Realtime start and loop of one ``PlantNode``."""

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
        dtp, sub = core.dtp, core.substeps
        self.t0 = time.monotonic()
        self.watchdog.arm(self.t0)
        cmd = None
        last_state_wall = math.nan
        last_applied = -1
        i = 0
        while not core.done and not self.stop.is_set():  # done: the duration (if any) or a stop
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
