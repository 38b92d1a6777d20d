"""``qdelay-gateway``: ``gateway.process.main`` with both process tables of the SITL config checked (see the
package)."""

from __future__ import annotations

from gateway.process import build_parser
from gateway.process import main as _process_main
from qdelay_sitl.tools.sitl_config import with_settings

__all__ = ["build_parser", "main"]


def main(argv: list[str] | None = None) -> int:
    """The gateway process, started with ``[plant]`` and ``[gateway]`` both read and checked."""
    return _process_main(argv, read_settings=with_settings)
