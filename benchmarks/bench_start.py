"""Benchmark of what a user waits for before and around a flight (prints figures; never asserts speed).

Every figure is a whole process started from here (``subprocess``), its wall time from a monotonic clock and
its CPU time from ``getrusage(RUSAGE_CHILDREN)``, the median over --repeats:

* ``qdelay-sitl run SCENARIO --duration 10`` (a warm numba cache);
* per subcommand, ``qdelay-sitl CMD --help``: wall, the import time ``python -X importtime`` reports (sum of
  the top-level imports) and which heavy packages it imported (matplotlib, scipy, numba, zenoh, dask,
  pyarrow, pandas);
* with --reproduce: ``qdelay-sitl reproduce`` warm, and with --cold also with an empty NUMBA_CACHE_DIR (a
  fresh temporary folder per repeat: the shared cache is never touched), i.e. compiling the kernels;
* with --warmup: ``python -m qdelay_sitl.sim.warmup`` with an empty cache (what ``make venv`` adds).

--baseline SRC runs every command a second time with PYTHONPATH=SRC (a checkout of the commit before, e.g.
``git worktree add /tmp/base HEAD~3``; its numba cache is its own ``__pycache__``), in turn with this tree's
(A B A B ...), and prints the ratio of the medians beside each figure, so the two are measured side by side.

Usage: .venv/bin/python benchmarks/bench_start.py [--repeats 5] [--baseline SRC] [--reproduce] [--cold]
       [--warmup] [--scenario table1/0] [--duration-s 10]
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
HEAVY = ("matplotlib", "scipy", "numba", "zenoh", "dask", "distributed", "pyarrow", "pandas")
COMMANDS = ("run", "reproduce", "margin", "sweep", "up", "fly", "relay", "router", "credentials")
_PROBE = ("import sys; from qdelay_sitl.cli import main\ntry: main(sys.argv[1:])\nexcept SystemExit: pass\n"
          f"print('HEAVY:', ' '.join(sorted({{m.split('.')[0] for m in sys.modules}} & {set(HEAVY)!r})))")


def _cli(*argv: str) -> list[str]:
    return [sys.executable, "-m", "qdelay_sitl.cli", *argv]


def timed(cmd: list[str], env: dict[str, str], cwd: Path) -> tuple[float, float, str]:
    """(wall s, CPU s of the process and its children, stdout+stderr) of one whole process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    r = subprocess.run(cmd, env=env, cwd=cwd, capture_output=True, text=True, timeout=3600)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited {r.returncode}: {r.stderr.strip()[-400:]}")
    return wall, cpu, r.stdout + r.stderr


def _env(src: Path | None, **extra: str) -> dict[str, str]:
    env = dict(os.environ, **extra)
    if src is not None:
        env["PYTHONPATH"] = str(src)
    return env


def compare(label: str, make_cmd, sides: dict[str, Path | None], repeats: int, cwd: Path,
            env_extra=lambda: {}) -> None:  # noqa: ANN001
    """Run ``make_cmd(side)`` for each side in turn, ``repeats`` times; print medians and ratios."""
    walls: dict[str, list[float]] = {s: [] for s in sides}
    cpus: dict[str, list[float]] = {s: [] for s in sides}
    for _ in range(repeats):
        for side, src in sides.items():
            w, c, _ = timed(make_cmd(side), _env(src, **env_extra()), cwd)
            walls[side].append(w)
            cpus[side].append(c)
    cells = []
    for side in sides:
        cells.append(f"{side}: wall {statistics.median(walls[side]):.2f} s (min {min(walls[side]):.2f}, max "
                     f"{max(walls[side]):.2f}), cpu {statistics.median(cpus[side]):.2f} s")
    if "baseline" in sides:
        ratios = sorted(a / b for a, b in zip(walls["this"], walls["baseline"], strict=True))
        cells.append(f"this/baseline wall, pair by pair: median {statistics.median(ratios):.3f}")
    print(f"{label} [median of {repeats}]: " + "; ".join(cells), flush=True)


def import_figures(command: str, src: Path | None, cwd: Path) -> str:
    """``CMD --help``: the import time -X importtime reports (top-level imports summed) and the heavy
    packages it imported."""
    r = subprocess.run([sys.executable, "-X", "importtime", "-c", _PROBE, command, "--help"],
                       env=_env(src), cwd=cwd, capture_output=True, text=True, timeout=300)
    us = sum(int(m.group(1)) for m in re.finditer(r"^import time:\s+\d+ \|\s+(\d+) \| \S", r.stderr, re.M))
    heavy = [line.removeprefix("HEAVY:").strip() for line in r.stdout.splitlines() if line.startswith("HEAVY:")]
    return f"imports {us / 1e6:.2f} s, heavy packages imported: {(heavy or ['?'])[0] or 'none'}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5, help="repeats per figure (median reported)")
    ap.add_argument("--baseline", type=Path, default=None, help="source tree of the commit to compare with")
    ap.add_argument("--scenario", default="table1/0")
    ap.add_argument("--duration-s", type=float, default=10.0)
    ap.add_argument("--reproduce", action="store_true", help="also time `qdelay-sitl reproduce` (warm)")
    ap.add_argument("--cold", action="store_true", help="with --reproduce: also with an empty numba cache")
    ap.add_argument("--warmup", action="store_true", help="also time the install's warm-up, empty cache")
    a = ap.parse_args()
    sides: dict[str, Path | None] = {"this": REPO}
    if a.baseline is not None:
        sides["baseline"] = a.baseline.resolve()
    load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    print(f"machine: {os.cpu_count()} cores, load avg {load}; Python {sys.version.split()[0]}; sides: "
          + ", ".join(f"{k}={v}" for k, v in sides.items()))
    with tempfile.TemporaryDirectory(prefix="bench-start-") as tmp:
        work = Path(tmp)
        run = ["run", a.scenario, "--duration", f"{a.duration_s:g}"]
        for side, src in sides.items():  # warm each side's cache (not counted)
            timed(_cli(*run, "--out", str(work / f"warm-{side}")), _env(src), work)
        compare(f"qdelay-sitl run {a.scenario} --duration {a.duration_s:g}, whole process",
                lambda side: _cli(*run, "--out", str(work / f"run-{side}")), sides, a.repeats, work)
        for command in COMMANDS:
            for side, src in sides.items():
                print(f"qdelay-sitl {command} --help ({side}): {import_figures(command, src, work)}")
            compare(f"qdelay-sitl {command} --help, whole process", lambda side, c=command: _cli(c, "--help"),
                    sides, a.repeats, work)
        if a.warmup:
            compare("python -m qdelay_sitl.sim.warmup, empty numba cache",
                    lambda side: [sys.executable, "-m", "qdelay_sitl.sim.warmup"], sides, 1, work,
                    env_extra=lambda: {"NUMBA_CACHE_DIR": tempfile.mkdtemp(dir=work)})
        if a.reproduce:
            n = max(1, min(a.repeats, 3))
            compare("qdelay-sitl reproduce, warm", lambda side: _cli("reproduce", "--out", str(work / f"r-{side}")),
                    sides, n, work)
            if a.cold:
                compare("qdelay-sitl reproduce, empty numba cache",
                        lambda side: _cli("reproduce", "--out", str(work / f"rc-{side}")), sides, 1, work,
                        env_extra=lambda: {"NUMBA_CACHE_DIR": tempfile.mkdtemp(dir=work)})
    return 0


if __name__ == "__main__":
    sys.exit(main())
