"""What a ``qdelay-sitl`` command imports: only what it uses (issue 24). Each case runs the command line in a
fresh interpreter (a real subprocess: this test process has imported everything already) and reads
``sys.modules`` after ``main`` returned."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

#: Packages no command needs unless it draws figures (matplotlib), talks over the network (zenoh) or runs a
#: campaign on a cluster / writes Parquet (dask, pyarrow, pandas).
HEAVY = ("matplotlib", "zenoh", "dask", "distributed", "pyarrow", "pandas")

_PROBE = """
import json, sys
from qdelay_sitl.cli import main
try:
    rc = main(sys.argv[1:])
except SystemExit as exc:  # --help and parse errors exit through argparse
    rc = exc.code
tops = sorted({name.split(".")[0] for name in sys.modules})
print(json.dumps({"rc": rc, "modules": tops}))
"""


def _imports(argv: list[str], cwd) -> tuple[int, set[str], str]:
    """(exit status, top-level modules imported, what the command printed before the probe's line)."""
    r = subprocess.run([sys.executable, "-c", _PROBE, *argv], cwd=cwd, capture_output=True, text=True,
                       timeout=600)
    assert r.stdout.strip(), r.stderr
    *printed, last = r.stdout.strip().splitlines()
    got = json.loads(last)
    return got["rc"], set(got["modules"]), "\n".join(printed) + r.stderr


@pytest.mark.parametrize("command", ["run", "reproduce", "margin", "sweep", "up", "fly", "relay", "router",
                                     "credentials"])
def test_a_commands_help_imports_none_of_the_heavy_packages(command, tmp_path):
    rc, mods, printed = _imports([command, "--help"], tmp_path)
    assert rc == 0, printed
    assert f"usage: qdelay-sitl {command}" in printed
    assert not mods & set(HEAVY), sorted(mods & set(HEAVY))


def test_a_command_line_naming_run_imports_no_other_commands_module(tmp_path):
    _, mods, _ = _imports(["run", "--help"], tmp_path)
    r = subprocess.run([sys.executable, "-c", "import sys; from qdelay_sitl.cli import main\n"
                        "try: main(['run', '--help'])\nexcept SystemExit: pass\n"
                        "print(sorted(m for m in sys.modules if m.startswith('qdelay_sitl.commands.')))"],
                       cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert r.stdout.strip().splitlines()[-1] == "['qdelay_sitl.commands.run']", r.stdout + r.stderr
    assert "scipy" not in mods and "numba" not in mods, "run --help compiles nothing and solves nothing"


def test_the_top_level_help_still_lists_every_command(tmp_path):
    rc, mods, printed = _imports(["--help"], tmp_path)
    assert rc == 0
    for command in ("run", "reproduce", "margin", "sweep", "up", "fly", "relay", "router", "credentials"):
        assert command in printed
    assert not mods & set(HEAVY), sorted(mods & set(HEAVY))


def test_an_unknown_command_is_refused_naming_the_real_ones(tmp_path):
    rc, _, printed = _imports(["runn", "table1/0"], tmp_path)
    assert rc == 2
    assert "invalid choice: 'runn'" in printed and "'reproduce'" in printed


def test_a_run_flies_and_writes_results_without_matplotlib_or_the_network(tmp_path):
    rc, mods, printed = _imports(["run", "table1/0", "--duration", "0.5", "--out", str(tmp_path / "o")], tmp_path)
    assert rc == 0, printed
    res = json.loads((tmp_path / "o" / "results.json").read_text())["runs"]
    assert res[0]["scenario"] == "table1/0" and len(res[0]["rmse_m"]) == 3
    assert not (tmp_path / "o" / "figures").exists()
    assert not mods & set(HEAVY), sorted(mods & set(HEAVY))


def test_run_draws_the_figures_when_asked_and_only_then_imports_matplotlib(tmp_path):
    rc, mods, printed = _imports(["run", "table1/0", "--duration", "0.5", "--figures", "--out",
                                  str(tmp_path / "o")], tmp_path)
    assert rc == 0, printed
    assert list((tmp_path / "o" / "figures").glob("*.png"))
    assert "matplotlib" in mods
    assert not mods & {"zenoh", "dask", "pyarrow"}


def test_a_run_without_figures_removes_the_figures_an_earlier_run_left(tmp_path):
    out = tmp_path / "o"
    for extra in (["--figures"], []):
        rc, _, printed = _imports(["run", "table1/0", "--duration", "0.5", *extra, "--out", str(out)], tmp_path)
        assert rc == 0, printed
    assert (out / "results.json").is_file() and not (out / "figures").exists()


_KERNELS_PROBE = """
import json, sys
from qdelay_sitl.cli import main
rc = main(sys.argv[1:])
import numba.np.ufunc.parallel as parallel
from qdelay_sitl.sim import runner
print(json.dumps({"rc": rc, "serial": runner._fly_runs.stats.cache_hits.total(),
                  "serial_compiled": runner._fly_runs.stats.cache_misses.total(),
                  "parallel": len(runner._simulate.signatures), "threads": bool(parallel._is_initialized),
                  "numba_impl": sorted(m for m in sys.modules if m.startswith(("numba.np.", "numba.cpython."))
                                       and m.endswith(("arraymath", "arrayobj", "linalg", "unicode")))}))
"""


def test_a_run_loads_the_serial_kernel_only_and_starts_no_threads(tmp_path):
    # Given a warm cache (the first run fills it), when `run` flies a batch of one, then it loads one kernel,
    # runner._fly_runs, from the cache: not the parallel _simulate (nothing compiled or loaded for it, no
    # threading layer started), and the loaded kernel's environments did not import numba's implementation
    # modules (jit._rebuild_env_unimported: their import was a third of the load)
    argv = ["run", "table1/0", "--duration", "0.5", "--out", str(tmp_path / "o")]
    subprocess.run([sys.executable, "-m", "qdelay_sitl.cli", *argv], cwd=tmp_path, check=True,
                   capture_output=True, timeout=600)
    r = subprocess.run([sys.executable, "-c", _KERNELS_PROBE, *argv], cwd=tmp_path, capture_output=True,
                       text=True, timeout=600)
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert got == {"rc": 0, "serial": 1, "serial_compiled": 0, "parallel": 0, "threads": False,
                   "numba_impl": []}, r.stdout + r.stderr


_FREEZE_PROBE = """
import gc, sys
from qdelay_sitl.cli import main
out = sys.argv[1]
rc_called = main(["run", "no/such/scenario", "--out", out])
frozen_called = gc.get_freeze_count()
assert gc.isenabled(), "run paused the collector and did not restore it"
sys.argv = ["qdelay-sitl", "run", "no/such/scenario", "--out", out]
rc_own = main()
print(rc_called, frozen_called, rc_own, gc.get_freeze_count() > 0)
"""


def test_only_the_processes_own_command_line_skips_the_collections_at_exit(tmp_path):
    # main() without argv (the console script, python -m) freezes the objects alive at its end, so the exit
    # does not collect them (~0.2 s of a warm run); main([...]) called by a test or a tool leaves gc as it was
    # (the collector paused for the parse and the run is on again)
    r = subprocess.run([sys.executable, "-c", _FREEZE_PROBE, str(tmp_path / "o")], cwd=tmp_path,
                       capture_output=True, text=True, timeout=300)
    assert r.stdout.strip().splitlines()[-1] == "2 0 2 True", r.stdout + r.stderr
