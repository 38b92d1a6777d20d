"""Real-time scheduling for the realtime processes (plant, gateway, router): SCHED_FIFO at a low priority
when the OS permits it, the normal scheduler otherwise (issue 10).

Why: with the normal scheduler (CFS) on a 2-core machine, a fleet's plant, gateway and router threads
all wake at every control boundary; a thread woken while both cores run another waits for a time slice
(milliseconds), which is what made 8 vehicles miss their 4 ms deadlines (``benchmarks/bench_fleet.py``:
2-26 % misses at N = 8 with CFS, 0.2-0.7 % with SCHED_FIFO, same code, same machine, same hour). A FIFO
thread runs as soon as a core is free of other FIFO threads and keeps it until it blocks; ours block
after every message (a sample's work is tens of microseconds), so they share the cores without slices,
and they preempt any normal-priority load on the machine (a build, a busy test neighbour).

Linux applies the policy per thread; a thread inherits its creator's policy when it is created. So
``request_realtime`` is called once on the main thread *before* the Zenoh session opens and before the
MAVLink threads start (it also sets the threads that already exist): every runtime thread the process
creates afterwards runs FIFO too. Numba's
kernel loading runs before it, under the normal scheduler (a cold compile must not hold a core).

Safety: the kernel's RT throttling (``/proc/sys/kernel/sched_rt_runtime_us``, 95 % by default) leaves
the machine responsive even if a FIFO thread spun. Not permitted (an unprivileged user without an
rtprio limit, a container without CAP_SYS_NICE) is not an error: one log line, normal scheduling.
Lockstep runs keep the normal scheduler (they are paced by messages, not by the clock).
"""

from __future__ import annotations

import argparse
import logging
import os
import threading

DEFAULT_PRIORITY = 10  # low among real-time priorities (1..99): below the kernel's own RT threads
MAX_PRIORITY = 99
# GIL hand-off: a thread that wants the GIL waits until the holder blocks or has run this long. Python's 5 ms
# default is longer than the 4 ms control period: a Zenoh callback carrying a command waited behind the
# plant's loop stepping a fleet (numba kernels hold the GIL) or a gateway thread building telemetry.
# QDELAY_SITL_GIL_SWITCH_S overrides it (0: keep Python's default), e.g. to measure side by side.
GIL_SWITCH_S = 0.0005


def check_priority(priority: int) -> int:
    """``priority`` as a SCHED_FIFO priority, 0 for "off".

    Raises:
        ValueError: not an integer in 0..99.
    """
    if isinstance(priority, bool) or not isinstance(priority, int) or not 0 <= priority <= MAX_PRIORITY:
        raise ValueError(f"real-time priority must be an integer 0..{MAX_PRIORITY} (0: off), got {priority!r}")
    return priority


def _threads() -> list[int]:
    """The calling thread first, then the process's other threads (Linux: /proc/self/task)."""
    try:
        others = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        others = []
    return [0] + [t for t in others if t != threading.get_native_id()]


def request_realtime(priority: int, log: logging.Logger) -> bool:
    """Put the process's threads (the calling one, those that exist, e.g. numpy's BLAS pool, and every
    thread created from now on) under SCHED_FIFO at ``priority`` (0: leave the scheduler as it is).
    Returns True if the policy is in force; logs one line either way."""
    gil = f"; GIL switch interval {1e3 * set_gil_switch_interval():.1f} ms"  # with either scheduler
    if check_priority(priority) == 0:
        return False
    if not hasattr(os, "sched_setscheduler"):
        log.info("real-time scheduling unavailable on this OS: normal scheduler%s", gil)
        return False
    try:
        for tid in _threads():
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as e:  # EPERM: no CAP_SYS_NICE / rtprio limit; EINVAL: no RT budget (a cgroup)
        log.info("real-time scheduling not permitted (%s): normal scheduler; a fleet on a busy machine may "
                 "miss control deadlines (README: real-time scheduling)%s", e.strerror or e, gil)
        return False
    log.info("real-time scheduling: SCHED_FIFO priority %d (this process's threads)%s", priority, gil)
    return True


def set_gil_switch_interval() -> float:
    """``sys.setswitchinterval`` for a realtime process: ``GIL_SWITCH_S`` unless ``QDELAY_SITL_GIL_SWITCH_S``
    says otherwise (0 or a bad value: Python's own). Returns the interval in force [s]."""
    import sys

    try:
        want = float(os.environ.get("QDELAY_SITL_GIL_SWITCH_S", GIL_SWITCH_S))
    except ValueError:
        want = 0.0
    if want > 0.0:
        sys.setswitchinterval(want)
    return sys.getswitchinterval()


def _priority_arg(text: str) -> int:
    try:
        return check_priority(int(text))
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def add_rt_priority_argument(p: argparse.ArgumentParser) -> None:
    """``--rt-priority N`` (argparse): the SCHED_FIFO priority of a realtime process, 0 to turn it off."""
    p.add_argument("--rt-priority", type=_priority_arg, default=DEFAULT_PRIORITY, metavar="N",
                   help=f"realtime mode: run under SCHED_FIFO priority N (1..{MAX_PRIORITY}) when the OS permits, "
                        f"else the normal scheduler; 0: off (default {DEFAULT_PRIORITY})")
