"""Compile the in-process runner's kernels into numba's on-disk cache, so that the first ``qdelay-sitl run``
or ``qdelay-sitl reproduce`` after an install loads them instead of compiling them (issue 24).

``make venv`` runs it after the install (``python -m qdelay_sitl.sim.warmup``). A batch of one run flies
the serial kernel ``runner._fly_runs`` (what ``run`` needs), a batch of two the parallel ``runner._simulate``
(what ``reproduce``, ``margin`` and ``sweep`` need), a few control steps each: the kernels' argument types
depend neither on the scenario nor on the controller nor on the batch size, so the two calls compile every
signature the commands call. The cache is keyed on the kernels' sources (``qdelay_sitl/jit.py``): after an
edit the next run compiles afresh, warm-up or not.

It first writes the bytecode of the project's modules (``compileall``; what pip does for a wheel, and what an
editable install under ``PYTHONDONTWRITEBYTECODE=1`` never gets): a ``qdelay-sitl run`` otherwise compiled
the ~60 project modules it imports from source in every process (about a tenth of a warm 10 s run's CPU).

    python -m qdelay_sitl.sim.warmup        # prints what it compiled or loaded and how long it took
"""

from __future__ import annotations

import compileall
import sys
import time
from pathlib import Path

#: The packages whose bytecode the warm-up writes (the project's: what a ``run`` imports of it).
PACKAGES = ("qdelay_sitl", "plant", "gateway")


def write_bytecode() -> bool:
    """Compile the project's modules to ``__pycache__`` (even under ``PYTHONDONTWRITEBYTECODE``; a read-only
    install is left as it is). True if every module compiled. The packages are found, not imported."""
    from importlib.util import find_spec

    ok = True
    for name in PACKAGES:
        spec = find_spec(name)
        for folder in (spec.submodule_search_locations or []) if spec is not None else []:
            ok = bool(compileall.compile_dir(Path(folder), quiet=2)) and ok
    return ok


def warm(scenario: str = "table1/0", duration_s: float = 0.01) -> list[tuple[str, float]]:
    """Fly ``scenario`` for ``duration_s`` as a batch of one and of two; (what, wall seconds) of each."""
    from qdelay_sitl.config.scenarios import load_scenario
    from qdelay_sitl.sim.runner import RunSpec, run_batch

    s = load_scenario(scenario, overrides={"duration_s": duration_s})
    out = []
    for what, specs in (("a run", [RunSpec(s, "adaptive")]),
                        ("a batch of two", [RunSpec(s, "adaptive"), RunSpec(s, "lee")])):
        t0 = time.perf_counter()
        run_batch(specs)
        out.append((what, time.perf_counter() - t0))
    return out


def main() -> int:
    t0 = time.perf_counter()
    ok = write_bytecode()
    print(f"bytecode of {', '.join(PACKAGES)}: {'written' if ok else 'not all written'} "
          f"({time.perf_counter() - t0:.1f} s)", flush=True)
    for what, wall in warm():
        print(f"warm-up {what}: {wall:.1f} s", flush=True)
    print(f"warm-up done in {time.perf_counter() - t0:.1f} s (numba cache: the kernels load from it now)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
