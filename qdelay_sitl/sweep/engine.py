"""The campaign engine for commands that build their own runs (``reproduce``, ``margin``): they hand it
``RunSpec`` lists, it runs them where asked and returns the results in order.

``batches()`` with no scheduler and no workers yields the runner's ``run_batch`` itself (one batch in this
process, as before); with a Dask scheduler address or a number of local workers it yields a function of the
same signature that cuts the runs into tasks of ``batch_size`` and runs each task's ``run_batch`` on a
worker. A run's result does not depend on the batch it shares, so the outputs are the same either way.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

from qdelay_sitl.sim.runner import run_batch

Batch = Callable[..., list]


@contextmanager
def batches(scheduler: str | None = None, workers: int | None = None, batch_size: int = 16) -> Iterator[Batch]:
    if scheduler is None and workers is None:
        yield run_batch
        return
    from qdelay_sitl.sweep.execute import DaskExecutor

    with DaskExecutor(scheduler, workers) as ex:
        def run(specs: list, progress: bool = False) -> list:
            del progress  # the tasks report nothing in between
            return ex.map_batches(specs, batch_size)

        yield run
