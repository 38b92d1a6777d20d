"""The plant's realtime mode: the start handshake and ONE loop paced by the wall clock for every vehicle of
the process (issue 10: a fleet costs one sleep per physics tick, not one per vehicle), one RK4 step per
``physics_dt_s`` and vehicle; the delay line is read every physics step (split "full") or control step
(split "outer"). ``RealtimeVehicle`` is a vehicle's part (mixin of ``plant.node.PlantNode``),
``run_realtime`` the loop (``plant/process.py`` calls it with one vehicle or several).

The loop ends when every vehicle's flight is done (``core.done``: its duration, or its divergence stop)
or on the stop event, never on a step count computed up front.
"""

from __future__ import annotations

import math
import threading
import time

from plant.link import AgeStats, CommandTracker


class RealtimeVehicle:
    """Realtime start and physics tick of one ``PlantNode``."""

    def _handshake_begin(self) -> None:
        self.handshake = True

    def _handshake_answered(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for the command answering state 0; True once it came."""
        with self.cv:
            return self.cv.wait_for(lambda: 0 in self.pending, timeout_s)

    def _handshake_end(self) -> None:
        with self.cv:
            self.handshake = False
            self.pending.clear()
            self.tracker = CommandTracker()
            self.ages = AgeStats()

    def rt_start(self, t0: float) -> None:
        """The wall clock of the flight starts at ``t0`` (monotonic [s])."""
        self.t0 = t0
        self.watchdog.arm(t0)
        self._rt_cmd = None
        self._rt_last_state_wall = math.nan
        self._rt_last_applied = -1

    def rt_tick(self, i: int, wall: float) -> None:
        """Physics tick ``i`` of the flight at wall time ``wall`` (monotonic [s]): at a control step's first
        tick the state goes out and the newest command is applied; one RK4 step; at its last tick the step
        ends (divergence test, log) and the link statistics / onboard status go out at their rates."""
        core = self.core
        sub = core.substeps
        now = wall - self.t0
        j = i % sub
        if j == 0:
            self._publish_state(wall)
            self.period_lateness.append(now - core.t_s)
            if math.isfinite(self._rt_last_state_wall):
                self.state_intervals.append(wall - self._rt_last_state_wall)
            self._rt_last_state_wall = wall
        with self.lock:
            if j == 0:
                self._check_watchdog(wall)
                self._rt_cmd = core.begin_step(now)
                if core.events:
                    self._log_events()
            self._rt_cmd = core.physics(j, self._rt_cmd, now)
            st = core.line.stats
            if st.last_seq != self._rt_last_applied and st.last_seq >= 0:
                self._rt_last_applied = st.last_seq
                self.delay_errors.append(now - (st.last_seq * core.dtc + st.last_delay_s))
            if j == sub - 1:
                core.end_step()
        if j == sub - 1:
            self._maybe_link(wall)
            self._maybe_status(wall)


def handshake(vehicles: list, stop: threading.Event, resend_s: float) -> bool:
    """Realtime start: re-send every vehicle's state 0 until its command comes back, so the wall clock
    starts only once each command path works end to end (routes between fresh sessions take a moment)."""
    for v in vehicles:
        v._handshake_begin()
    waiting = list(vehicles)
    while waiting and not stop.is_set():
        now = time.monotonic()
        for v in waiting:
            v._publish_state(now)
        deadline = now + resend_s
        while waiting and not stop.is_set():
            left = deadline - time.monotonic()
            if left <= 0 or not waiting[0]._handshake_answered(left):
                break
            waiting.pop(0)
        waiting = [v for v in waiting if not v._handshake_answered(0.0)]
    for v in vehicles:
        v._handshake_end()
    return not stop.is_set()


def run_realtime(vehicles: list, stop: threading.Event, resend_s: float) -> None:
    """The handshake, then every vehicle ticked once per physics step on one wall clock until all are done."""
    if not handshake(vehicles, stop, resend_s):
        return
    dtp = vehicles[0].core.dtp
    sub = vehicles[0].core.substeps
    if any(v.core.dtp != dtp or v.core.substeps != sub for v in vehicles):
        raise ValueError("the vehicles of one plant process must share physics_dt_s and control_dt_s")
    t0 = time.monotonic()
    # vehicle n starts its control steps n % substeps physics ticks after vehicle 0: the fleet's state
    # samples, their commands and the control-step work spread over the period instead of all in one tick
    offsets = [n % sub for n in range(len(vehicles))]
    for v, off in zip(vehicles, offsets, strict=True):
        v.rt_start(t0 + off * dtp)
    live = [(v, off) for v, off in zip(vehicles, offsets, strict=True) if not v.core.done]
    i = 0
    while live and not stop.is_set():
        d = t0 + i * dtp - time.monotonic()
        if d > 0:
            time.sleep(d)
        wall = time.monotonic()
        for v, off in live:
            if i >= off:
                v.rt_tick(i - off, wall)
        if i % sub == sub - 1:
            live = [(v, off) for v, off in live if not v.core.done]
        i += 1
