"""Subcommands of ``qdelay-sitl`` (one module each, discovered by ``qdelay_sitl.cli``)."""

import contextlib
from collections.abc import Iterator


@contextlib.contextmanager
def collector_paused() -> Iterator[None]:
    """The cyclic garbage collector off for a bounded piece of work (a command line's parse, a ``run``): the
    imports of numpy, numba and the project and a kernel's load make ~10^6 objects, and the collector's
    passes over them cost more than the few cycles they free. As it was on the way out."""
    import gc

    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()
