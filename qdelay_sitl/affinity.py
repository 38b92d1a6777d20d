"""Lockstep co-location: plant and gateway of one flight on one CPU (issue 3).

A lockstep flight is a strict ping-pong (state -> command -> next state): only one of the two
processes works at any moment. On separate CPUs every hand-off wakes an idle CPU (on this 2-core VM
that costs more than the Python work of a step); on one CPU it is a plain context switch. Measured
here: Python Zenoh ping-pong 5k -> 12-14k round trips/s, lockstep real-time factor 9.4x -> 16.6x
(medians of 4 interleaved 20 s flights).

``lockstep_cpu`` in the SITL config: ``"auto"`` (default) picks the CPU from the vehicle id (CRC-32
modulo the CPUs this process may use), so plant and gateway of one vehicle meet on one CPU and
flights of different vehicles spread over the CPUs; an integer picks that CPU; ``"off"`` leaves the
scheduler alone. Realtime flights are never pinned (their two processes work concurrently).
"""

from __future__ import annotations

import logging
import os
import zlib


def choose_cpu(setting: str | int, vehicle_id: str, allowed: set[int]) -> int | None:
    """The CPU a lockstep process of ``vehicle_id`` pins itself to, or None (do not pin).

    Raises ValueError if an explicit CPU is not among ``allowed``.
    """
    if setting == "off" or not allowed:
        return None
    cpus = sorted(allowed)
    if setting == "auto":
        return cpus[zlib.crc32(vehicle_id.encode("utf-8")) % len(cpus)]
    cpu = int(setting)
    if cpu not in allowed:
        raise ValueError(f"lockstep_cpu = {cpu} is not one of the CPUs this process may use {cpus}")
    return cpu


def pin_process(cpu: int) -> int:
    """Pin every thread of this process (Zenoh's runtime threads included; threads started later
    inherit it from their creators) to ``cpu``. Returns how many threads were pinned."""
    n = 0
    for tid in os.listdir("/proc/self/task"):
        try:
            os.sched_setaffinity(int(tid), {cpu})
            n += 1
        except (ProcessLookupError, PermissionError):  # a thread that just ended / not ours
            pass
    return n


def colocate_lockstep(setting: str | int, vehicle_id: str, mode: str, log: logging.Logger) -> int | None:
    """Apply ``lockstep_cpu`` for a process in ``mode``; call it once the Zenoh session is open.
    Returns the CPU pinned to, or None. Never fails the process: a refusal is logged."""
    if mode != "lockstep" or not hasattr(os, "sched_setaffinity"):
        return None
    try:
        cpu = choose_cpu(setting, vehicle_id, os.sched_getaffinity(0))
        if cpu is None:
            return None
        n = pin_process(cpu)
    except (ValueError, OSError) as e:
        log.warning("lockstep co-location skipped: %s", e)
        return None
    log.info("lockstep: %d threads pinned to CPU %d with the other process of vehicle %s "
             "(lockstep_cpu = %r)", n, cpu, vehicle_id, setting)
    return cpu
