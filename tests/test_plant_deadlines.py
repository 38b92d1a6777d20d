"""The plant's live account of missed control deadlines (plant/deadlines.py, issue 26): nothing while at most
1 % of a window's commands are late; otherwise one line per window with the count, the worst age and the
cause it can tell (its own loop woke late: not scheduled; or the answers came late while it ran on time)."""

from __future__ import annotations

import math

from plant.deadlines import DeadlineWatch

P = 0.004


def _window(w: DeadlineWatch, ages, lateness, t_end: float, **kw):
    for a in ages:
        w.command(a)
    for x in lateness:
        w.tick(x)
    return w.report(t_end, **kw)


def test_given_few_late_commands_when_a_window_ends_then_nothing_is_said():
    w = DeadlineWatch(P, 0.0)
    assert _window(w, [0.001] * 995 + [0.006] * 5, [0.0] * 1000, 5.0) is None  # 0.5 %
    assert w.report(5.1) is None  # a new window has begun


def test_given_late_answers_while_the_plant_ran_on_time_when_reported_then_the_cause_is_late_commands():
    w = DeadlineWatch(P, 0.0)
    assert _window(w, [0.001] * 900 + [0.009] * 100, [0.0] * 1000, 4.9) is None  # window not over yet
    line = w.report(5.0, switches=10, scheduler="SCHED_FIFO")
    assert line is not None and "100 of 1000 commands (10.0 %)" in line and "up to 9.0 ms" in line
    assert "late command" in line and "not scheduled" not in line and "[SCHED_FIFO]" in line


def test_given_a_loop_that_woke_late_when_reported_then_the_cause_is_not_scheduled_with_the_preemptions():
    w = DeadlineWatch(P, 0.0)
    w.report(0.0, switches=100)  # too early: no window yet, but no baseline either
    w = DeadlineWatch(P, 0.0)
    assert _window(w, [0.001] * 10, [0.0] * 10, 5.0, switches=100) is None  # baseline of the switches
    line = _window(w, [0.002] * 50 + [0.012] * 50, [0.0] * 50 + [0.011] * 50, 10.0, switches=160)
    assert "not scheduled" in line and "50 of 100 control steps" in line and "preempted 60 times" in line
    assert "late command" not in line


def test_given_unknown_states_when_counted_then_they_are_not_commands():
    w = DeadlineWatch(P, 0.0)
    assert _window(w, [math.nan] * 10, [], 5.0) is None and w.commands == 0


def test_given_late_wakeups_while_the_hypervisor_took_the_cpu_then_the_line_says_steal():
    w = DeadlineWatch(P, 0.0)
    assert _window(w, [0.001] * 10, [0.0] * 10, 5.0, switches=0, steal_s=100.0) is None  # baselines
    line = _window(w, [0.012] * 50, [0.011] * 50, 10.0, switches=0, steal_s=100.25)
    assert "not scheduled" in line and "preempted 0 times" in line and "hypervisor took 250 ms" in line
    w2 = DeadlineWatch(P, 0.0)
    _window(w2, [0.001] * 10, [0.0] * 10, 5.0, steal_s=7.0)
    assert "hypervisor" not in _window(w2, [0.012] * 50, [0.011] * 50, 10.0, steal_s=7.0)  # none taken


def test_host_steal_time_is_read_from_proc_stat_when_there_is_one():
    import os

    from plant.realtime import host_steal_s

    s = host_steal_s()
    assert (s is None) == (not os.path.exists("/proc/stat"))
    assert s is None or (math.isfinite(s) and s >= 0.0)
