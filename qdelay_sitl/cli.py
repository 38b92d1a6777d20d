"""``qdelay-sitl`` command line. Each subcommand lives in ``qdelay_sitl/commands/<name>.py`` and exposes
``add_parser(subparsers)`` (which sets ``func``) so that subcommands are added without touching this file.

A command line that names a subcommand imports that one module only (``qdelay-sitl run`` never imports the
modules of ``up`` or ``margin``, nor what their parsers import); ``qdelay-sitl --help``, no subcommand or an
unknown one imports them all, so that the help and the error list every subcommand.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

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


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand. What reaches the user is one line, never a traceback: a configuration or
    option error (``ConfigError``, naming the file or option and the key) exits 2, Ctrl-C / SIGTERM exits
    130 saying what was kept (``qdelay_sitl.output.Interrupted``)."""
    from qdelay_sitl.output import Interrupted
    from qdelay_sitl.strict import ConfigError

    argv = sys.argv[1:] if argv is None else list(argv)
    words = [a for a in argv if not a.startswith("-")]
    name = f"qdelay-sitl {words[0]}" if words else "qdelay-sitl"  # before parsing: a Ctrl-C may come first
    try:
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
