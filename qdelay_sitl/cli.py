"""``qdelay-sitl`` command line. Each subcommand lives in ``qdelay_sitl/commands/<name>.py`` and exposes
``add_parser(subparsers)`` (which sets ``func``) so that subcommands are added without touching this file.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from qdelay_sitl import commands


def build_parser() -> argparse.ArgumentParser:
    from qdelay_sitl import __version__

    parser = argparse.ArgumentParser(prog="qdelay-sitl", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"qdelay_sitl.commands.{info.name}")
        module.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand. What reaches the user is one line, never a traceback: a configuration or
    option error (``ConfigError``, naming the file or option and the key) exits 2, Ctrl-C / SIGTERM exits
    130 saying what was kept (``qdelay_sitl.output.Interrupted``)."""
    from qdelay_sitl.output import Interrupted
    from qdelay_sitl.strict import ConfigError

    words = [a for a in (sys.argv[1:] if argv is None else argv) if not a.startswith("-")]
    name = f"qdelay-sitl {words[0]}" if words else "qdelay-sitl"  # before parsing: a Ctrl-C may come first
    try:
        args = build_parser().parse_args(argv)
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
