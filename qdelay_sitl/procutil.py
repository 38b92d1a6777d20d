"""Small helpers shared by the process shells (plant, gateway, relay, router): logging and signals."""

from __future__ import annotations

import argparse
import gc
import logging
import os
import signal
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from qdelay_sitl.rt_sched import add_rt_priority_argument


def setup_logging(role: str, level: str = "INFO") -> logging.Logger:
    """Line-buffered stderr logging ``<time> <role> <level> <message>``; returns the role's logger."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter(f"%(asctime)s.%(msecs)03d {role} %(levelname)s %(message)s",
                                           "%H:%M:%S"))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level)
    return logging.getLogger(role)


class _VehicleLog(logging.LoggerAdapter):
    def process(self, msg, kwargs):
        return f"{self.extra['vehicle']}: {msg}", kwargs


def vehicle_log(log: logging.Logger, vehicle: str, fleet_size: int):
    """The logger of one vehicle of a process serving ``fleet_size`` vehicles: ``log`` itself for one, else
    its lines prefixed with the vehicle id (``uav2: ...``)."""
    return log if fleet_size == 1 else _VehicleLog(log, {"vehicle": vehicle})


def settle_heap() -> None:
    """End of a realtime process's start-up: collect once, then freeze every object start-up left (modules,
    numba dispatchers, configs: ~120k objects in the gateway) into the permanent generation, which the
    cyclic GC never scans again. Without it the first full collections in the paced loop scan them all:
    50-100 ms of CPU measured in a freshly started gateway, which a loaded 2-core machine stretched past
    the 0.25 s state timeout and command watchdog in the middle of a takeoff (the gateway-restart case of
    tests/robustness/test_gcs_resync.py). Objects made later are collected as usual."""
    gc.collect()
    gc.freeze()


#: The pid of the launcher that started this process and stops it (``child_env``: ``qdelay-sitl up``, the
#: pytest kit). A launcher killed outright (SIGKILL: a CI job's timeout, the OOM killer) cannot stop its
#: children; they then stop themselves as on SIGTERM (``stop_event_on_signals``) instead of flying on as
#: orphans (a kit test's two 3600 s flights ran on for 19 min after their pytest was killed).
PARENT_PID_ENV = "QDELAY_SITL_PARENT_PID"
PARENT_POLL_S = 0.5


def child_env(base: dict[str, str] | None = None) -> dict[str, str]:
    """The environment of a child this process starts and stops: ``base`` (default this process's),
    unbuffered output, and this process as the parent whose end stops the child (``PARENT_PID_ENV``)."""
    return {**(os.environ if base is None else base), "PYTHONUNBUFFERED": "1", PARENT_PID_ENV: str(os.getpid())}


def parent_to_outlive(environ: dict[str, str], ppid: int, alive: Callable[[int], bool]) -> int | None:
    """The launcher's pid this process must not outlive, from ``environ``: None when none was named, or the
    one named is alive but not ``ppid`` (an environment inherited through an unrelated process); a named
    launcher that is gone already is returned (the caller stops at once)."""
    raw = environ.get(PARENT_PID_ENV, "")
    if not raw.isdigit():
        return None
    pid = int(raw)
    return pid if pid == ppid or not alive(pid) else None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def stop_when_parent_gone(ev: threading.Event, poll_s: float = PARENT_POLL_S) -> threading.Thread | None:
    """Set ``ev`` (and log it once) when the launcher named by ``PARENT_PID_ENV`` is no longer this process's
    parent: a daemon thread polling ``os.getppid()`` every ``poll_s`` (an orphan is re-parented)."""
    parent = parent_to_outlive(dict(os.environ), os.getppid(), _alive)
    if parent is None:
        return None

    def _watch() -> None:
        while os.getppid() == parent:
            if ev.wait(poll_s):
                return
        logging.getLogger().warning("the launcher that started this process (pid %d) is gone: stopping as on "
                                    "SIGTERM", parent)
        ev.set()

    t = threading.Thread(target=_watch, name="parent-watch", daemon=True)
    t.start()
    return t


class _SignalRelay:
    """SIGINT / SIGTERM as an Event set by a thread, never by a Python signal handler.

    ``Event.set`` takes the Event's lock. Python runs a signal handler in the main thread between two
    bytecodes, and a main thread polling ``stop.wait(0.05)`` holds that very lock for a few bytecodes each
    turn; a signal landing there made the handler wait for a lock its own thread held: the process hung for
    good, deaf to every later signal (loop pass A1 of session 14: ``up`` took neither SIGTERM, wrote nothing
    more, and its children flew on until it was SIGKILLed 20 s later). The window is a few bytecodes in 50 ms
    (200 signals to the bare loop at load 3 all stopped it), but a thread preempted inside it widens it, and a
    signal that lands there is lost for good (tests/test_signal_relay.py makes it land there). So the C-level
    handler only writes the signal number to a pipe
    (``signal.set_wakeup_fd``, async-signal-safe), and this daemon thread reads it and sets the Event: no
    lock is ever taken in signal context. The Python handler left in place does nothing (it only keeps the
    default action, death, away). One relay a process; each ``stop_event_on_signals`` call gets a fresh
    Event, and a signal sets the newest (as re-installing a handler did)."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self._r, self._w = os.pipe()
        os.set_blocking(self._w, False)  # a full pipe drops the byte (the event is set already), never blocks
        threading.Thread(target=self._run, name="signal-relay", daemon=True).start()

    def arm(self) -> None:
        """The C handler writes to our pipe again (an asyncio loop in the same process may have taken the
        wakeup fd since the last call)."""
        signal.set_wakeup_fd(self._w, warn_on_full_buffer=False)

    def _run(self) -> None:
        while True:
            try:
                got = os.read(self._r, 64)
            except InterruptedError:
                continue
            except OSError:
                return
            if not got:
                return
            if signal.SIGINT in got or signal.SIGTERM in got:  # one byte per signal: its number
                self.event.set()


_relay: _SignalRelay | None = None


def _ignore_signal(signum, _frame) -> None:
    """The Python-level handler: nothing (the relay thread sets the stop event)."""


def stop_event_on_signals() -> threading.Event:
    """An Event set on SIGINT or SIGTERM (by ``_SignalRelay``'s thread: call this from the main thread), or when
    the launcher that started this process is gone (``stop_when_parent_gone``): the process's loops poll it
    and exit cleanly."""
    global _relay
    if _relay is None:
        _relay = _SignalRelay()
    ev = _relay.event = threading.Event()
    _relay.arm()
    signal.signal(signal.SIGINT, _ignore_signal)
    signal.signal(signal.SIGTERM, _ignore_signal)
    stop_when_parent_gone(ev)
    return ev


def add_fleet_port_arguments(p: argparse.ArgumentParser) -> None:
    """A fleet's MAVLink UDP ports (PX4's multi-vehicle convention): every vehicle sends to the GCS port, and
    vehicle i (0-based) has the API port base + i (``qdelay_sitl.config.fleet``)."""
    from qdelay_sitl.cli_args import port
    from qdelay_sitl.config.fleet import DEFAULT_API_PORT_BASE, DEFAULT_GCS_PORT

    p.add_argument("--gcs-port", type=port, default=DEFAULT_GCS_PORT,
                   help=f"a fleet's GCS UDP port, every vehicle sends there (default {DEFAULT_GCS_PORT})")
    p.add_argument("--api-port-base", type=port, default=DEFAULT_API_PORT_BASE,
                   help=f"a fleet's API UDP port of uav1; uav<i+1> gets this + i (default {DEFAULT_API_PORT_BASE})")


def add_delay_arguments(p: argparse.ArgumentParser) -> None:
    """``--delay``, ``--jitter``, ``--loss``: the injected delay (``config.sitl.cli_delay_table``)."""
    p.add_argument("--delay", metavar="S|variable|TRACE.csv",
                   help="injected delay on the link: constant seconds, 'variable' (the paper's 0-0.8 s) or a "
                   "CSV trace t,h (replaces the scenario's [delay] table)")
    p.add_argument("--jitter", type=float, metavar="SD_S", help="gaussian jitter on that delay, sd [s]")
    p.add_argument("--loss", type=float, metavar="P", help="independent packet loss probability (0..1)")


def delay_argv(args: argparse.Namespace) -> list[str]:
    """The ``--delay/--jitter/--loss`` options of ``args`` as a child's command line (``qdelay-sitl up``)."""
    out: list[str] = []
    spec = getattr(args, "delay", None)
    if spec is not None:  # a trace is read by the children, who may start elsewhere: its absolute path
        out += ["--delay", str(Path(spec).resolve()) if spec.endswith(".csv") else spec]
    for flag, v in (("--jitter", getattr(args, "jitter", None)), ("--loss", getattr(args, "loss", None))):
        if v is not None:
            out += [flag, repr(float(v))]
    return out


def add_split_argument(p: argparse.ArgumentParser) -> None:
    """``--split full|outer``: where the injected delay acts (``qdelay_sitl.config.sitl.split_overrides``)."""
    from qdelay_sitl.delay.site import SPLIT_CONTROLLER

    p.add_argument("--split", choices=tuple(SPLIT_CONTROLLER),
                   help="full: the gateway sends motor commands (rotor speeds) across the delayed link, the delay "
                   "acts on both loops (delay_on = \"all\", eq (2) as written); outer: the attitude loop runs "
                   "onboard and the delay acts on the position loop (delay_on = \"position\"). Overrides the "
                   "scenario's delay_on; where that changes it and no --controller-config is given, the "
                   f"controller is the split's own ({SPLIT_CONTROLLER['full']} for full: told the plant's echo of "
                   "the motor command's age; unknown_delay_full is told only the bound; "
                   f"{SPLIT_CONTROLLER['outer']} for outer, told only the bound). A SITL config that sets the "
                   "other split is an error. Default: the scenario's delay_on")


def add_process_arguments(p: argparse.ArgumentParser) -> None:
    """The command-line options ``qdelay-plant`` and ``qdelay-gateway`` share (config, overrides, endpoints)."""
    from qdelay_sitl.cli_args import CONTROLLER_KINDS, number
    from qdelay_sitl.limits import MAX_PAYLOAD_KG

    p.add_argument("--config", type=Path, help="SITL config TOML (default configs/sitl/default.toml)")
    p.add_argument("--scenario", help="override the config's scenario (name or TOML path)")
    p.add_argument("--controller", choices=CONTROLLER_KINDS, help="override the controller kind")
    p.add_argument("--mode", choices=("lockstep", "realtime"), help="override the config's mode")
    add_split_argument(p)
    p.add_argument("--controller-config", metavar="NAME|PATH",
                   help="controller parameter file: a name in configs/controllers/ (robust, paper, ...) or a TOML")
    p.add_argument("--payload-kg", type=number(min=0.0, max=MAX_PAYLOAD_KG), metavar="KG",
                   help="payload the vehicle carries, unknown to the controller (overrides the scenario's)")
    add_delay_arguments(p)
    p.add_argument("--zenoh", help="override the zenoh config of this process: a name (client, peer-plant, "
                   "peer-gateway, docker-client) or a .json5 path")
    p.add_argument("--listen", action="append", metavar="ENDPOINT", help="override listen endpoints")
    p.add_argument("--connect", action="append", metavar="ENDPOINT", help="override connect endpoints")
    p.add_argument("--username", help="log in to a secured router as this user (e.g. uav1.plant)")
    p.add_argument("--password-file", type=Path, metavar="FILE", help="file holding that user's password")
    p.add_argument("--vehicles", type=int, metavar="N",
                   help="fleet of N vehicles uav1..uavN in this one process (default: the config's [[vehicle]] "
                   "tables, or 1; qdelay_sitl.config.fleet)")
    add_rt_priority_argument(p)
    p.add_argument("--log-level", default="INFO")


def load_process_fleet(args: argparse.Namespace, role: str, read_settings: Callable, **kwargs) -> list:
    """Each vehicle's ``(SitlConfig, Scenario)`` of a process started with ``add_process_arguments`` options:
    ``qdelay_sitl.config.fleet.load_fleet`` with this role's command-line overrides, then ``read_settings``
    on each config (the process's own table, or both: ``qdelay_sitl.console``). ``kwargs`` go to
    ``load_fleet``. Raises ``ConfigError`` naming the file and key."""
    from qdelay_sitl.config.fleet import load_fleet
    from qdelay_sitl.config.sitl import cli_overrides

    return [(read_settings(cfg), scen) for cfg, scen in load_fleet(
        args.config, args.vehicles, scenario=args.scenario, controller=args.controller,
        extra=cli_overrides(args, role), mode=args.mode, split=getattr(args, "split", None), **kwargs)]


def run_process(role: str, args: argparse.Namespace, build: Callable[[threading.Event, logging.Logger], Any]) -> int:
    """What every process's ``main`` does around its own part: logging at ``args.log_level``, a stop event set
    by SIGINT/SIGTERM, ``build(stop, log)`` (read the config, make the process) and its ``run()``. A
    ``ConfigError`` from either is one log line and exit 2 (the documented exit code of a bad configuration),
    before a Zenoh session opens when ``build`` raised it; any other exception is logged with its traceback,
    exit 1; otherwise ``run()``'s exit code."""
    from qdelay_sitl.strict import ConfigError

    log = setup_logging(role, args.log_level)
    stop = stop_event_on_signals()
    code = 1
    try:
        code = build(stop, log).run()
    except ConfigError as e:
        log.error("bad configuration: %s", e)
        code = 2
    except Exception:
        log.exception("%s failed", role)
        code = 1
    _exit_now_if_shutdown_stuck(role, code, log)
    return code


def _exit_now_if_shutdown_stuck(role: str, code: int, log: logging.Logger) -> None:
    """A Zenoh shutdown step that did not return (``zenoh_session.stuck_shutdown_steps``) would hold the
    interpreter's exit too: flush the logs and leave with ``code`` now."""
    zs = sys.modules.get("qdelay_sitl.zenoh_session")
    stuck = zs.stuck_shutdown_steps() if zs is not None else []
    if not stuck:
        return
    log.warning("%s exits without waiting for: %s", role, "; ".join(stuck))
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
