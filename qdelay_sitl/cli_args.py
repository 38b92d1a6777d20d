"""Option values checked where they enter, for every command line (``qdelay-sitl``, ``qdelay-plant``,
``qdelay-gateway``): argparse ``type=`` functions that refuse a value outside its range with one line
naming the option and the range (argparse's usage error, exit 2), before anything starts.

The ranges are the configs' own (``qdelay_sitl.limits``), so an option and the key it overrides
accept the same values.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

from qdelay_sitl.limits import MAX_PORT


def number(*, min: float | None = None, max: float | None = None, min_exclusive: bool = False,
           allow_inf: bool = False) -> Callable[[str], float]:
    """A finite float (``inf`` too with ``allow_inf``) within [min, max] (``(min, max]``: min_exclusive)."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if math.isnan(v) or (math.isinf(v) and not (allow_inf and v > 0)):
            raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
        if min is not None and (v < min or (min_exclusive and v == min)):
            raise argparse.ArgumentTypeError(f"must be {'>' if min_exclusive else '>='} {min:g}, got {text}")
        if max is not None and v > max:
            raise argparse.ArgumentTypeError(f"must be <= {max:g}, got {text}")
        return v

    return parse


def integer(*, min: int | None = None, max: int | None = None) -> Callable[[str], int]:
    """An integer within [min, max]."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if (min is not None and v < min) or (max is not None and v > max):
            lo = "" if min is None else f"{min}"
            hi = "" if max is None else f"{max}"
            raise argparse.ArgumentTypeError(f"must be in {lo}..{hi}, got {text}")
        return v

    return parse


port = integer(min=1, max=MAX_PORT)  # a UDP/TCP port one sends to or binds

# qdelay_sitl.control.params.KINDS, written out so that building a parser imports no numerics
# (tests/robustness/test_input_door.py checks they are the same)
CONTROLLER_KINDS = ("adaptive", "nominal", "lee")
