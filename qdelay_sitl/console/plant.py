"""``qdelay-plant``: ``plant.process.main`` with both process tables of the SITL config checked (see the
package)."""

from __future__ import annotations

from plant.process import build_parser
from plant.process import main as _process_main
from qdelay_sitl.tools.sitl_config import with_settings

__all__ = ["build_parser", "main"]


def main(argv: list[str] | None = None) -> int:
    """The plant process, started with ``[plant]`` and ``[gateway]`` both read and checked."""
    return _process_main(argv, read_settings=with_settings)
