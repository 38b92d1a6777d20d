"""The plant's realtime mode: the start handshake and ONE loop paced by the wall clock for every vehicle of
the process (issue 10): it wakes once per control period and runs each vehicle's control step that just
ended (``RealtimeStepper.step``: its physics ticks at their own flight times, the delay line read at
each, split "full" every physics step, split "outer" when a new command applies), then sends that
vehicle's next state. A fleet of N costs one wake-up per period, not one per physics tick and vehicle,
and its N states leave together, so their Zenoh sends (and the gateway's answers) come in one burst.

Stepping a period after it ended changes nothing a tick woken every physics step would give: a command
is stamped with its arrival time when it arrives (``PlantNode._on_command``, a Zenoh thread), so the
tick at t applies the newest command arrived by t whenever it is computed, and no state leaves before
its time. The state stream (the plant's only output) is the same; what the vehicle does between two
states is computed at the end of the period instead of during it. (Measured side by side,
``benchmarks/bench_fleet.py`` at N = 8: plant 0.53 vs 0.76 CPU, gateway 0.33 vs 0.49, same misses.)

``RealtimeStepper`` steps one vehicle through the narrow interface ``RealtimeNode`` (what of a
``plant.node.PlantNode`` realtime stepping uses, and nothing more), ``run_realtime`` the loop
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
from typing import Protocol

from plant.core import PlantCore
from plant.deadlines import DeadlineWatch
from plant.flight_report import FlightReport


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


class RealtimeNode(Protocol):
    """What realtime stepping and the start handshake use of a vehicle's node: its core, lock and logger, the
    report's columns, its deadline watch (made by ``start_clock``) and these calls."""

    core: PlantCore
    lock: threading.RLock
    log: object
    report: FlightReport
    deadlines: DeadlineWatch | None
    t0: float

    def start_clock(self, t0: float) -> None:
        """The flight's wall clock starts at ``t0``: the watchdog armed, ``deadlines`` made."""

    def check_watchdog(self, now_wall: float) -> None: ...

    def log_events(self) -> None: ...

    def publish_state(self, now_wall: float) -> bool: ...

    def publish_telemetry(self, now_wall: float) -> None:
        """The link statistics and onboard status, each if due."""

    def handshake_begin(self) -> None: ...

    def handshake_answered(self, timeout_s: float) -> bool: ...

    def handshake_end(self) -> None: ...


class RealtimeStepper:
    """Realtime start and control step of one vehicle (``node``: a ``RealtimeNode``)."""

    def __init__(self, node: RealtimeNode) -> None:
        self.node = node
        self._sched_name = ""
        self._last_applied = -1
        self._last_state_wall = math.nan

    def start(self, t0: float) -> None:
        """The wall clock of the flight starts at ``t0`` (monotonic [s]): state 0 goes out."""
        self.node.start_clock(t0)
        self._sched_name = _scheduler()
        self._last_applied = -1
        self._last_state_wall = math.nan
        if not self.node.core.done:
            self._publish(time.monotonic())

    def _publish(self, wall: float) -> None:
        """The state of control step ``core.k`` goes out at wall time ``wall`` (monotonic [s])."""
        node = self.node
        sent = node.publish_state(wall)  # False: the state line delivered nothing yet (plant/publishing.py)
        lateness = wall - node.t0 - node.core.t_s
        node.report.period_lateness.append(lateness)
        node.deadlines.tick(lateness)
        if not sent:
            return
        if math.isfinite(self._last_state_wall):
            node.report.state_intervals.append(wall - self._last_state_wall)
        self._last_state_wall = wall

    def step(self) -> None:
        """Control step k = ``core.k``, run once its period is over (wall time >= t0 + t_{k+1}): its
        ``substeps`` physics ticks at flight times t_k + j dtp, each reading the delay line at its own
        time. A command is stamped with its arrival time when it arrives (``_on_command``), so tick j
        applies exactly what a tick run at t_k + j dtp would have (and a command that came after that
        time is not applied early); the state x(t_{k+1}) then goes out, so no state leaves before its
        time and the only observable, the state stream, is the one a loop woken every physics step
        gives. The command watchdog is looked at once per control step, at t_k."""
        node = self.node
        core = node.core
        dtp = core.dtp
        with node.lock:
            t_k = core.t_s
            node.check_watchdog(node.t0 + t_k)
            cmd = core.begin_step(t_k)
            if core.events:
                node.log_events()
            line_stats = core.line.stats
            for j in range(core.substeps):
                t_j = t_k + j * dtp
                cmd = core.physics(j, cmd, t_j)
                if line_stats.last_seq != self._last_applied and line_stats.last_seq >= 0:
                    self._last_applied = line_stats.last_seq
                    node.report.delay_errors.append(t_j - (line_stats.last_seq * core.dtc + line_stats.last_delay_s))
            core.end_step()
        wall = time.monotonic()
        if not core.done:
            self._publish(wall)
        node.publish_telemetry(wall)
        if not node.deadlines.due(wall):  # the counters are read once per window, not every step
            return
        switches = resource.getrusage(resource.RUSAGE_SELF).ru_nivcsw
        steal = host_steal_s()
        with node.lock:  # the command counts come from Zenoh threads
            line = node.deadlines.report(wall, switches, self._sched_name, steal)
        if line is not None:
            node.log.warning("%s", line)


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
    steppers = [RealtimeStepper(v) for v in vehicles]
    t0 = time.monotonic()
    for s in steppers:
        s.start(t0)
    live = [s for s in steppers if not s.node.core.done]
    k = 1
    while live and not stop.is_set():
        d = t0 + k * dtc - time.monotonic()
        if d > 0:
            time.sleep(d)
        for s in live:
            s.step()
        live = [s for s in live if not s.node.core.done]
        k += 1
