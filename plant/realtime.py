"""The plant's realtime mode: the start handshake and ONE loop paced by the wall clock for every vehicle of
the process (issue 10): it wakes once per control period and runs each vehicle's control step that just
ended (``RealtimeVehicle.rt_step``: its physics ticks at their own flight times, the delay line read at
each, split "full" every physics step, split "outer" when a new command applies), then sends that
vehicle's next state. A fleet of N costs one wake-up per period, not one per physics tick and vehicle,
and its N states leave together, so their Zenoh sends (and the gateway's answers) come in one burst.

Stepping a period after it ended changes nothing a tick woken every physics step would give: a command
is stamped with its arrival time when it arrives (``PlantNode._on_command``, a Zenoh thread), so the
tick at t applies the newest command arrived by t whenever it is computed, and no state leaves before
its time. The state stream (the plant's only output) is the same; what the vehicle does between two
states is computed at the end of the period instead of during it. (Measured side by side,
``benchmarks/bench_fleet.py`` at N = 8: plant 0.53 vs 0.76 CPU, gateway 0.33 vs 0.49, same misses.)

``RealtimeVehicle`` is a vehicle's part (mixin of ``plant.node.PlantNode``), ``run_realtime`` the loop
(``plant/process.py`` calls it with one vehicle or several). The loop ends when every vehicle's flight
is done (``core.done``: its duration, or its divergence stop) or on the stop event, never on a step
count computed up front.
"""

from __future__ import annotations

import math
import os
import resource
import threading
import time

from plant.deadlines import DeadlineWatch
from plant.link import AgeStats, CommandTracker


def _scheduler() -> str:
    try:
        return "SCHED_FIFO" if os.sched_getscheduler(0) == os.SCHED_FIFO else "normal scheduler"
    except (AttributeError, OSError):
        return ""


def host_steal_s() -> float | None:
    """CPU time the hypervisor has taken from this machine since boot [s] (``/proc/stat``'s steal column,
    all CPUs), or None where there is no such file (not Linux)."""
    try:
        with open("/proc/stat", "rb") as f:
            fields = f.readline().split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


class RealtimeVehicle:
    """Realtime start and control step of one ``PlantNode``."""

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

    def rt_start(self, t0: float) -> None:
        """The wall clock of the flight starts at ``t0`` (monotonic [s]): state 0 goes out."""
        self.t0 = t0
        self.watchdog.arm(t0)
        self.deadlines = DeadlineWatch(self.core.dtc, t0)
        self._sched_name = _scheduler()
        self._rt_last_applied = -1
        self._rt_last_state_wall = math.nan
        if not self.core.done:
            self._rt_publish(time.monotonic())

    def _rt_publish(self, wall: float) -> None:
        """The state of control step ``core.k`` goes out at wall time ``wall`` (monotonic [s])."""
        self.publish_state(wall)
        lateness = wall - self.t0 - self.core.t_s
        self.period_lateness.append(lateness)
        self.deadlines.tick(lateness)
        if math.isfinite(self._rt_last_state_wall):
            self.state_intervals.append(wall - self._rt_last_state_wall)
        self._rt_last_state_wall = wall

    def rt_step(self) -> None:
        """Control step k = ``core.k``, run once its period is over (wall time >= t0 + t_{k+1}): its
        ``substeps`` physics ticks at flight times t_k + j dtp, each reading the delay line at its own
        time. A command is stamped with its arrival time when it arrives (``_on_command``), so tick j
        applies exactly what a tick run at t_k + j dtp would have (and a command that came after that
        time is not applied early); the state x(t_{k+1}) then goes out, so no state leaves before its
        time and the only observable, the state stream, is the one a loop woken every physics step
        gives. The command watchdog is looked at once per control step, at t_k."""
        core = self.core
        dtp = core.dtp
        with self.lock:
            t_k = core.t_s
            self._check_watchdog(self.t0 + t_k)
            cmd = core.begin_step(t_k)
            if core.events:
                self._log_events()
            line_stats = core.line.stats
            for j in range(core.substeps):
                t_j = t_k + j * dtp
                cmd = core.physics(j, cmd, t_j)
                if line_stats.last_seq != self._rt_last_applied and line_stats.last_seq >= 0:
                    self._rt_last_applied = line_stats.last_seq
                    self.delay_errors.append(t_j - (line_stats.last_seq * core.dtc + line_stats.last_delay_s))
            core.end_step()
        wall = time.monotonic()
        if not core.done:
            self._rt_publish(wall)
        self._maybe_link(wall)
        self._maybe_status(wall)
        if not self.deadlines.due(wall):  # the counters are read once per window, not every step
            return
        switches = resource.getrusage(resource.RUSAGE_SELF).ru_nivcsw
        steal = host_steal_s()
        with self.lock:  # the command counts come from Zenoh threads
            line = self.deadlines.report(wall, switches, self._sched_name, steal)
        if line is not None:
            self.log.warning("%s", line)


def handshake(vehicles: list, stop: threading.Event, resend_s: float) -> bool:
    """Realtime start: re-send every vehicle's state 0 until its command comes back, so the wall clock
    starts only once each command path works end to end (routes between fresh sessions take a moment)."""
    for v in vehicles:
        v.handshake_begin()
    waiting = list(vehicles)
    while waiting and not stop.is_set():
        now = time.monotonic()
        for v in waiting:
            v.publish_state(now)
        deadline = now + resend_s
        while waiting and not stop.is_set():
            left = deadline - time.monotonic()
            if left <= 0 or not waiting[0].handshake_answered(left):
                break
            waiting.pop(0)
        waiting = [v for v in waiting if not v.handshake_answered(0.0)]
    for v in vehicles:
        v.handshake_end()
    return not stop.is_set()


def run_realtime(vehicles: list, stop: threading.Event, resend_s: float) -> None:
    """The handshake, then every vehicle's control step run once per control period on one wall clock
    (one wake-up per period for the whole fleet) until all are done."""
    if not handshake(vehicles, stop, resend_s):
        return
    dtc = vehicles[0].core.dtc
    if any(v.core.dtc != dtc or v.core.dtp != vehicles[0].core.dtp for v in vehicles):
        raise ValueError("the vehicles of one plant process must share physics_dt_s and control_dt_s")
    t0 = time.monotonic()
    for v in vehicles:
        v.rt_start(t0)
    live = [v for v in vehicles if not v.core.done]
    k = 1
    while live and not stop.is_set():
        d = t0 + k * dtc - time.monotonic()
        if d > 0:
            time.sleep(d)
        for v in live:
            v.rt_step()
        live = [v for v in live if not v.core.done]
        k += 1
