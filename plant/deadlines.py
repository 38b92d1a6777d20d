"""Control deadlines as the plant sees them in realtime mode, told in its own log while they are being missed
(issue 26): a command is late when it arrives more than one control period after its state was sent; the
plant's loop is late when a control step's state goes out more than one period after its time.

``DeadlineWatch`` (pure: the caller gives it the ages, lateness and clock) counts both over a window of
wall time; at the end of a window in which more than ``threshold`` of the commands were late it returns
one line saying how many, how late, and the cause it can tell:

* **not scheduled**: the plant's own loop woke late in that window (its control steps ran after their
  time, so their states left late and every command answering them looks late too); with the process's
  involuntary context switches in the window (preempted by other work) when the caller passes them;
* **late command**: the plant ran on time but the answers came late: the state -> command round trip
  (router, gateway, controller) took too long;
* both, when both happened.

A late wake-up with no involuntary context switch means the process was runnable but no CPU ran it: on a
virtual machine the usual reason is the hypervisor (steal time: this machine's vCPUs given to other
guests), which no priority inside the guest can win back; the caller passes the machine's steal time so
the line can say so (measured here: 6.9 % of all CPU time since boot on a shared 2-vCPU VM).

The end-of-flight report (``plant/flight_report.py``) has the whole flight's figures; this is the live
account, so a user sees in the log when and why, not only that the p99 was bad.
"""

from __future__ import annotations

import math


class DeadlineWatch:
    """Late commands and late loop wake-ups of one vehicle, reported per window."""

    def __init__(self, period_s: float, start_s: float, window_s: float = 5.0, threshold: float = 0.01) -> None:
        self.period_s, self.window_s, self.threshold = period_s, window_s, threshold
        self._start_s = start_s
        self._switches0: int | None = None
        self._steal0_s: float | None = None
        self._reset()

    def _reset(self) -> None:
        self.commands = self.late_commands = self.ticks = self.late_ticks = 0
        self.worst_age_s = self.worst_tick_s = 0.0

    def command(self, age_s: float) -> None:
        """A command arrived ``age_s`` [s] after its state was sent (NaN: unknown state, not counted)."""
        if not math.isfinite(age_s):
            return
        self.commands += 1
        if age_s > self.period_s:
            self.late_commands += 1
            self.worst_age_s = max(self.worst_age_s, age_s)

    def tick(self, lateness_s: float) -> None:
        """A control step's state went out ``lateness_s`` [s] after its time."""
        self.ticks += 1
        if lateness_s > self.period_s:
            self.late_ticks += 1
            self.worst_tick_s = max(self.worst_tick_s, lateness_s)

    def due(self, now_s: float) -> bool:
        """The window has ended at ``now_s`` [s]: time to call ``report`` (and to read its counters)."""
        return now_s - self._start_s >= self.window_s

    def report(self, now_s: float, switches: int | None = None, scheduler: str = "",
               steal_s: float | None = None) -> str | None:
        """At the end of a window (``now_s`` [s] on the caller's clock): the line to log if it missed more
        than ``threshold`` of its deadlines, else None; a new window starts. ``switches``: the process's
        involuntary context switches so far (``resource.getrusage().ru_nivcsw``), ``scheduler`` its policy,
        ``steal_s``: the machine's CPU time taken by the hypervisor so far [s] (``/proc/stat`` steal)."""
        if not self.due(now_s):
            return None
        span = now_s - self._start_s
        preempted = None if switches is None or self._switches0 is None else switches - self._switches0
        stolen_s = None if steal_s is None or self._steal0_s is None else steal_s - self._steal0_s
        self._switches0, self._steal0_s, self._start_s = switches, steal_s, now_s
        c, lc, t, lt = self.commands, self.late_commands, self.ticks, self.late_ticks
        worst_age, worst_tick = self.worst_age_s, self.worst_tick_s
        self._reset()
        if c == 0 or lc / c <= self.threshold:
            return None
        p_ms = 1e3 * self.period_s
        causes = []
        if lt:
            sw = "" if preempted is None else f", the process preempted {preempted} times"
            if stolen_s is not None and stolen_s > 0.0:
                sw += (f"; the hypervisor took {1e3 * stolen_s:.0f} ms of this machine's CPU time in the window "
                       "(steal)")
            causes.append(f"not scheduled: the plant's loop woke late at {lt} of {t} control steps (up to "
                          f"{1e3 * worst_tick:.1f} ms{sw})")
        if not lt or lc > lt:
            causes.append("late command: the state -> command round trip (router, gateway) took longer than "
                          "the period while the plant " + ("mostly " if lt else "") + "ran on time")
        sched = f" [{scheduler}]" if scheduler else ""
        return (f"deadlines missed{sched}: {lc} of {c} commands ({100.0 * lc / c:.1f} %) in the last {span:.1f} s "
                f"came later than the {p_ms:.1f} ms period (up to {1e3 * worst_age:.1f} ms); " + "; ".join(causes))
