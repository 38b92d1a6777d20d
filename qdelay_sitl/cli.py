"""``qdelay-sitl`` command line. Each subcommand lives in ``qdelay_sitl/commands/<name>.py`` and exposes
``add_parser(subparsers)`` (which sets ``func``) so that subcommands are added without touching this file.

A command line that names a subcommand imports that one module only (``qdelay-sitl run`` never imports the
modules of ``up`` or ``margin``, nor what their parsers import); ``qdelay-sitl --help``, no subcommand or an
unknown one imports them all, so that the help and the error list every subcommand.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import pkgutil
import signal
import sys
import threading
from collections.abc import Iterator

from qdelay_sitl import commands


def command_names() -> list[str]:
    """The subcommands: one per module of ``qdelay_sitl/commands`` (a module's name is its command's)."""
    return sorted(info.name for info in pkgutil.iter_modules(commands.__path__))


def _named_command(argv: list[str]) -> str | None:
    """The subcommand ``argv`` names (its first word that is not an option), if it is one of ours."""
    words = [a for a in argv if not a.startswith("-")]
    return words[0] if words and words[0] in command_names() else None


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser of every subcommand, or of ``command``'s only (the others are neither imported nor
    listed: what ``main`` builds when the command line names one)."""
    parser = argparse.ArgumentParser(prog="qdelay-sitl", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action=_Version)
    sub = parser.add_subparsers(dest="command", required=True)
    for name in [command] if command is not None else command_names():
        importlib.import_module(f"qdelay_sitl.commands.{name}").add_parser(sub)
    return parser


class _Version(argparse.Action):
    """``--version``: the installed distribution's version, read only when asked for."""

    def __init__(self, option_strings: list[str], dest: str, **kwargs) -> None:
        super().__init__(option_strings, dest, nargs=0, help="show the version and exit", **kwargs)

    def __call__(self, parser, namespace, values, option_string=None) -> None:  # noqa: ANN001 - argparse's
        from qdelay_sitl import __version__

        sys.stdout.write(f"{parser.prog} {__version__}\n")  # stdout, as argparse's "version" action writes it
        parser.exit()


def _raise_interrupt(_signum, _frame) -> None:
    raise KeyboardInterrupt


@contextlib.contextmanager
def interrupts_raise() -> Iterator[None]:
    """SIGINT and SIGTERM raise KeyboardInterrupt in the main thread, whatever the process inherited.

    A process started in the background by a shell without job control (``cmd &`` in a script, a CI step)
    inherits SIGINT *ignored*, and Python then never installs its Ctrl-C handler: ``kill -INT`` did nothing
    and an interrupted ``sweep`` ran on to the end. SIGTERM's default kills without cleanup (a sweep's
    ``runs.parquet`` not written). Commands that supervise children or loops install their own handlers
    over these (``procutil.stop_event_on_signals``). The handlers before are put back on the way out (a
    caller's, e.g. a test calling ``main``)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {signal.SIGINT: signal.signal(signal.SIGINT, signal.default_int_handler),
           signal.SIGTERM: signal.signal(signal.SIGTERM, _raise_interrupt)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand. What reaches the user is one line, never a traceback: a configuration or
    option error (``ConfigError``, naming the file or option and the key) exits 2, Ctrl-C / SIGTERM exits
    130 saying what was kept (``qdelay_sitl.output.Interrupted``)."""
    with interrupts_raise():
        code = _main(argv)
    if argv is None:  # the process's own command line: it exits next
        _late_interrupts_exit(code)
        _no_collection_at_exit()
    return code


def _late_interrupts_exit(code: int) -> None:
    """The command is done and its output written: a Ctrl-C or SIGTERM that arrives while the interpreter tears
    down (module and weakref finalisers) ends the process at once with the command's exit code. Python's own
    handler raised KeyboardInterrupt inside a finaliser there, printed as "Exception ignored in ...
    Traceback": seen when the hostile-arguments test's SIGINT at 10 s met a ``reproduce --quick`` that had
    just written its results (CI, 40027a5)."""
    import os

    def _exit_now(_signum, _frame) -> None:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except BaseException:  # noqa: BLE001, S110 - a stream closed or mid-write: exit regardless
                pass
        os._exit(code)

    signal.signal(signal.SIGINT, _exit_now)
    signal.signal(signal.SIGTERM, _exit_now)


def _no_collection_at_exit() -> None:
    """Spare the interpreter's exit the garbage collections over every object alive (``gc.freeze``): with
    numpy, numba and LLVM loaded they were ~0.2 s of CPU after a warm 10 s ``run`` had written its results,
    a fifth of its whole process. The exit still runs the ``atexit`` handlers (and with them every
    ``weakref.finalize``) and flushes the standard streams; what it no longer does is collect the reference
    cycles of the objects alive now, which the operating system reclaims with the process. Only for the
    process's own command line (``main()`` without ``argv``): a test or tool calling ``main([...])`` lives on."""
    import gc

    gc.freeze()


def _main(argv: list[str] | None) -> int:
    from qdelay_sitl.output import Interrupted
    from qdelay_sitl.strict import ConfigError

    argv = sys.argv[1:] if argv is None else list(argv)
    words = [a for a in argv if not a.startswith("-")]
    name = f"qdelay-sitl {words[0]}" if words else "qdelay-sitl"  # before parsing: a Ctrl-C may come first
    try:
        with commands.collector_paused():  # bounded work: the command's module and what it imports at the top (numpy)
            args = build_parser(_named_command(argv)).parse_args(argv)
        return int(args.func(args) or 0)
    except ConfigError as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return 2
    except Interrupted as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print(f"{name}: interrupted before any results were written", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
