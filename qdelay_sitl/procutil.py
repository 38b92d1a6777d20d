"""Small helpers shared by the process shells (plant, gateway, relay, router): logging and signals."""

from __future__ import annotations

import logging
import signal
import sys
import threading


def setup_logging(role: str, level: str = "INFO") -> logging.Logger:
    """Line-buffered stderr logging ``<time> <role> <level> <message>``; returns the role's logger."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter(f"%(asctime)s.%(msecs)03d {role} %(levelname)s %(message)s",
                                           "%H:%M:%S"))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level)
    return logging.getLogger(role)


def stop_event_on_signals() -> threading.Event:
    """An Event set by SIGINT or SIGTERM (main thread only): the process's loops poll it and exit cleanly."""
    ev = threading.Event()

    def _handler(signum, _frame):
        ev.set()

    signal.signal(signal.SIGINT, _handler)
    signal.signal(signal.SIGTERM, _handler)
    return ev
