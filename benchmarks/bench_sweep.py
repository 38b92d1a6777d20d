"""Benchmark of ``qdelay-sitl sweep``'s executors (prints figures; never asserts speed).

On one campaign (default: the shipped example, 200 runs of 5 s), each executor after its start-up and the
kernels' warm-up (both printed apart), every finished task written as a Parquet part as the command does:

* local: this process, one task after another, the runner's kernel parallel over a task's runs;
* ``--workers 2``: a local Dask cluster of two worker processes;
* a two-worker cluster: a real ``dask scheduler`` and two ``dask worker`` processes on loopback, reached
  by address as ``--scheduler`` reaches a lab's cluster.

Per-task overhead: of a task's wall time, what is not the runner's kernel (loading the scenarios, building
rows; measured in this process over the campaign's first tasks) plus the round trip of an empty Dask task
on the local cluster (median of 30, one after another).

Usage: .venv/bin/python benchmarks/bench_sweep.py [--campaign FILE] [--batch-size N]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))


def _timed_run(ex, tasks: list[list[dict]], out: Path) -> tuple[float, float, int]:
    """(start-up s, run s, runs) of ``tasks`` on executor ``ex``, each finished task written as a part."""
    from qdelay_sitl.sweep.store import Store

    store = Store(out)
    store.open()
    n = 0

    def done(rows):
        nonlocal n
        store.write(rows)
        n += len(rows)

    t0 = time.perf_counter()
    with ex:
        t1 = time.perf_counter()
        ex.run(tasks, done)
        t2 = time.perf_counter()
    return t1 - t0, t2 - t1, n


def _start_cluster(tmp: Path) -> tuple[str, list[subprocess.Popen]]:
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    dask = str(Path(sys.executable).parent / "dask")
    log = (tmp / "cluster.log").open("wb")
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                              stdout=log, stderr=subprocess.STDOUT)]
    time.sleep(3.0)
    procs += [subprocess.Popen([dask, "worker", f"tcp://127.0.0.1:{port}", "--nthreads", "1", "--no-nanny",
                                "--no-dashboard"], stdout=log, stderr=subprocess.STDOUT) for _ in range(2)]
    return f"tcp://127.0.0.1:{port}", procs


def _wait_workers(addr: str, n: int, timeout: float = 120.0) -> None:
    from distributed import Client

    with Client(addr, timeout=30) as c:
        c.wait_for_workers(n, timeout=timeout)


def _in_task_overhead(tasks: list[list[dict]], n: int = 3) -> list[tuple[float, float]]:
    """(task wall s, kernel s) of the first ``n`` tasks run in this process."""
    from qdelay_sitl.sweep.tasks import run_chunk

    out = []
    for t in tasks[:n]:
        t0 = time.perf_counter()
        rows = run_chunk(t)
        out.append((time.perf_counter() - t0, sum(r["wall_s"] for r in rows)))
    return out


def _dispatch_s() -> float:
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cl, \
            Client(cl) as c:
        times = []
        for _ in range(30):
            t0 = time.perf_counter()
            c.submit(len, [0], pure=False).result()
            times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    from qdelay_sitl.sweep.campaign import keyed, load_campaign
    from qdelay_sitl.sweep.execute import DaskExecutor, LocalExecutor, chunks
    from qdelay_sitl.sweep.tasks import warm_up

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--campaign", type=Path, default=REPO / "examples" / "campaigns" / "controller_comparison.toml")
    ap.add_argument("--batch-size", type=int)
    args = ap.parse_args()
    camp = load_campaign(args.campaign)
    tasks = chunks(keyed(camp), args.batch_size or camp.batch_size)
    n_runs = sum(len(t) for t in tasks)
    print(f"campaign {camp.name}: {n_runs} runs in {len(tasks)} tasks; {os.cpu_count()} cores; "
          f"load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    print(f"kernels warm-up in this process: {warm_up():.2f} s")
    pairs = _in_task_overhead(tasks)
    disp = _dispatch_s()
    wall = statistics.median(w for w, _ in pairs)
    in_task = statistics.median((w - k) for w, k in pairs)
    print(f"per task ({len(tasks[0])} runs): wall {wall:.3f} s median, of which outside the kernel "
          f"{in_task * 1e3:.1f} ms; empty Dask task round trip {disp * 1e3:.1f} ms; per-task overhead "
          f"{100 * (in_task + disp) / wall:.2f} % of the task's wall")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        rows = []
        up, run, n = _timed_run(LocalExecutor(), tasks, tmp / "local")
        rows.append(("local (this process, numba threads)", up, run, n))
        up, run, n = _timed_run(DaskExecutor(workers=2), tasks, tmp / "workers2")
        rows.append(("--workers 2 (local Dask cluster)", up, run, n))
        addr, procs = _start_cluster(tmp)
        try:
            t0 = time.perf_counter()
            _wait_workers(addr, 2)
            up0 = time.perf_counter() - t0
            up, run, n = _timed_run(DaskExecutor(scheduler=addr), tasks, tmp / "cluster")
            rows.append(("--scheduler (dask scheduler + 2 dask workers)", up0 + up, run, n))
        finally:
            # workers first (a worker whose scheduler went first keeps trying to reconnect), then the
            # scheduler; what has not stopped 15 s after SIGTERM is killed
            for p in reversed(procs):
                p.terminate()
                try:
                    p.wait(15)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
    for name, up, run, n in rows:
        print(f"{name:48s} {n / run:6.2f} runs/s  ({n} runs in {run:.1f} s; start-up {up:.1f} s)")
    print(f"load average after: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")


if __name__ == "__main__":
    main()
