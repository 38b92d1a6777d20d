"""A stop signal reaches the process's stop event whatever its main thread is doing (``procutil._SignalRelay``).

Each case runs in a fresh interpreter (a subprocess with a timeout): the one under test hung for good before
the fix, and signal state is the process's own."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

pytestmark = pytest.mark.timeout(120)


def _run(code: str, timeout_s: float = 30.0) -> str:
    try:
        out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True,
                             timeout=timeout_s)
    except subprocess.TimeoutExpired as e:  # the deadlock: neither the signal nor the timeout's kill ended it
        raise AssertionError(f"hung for {timeout_s} s: {e.stdout!r} {e.stderr!r}") from None
    assert out.returncode == 0, out.stderr
    return out.stdout


def test_given_a_stop_signal_while_the_main_thread_holds_the_stop_events_lock_then_the_event_is_set():
    """The launcher's loop (``while not stop.wait(0.05)``) holds the Event's lock for a few bytecodes each
    turn. A Python handler calling ``Event.set`` there waited on that lock in the thread that held it: ``up``
    hung, deaf to every later SIGTERM (loop pass A1, session 14). Here the main thread holds it while the
    signal is raised and runs bytecodes (where Python runs its handlers) for a second."""
    out = _run("""
        import signal, time
        from qdelay_sitl.procutil import stop_event_on_signals
        ev = stop_event_on_signals()
        with ev._cond:
            signal.raise_signal(signal.SIGTERM)
            t = time.monotonic()
            while time.monotonic() - t < 1.0:
                pass
        print("set" if ev.wait(10.0) else "not set")
    """)
    assert out.split() == ["set"]


def test_given_sigint_then_sigterm_to_a_polling_loop_then_each_stops_it_and_the_newest_event_is_the_one_set():
    out = _run("""
        import os, signal
        from qdelay_sitl.procutil import stop_event_on_signals
        first = stop_event_on_signals()
        os.kill(os.getpid(), signal.SIGINT)
        while not first.wait(0.001):
            pass
        second = stop_event_on_signals()  # a second command in the same process: a fresh event
        assert not second.is_set()
        os.kill(os.getpid(), signal.SIGTERM)
        while not second.wait(0.001):
            pass
        print("both")
    """)
    assert out.split() == ["both"]


def test_given_another_signal_with_a_python_handler_then_the_stop_event_stays_clear():
    """The wakeup pipe carries every signal that has a Python handler; only SIGINT and SIGTERM stop."""
    out = _run("""
        import os, signal, time
        from qdelay_sitl.procutil import stop_event_on_signals
        ev = stop_event_on_signals()
        got = []
        signal.signal(signal.SIGUSR1, lambda n, f: got.append(n))
        os.kill(os.getpid(), signal.SIGUSR1)
        time.sleep(0.5)
        print(len(got), ev.is_set())
    """)
    assert out.split() == ["1", "False"]
