"""A Zenoh shutdown step that hangs (a session close waiting on callbacks in flight) must not keep a process
from stopping: ``zenoh_session.close_quietly`` / ``undeclare_quietly`` give up after a bound, say so once,
and the process then exits with its own code (``procutil.run_process``), logs flushed."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import threading
import time

from qdelay_sitl import zenoh_session


class _Hanging:
    def __init__(self) -> None:
        self.release = threading.Event()

    def is_closed(self) -> bool:
        return False

    def close(self) -> None:
        self.release.wait(30)

    def undeclare(self) -> None:
        self.release.wait(30)


def test_given_a_session_close_that_hangs_then_close_quietly_returns_after_its_bound_and_says_so(caplog):
    s = _Hanging()
    t0 = time.monotonic()
    try:
        zenoh_session.close_quietly(s, timeout_s=0.3)
        zenoh_session.undeclare_quietly(s, timeout_s=0.3)
    finally:
        s.release.set()
    assert time.monotonic() - t0 < 5.0
    said = [r.getMessage() for r in caplog.records]
    assert any("closing the zenoh session did not return within 0.3 s" in m for m in said), said
    assert any("withdrawing a liveliness token did not return" in m for m in said), said
    assert "closing the zenoh session" in zenoh_session.stuck_shutdown_steps()


def test_given_a_close_that_returns_then_nothing_is_recorded(caplog):
    class _Fine(_Hanging):
        def close(self) -> None:
            return None

    before = len(zenoh_session.stuck_shutdown_steps())
    zenoh_session.close_quietly(_Fine(), timeout_s=2.0)
    assert len(zenoh_session.stuck_shutdown_steps()) == before and not caplog.records


def test_given_a_process_whose_shutdown_hangs_then_it_exits_with_its_code_and_its_last_log_line():
    # a real process: run_process around a "process" whose session close never returns (a non-daemon
    # thread held too, as a stuck Zenoh runtime would hold the interpreter's exit)
    code = textwrap.dedent("""
        import argparse, threading, logging
        from qdelay_sitl import procutil, zenoh_session

        class Hang:
            def is_closed(self): return False
            def close(self): threading.Event().wait()

        class P:
            def run(self):
                threading.Thread(target=threading.Event().wait, daemon=False).start()
                logging.getLogger("plant").info("flight log written")
                zenoh_session.close_quietly(Hang(), timeout_s=0.5)
                return 3

        raise SystemExit(procutil.run_process("plant", argparse.Namespace(log_level="INFO"), lambda stop, log: P()))
    """)
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 3, r.stderr
    assert time.monotonic() - t0 < 30
    out = r.stdout + r.stderr
    assert "flight log written" in out and "plant exits without waiting for: closing the zenoh session" in out, out
