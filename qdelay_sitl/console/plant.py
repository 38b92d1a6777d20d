"""``qdelay-plant``: ``plant.process.main`` with both process tables of the SITL config checked (see the
package). The process is imported when the script runs, inside ``main``, so a Ctrl-C while it loads is one
line and exit 130, never a traceback."""

from __future__ import annotations

import argparse
import sys

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    """The arguments the script takes: ``plant.process.build_parser``."""
    from plant.process import build_parser as process_parser

    return process_parser()


def main(argv: list[str] | None = None) -> int:
    """The plant process, started with ``[plant]`` and ``[gateway]`` both read and checked."""
    try:
        from plant.process import main as process_main
        from qdelay_sitl.console.settings import with_settings

        return process_main(argv, read_settings=with_settings)
    except KeyboardInterrupt:  # before the process's own SIGINT handler is in place
        print("qdelay-plant: interrupted while starting", file=sys.stderr)
        return 130
