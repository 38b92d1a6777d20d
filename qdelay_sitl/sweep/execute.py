"""Executors: where the tasks (``tasks.run_chunk``) run. Each calls ``on_done(rows)`` as a task finishes.

* ``LocalExecutor``: this process, one task after another, each a batch flown by the runner's numba kernel
  in parallel over its runs on this machine's cores (as ``reproduce`` and ``margin`` run).
* ``DaskExecutor``: Dask distributed, on an existing cluster (``scheduler="tcp://HOST:8786"``) or on a
  local cluster of ``workers`` processes. A worker lost mid-task has its task rescheduled by Dask; a task
  that keeps killing workers (``KilledWorker``) or raises outside the runner gives failed rows. Every
  worker loads the kernels once (``WarmUp`` plugin), never per task.

Tasks are cut by ``chunks``: runs of the same scenario and run length together (one kernel call), at most
``batch_size`` each, in campaign order.
"""

from __future__ import annotations

import os
from collections.abc import Callable

from qdelay_sitl.sweep.tasks import failed_row, run_chunk

OnDone = Callable[[list[dict]], None]


def chunks(specs: list[dict], batch_size: int) -> list[list[dict]]:
    groups: dict[tuple, list[dict]] = {}
    for s in specs:
        groups.setdefault((s["scenario"], s["duration_s"]), []).append(s)
    return [g[i:i + batch_size] for g in groups.values() for i in range(0, len(g), batch_size)]


class LocalExecutor:
    name = "local"

    def __enter__(self) -> LocalExecutor:
        return self

    def __exit__(self, *exc) -> None:
        return None

    @property
    def parallelism(self) -> int:
        return 1  # one task at a time; the kernel itself spreads a task over the cores

    def run(self, tasks: list[list[dict]], on_done: OnDone) -> None:
        for t in tasks:
            on_done(run_chunk(t))


def _warm_plugin():
    from distributed.diagnostics.plugin import WorkerPlugin

    class WarmUp(WorkerPlugin):
        """Loads (numba cache) or compiles the runner's kernels once on each worker as it joins."""

        name = "qdelay-sitl-warm-up"

        def setup(self, worker) -> None:
            from qdelay_sitl.sweep.tasks import warm_up

            warm_up()

    return WarmUp()


class DaskExecutor:
    def __init__(self, scheduler: str | None = None, workers: int | None = None) -> None:
        if (scheduler is None) == (workers is None):
            raise ValueError("give a scheduler address or a number of local workers")
        self.scheduler, self.workers = scheduler, workers
        self.name = f"dask {scheduler}" if scheduler else f"dask local cluster of {workers} workers"
        self.client = self.cluster = None
        self._threads: int | None = None

    def __enter__(self) -> DaskExecutor:
        from distributed import Client, LocalCluster

        if self.scheduler:
            self.client = Client(self.scheduler, timeout=30)
        else:
            self.cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                        dashboard_address=None)
            self.client = Client(self.cluster)
            # the workers share this machine's cores: each runner kernel gets its share of them
            self._threads = max(1, (os.cpu_count() or 1) // self.workers)
        self.client.register_plugin(_warm_plugin())
        return self

    def __exit__(self, *exc) -> None:
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()

    @property
    def parallelism(self) -> int:
        return max(1, sum(w["nthreads"] for w in self.client.scheduler_info()["workers"].values()))

    def run(self, tasks: list[list[dict]], on_done: OnDone) -> None:
        from distributed import as_completed
        from distributed.scheduler import KilledWorker

        futures = {self.client.submit(run_chunk, t, self._threads, pure=False, key=f"sweep-{t[0]['key']}-{len(t)}"):
                   t for t in tasks}
        try:
            for fut in as_completed(futures):
                try:
                    rows = fut.result()
                except KilledWorker as exc:  # it took down every worker it was given: its runs fail
                    rows = [{**s, **failed_row(exc, 0.0)} for s in futures[fut]]
                on_done(rows)
        finally:
            for fut in futures:
                fut.cancel()


    def map_batches(self, specs: list, batch_size: int) -> list:
        """``run_batch`` over ``specs`` (``RunSpec``s) in tasks of ``batch_size``; the results in order."""
        from qdelay_sitl.sweep.tasks import run_specs

        futures = [self.client.submit(run_specs, specs[i:i + batch_size], self._threads, pure=False)
                   for i in range(0, len(specs), batch_size)]
        try:
            return [r for f in futures for r in f.result()]
        finally:
            for f in futures:
                f.cancel()


def executor(scheduler: str | None = None, workers: int | None = None) -> LocalExecutor | DaskExecutor:
    if scheduler is None and workers is None:
        return LocalExecutor()
    return DaskExecutor(scheduler, workers)
