"""Compiled-kernel cache: an edit to a module a cached kernel compiles in changes the next run's result.

Numba's own cache checks only the defining file's timestamp, so a kernel that inlines another module's
kernels kept running the old code after that module was edited (issue 8). The test edits a *copy* of
the project's control law module and runs a cached probe kernel (in another module) in fresh processes,
as a user would re-run after an edit.
"""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent

PROBE = '''
import sys
import numpy as np
from numba import njit
from qdelay_sitl.control.laws import switching_term
from qdelay_sitl.jit import kernel


@kernel
def keyed(s):
    return switching_term(s, 1.0, 2.0, 0.5)[0]


@njit(cache=True)
def plain(s):
    return switching_term(s, 1.0, 2.0, 0.5)[0]


fn = keyed if sys.argv[1] == "keyed" else plain
print(repr(float(fn(np.array([0.1, 0.0, 0.0])))))
'''


def _copy_tree(tmp_path: Path) -> Path:
    root = tmp_path / "src"
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for pkg in ("qdelay_sitl", "plant"):
        shutil.copytree(REPO / pkg, root / pkg, ignore=ignore)
    (root / "probe.py").write_text(PROBE)
    return root


def _run(root: Path, which: str) -> float:
    out = subprocess.run(
        [sys.executable, str(root / "probe.py"), which], cwd=root, env={"PYTHONPATH": str(root), "PATH": ""},
        capture_output=True, text=True, timeout=240, check=True,
    )
    return float(out.stdout.strip())


def _edit_law(root: Path) -> None:
    laws = root / "qdelay_sitl" / "control" / "laws.py"
    text = laws.read_text()
    old = "return alpha * k_hat * s / den"
    assert text.count(old) == 1, "the probe edits switching_term's return line; update the test if it moved"
    laws.write_text(text.replace(old, "return 3.0 * alpha * k_hat * s / den"))


@pytest.mark.timeout(300)
def test_given_a_cached_kernel_inlining_the_laws_when_laws_py_is_edited_then_the_next_run_uses_the_edit(tmp_path):
    root = _copy_tree(tmp_path)
    before = _run(root, "keyed")
    assert before == pytest.approx(2.0 * 0.1 / 0.5)  # eq (14) inside the boundary layer
    assert _run(root, "keyed") == before  # warm: loaded from the cache, same result
    _edit_law(root)
    assert _run(root, "keyed") == pytest.approx(3.0 * before)


@pytest.mark.timeout(300)
def test_given_numbas_plain_cache_when_the_inlined_module_is_edited_then_it_returns_stale_results(tmp_path):
    # The failure the keyed cache exists for; if numba ever fixes it, this test says so.
    root = _copy_tree(tmp_path)
    before = _run(root, "plain")
    _edit_law(root)
    assert _run(root, "plain") == before


def test_given_the_batched_runner_kernel_then_its_cache_key_covers_every_module_it_compiles_in():
    from qdelay_sitl.jit import dependency_files
    from qdelay_sitl.sim.runner import _fly_runs

    files = {p.relative_to(REPO).as_posix() for p in dependency_files(_fly_runs.py_func)}
    assert {
        "qdelay_sitl/sim/runner.py", "qdelay_sitl/control/laws.py", "qdelay_sitl/control/layout.py",
        "qdelay_sitl/model/rotations.py", "qdelay_sitl/model/airframe.py", "qdelay_sitl/model/dynamics.py",
    } <= files


def _parsed_import_map(path: Path) -> dict[str, set[str]]:
    """The reference: every ``import`` / ``from X import`` statement of the file's syntax tree."""
    import ast

    from qdelay_sitl.jit import _own

    out: dict[str, set[str]] = {}
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0 and _own(node.module):
            for alias in node.names:
                out.setdefault(alias.asname or alias.name, set()).add(node.module)
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if _own(alias.name):
                    out.setdefault(alias.asname or alias.name.split(".")[0], set()).add(alias.name)
    return out


def test_given_every_project_module_then_the_import_scan_finds_every_import_the_parser_finds():
    from qdelay_sitl.jit import _import_map_of_file

    files = [f for pkg in ("qdelay_sitl", "plant", "gateway") for f in sorted((REPO / pkg).rglob("*.py"))]
    assert len(files) > 100
    for f in files:
        scanned = _import_map_of_file(str(f))
        for name, modules in _parsed_import_map(f).items():
            assert modules <= scanned.get(name, frozenset()), (f, name)


def test_given_awkward_import_statements_then_the_scan_maps_each_name_to_its_modules(tmp_path):
    from qdelay_sitl.jit import _import_map_of_file

    src = tmp_path / "m.py"
    src.write_text(
        "from qdelay_sitl.control.layout import (\n    CP_DT,  # a comment, with a comma\n    CS_KP as KP,\n)\n"
        "import qdelay_sitl.model.rotations as rot; import numpy\n"
        "def f():\n    from qdelay_sitl.control.laws import position_loop; x = 1\n"
        "from qdelay_sitl.model import dynamics, airframe as af\n"
        "from numpy import pi\nimport qdelay_sitl.sim.step\n"
    )
    got = _import_map_of_file(str(src))
    assert got == {
        "CP_DT": {"qdelay_sitl.control.layout"}, "KP": {"qdelay_sitl.control.layout"},
        "rot": {"qdelay_sitl.model.rotations"}, "position_loop": {"qdelay_sitl.control.laws"},
        "dynamics": {"qdelay_sitl.model"}, "af": {"qdelay_sitl.model"}, "qdelay_sitl": {"qdelay_sitl.sim.step"},
    }
    assert {k: set(v) for k, v in _parsed_import_map(src).items()} == got


NUMBA_IMPL_PROBE = '''
import json, sys
import numpy as np
from qdelay_sitl.jit import kernel


@kernel
def solve_sized(n, a, b):
    out = np.empty(n)  # numba.np.arrayobj's implementation; n < 0 raises there
    out[:] = np.linalg.solve(a, b)  # numba.np.linalg's; a singular matrix raises there
    return out


def outcome(*args):
    try:
        return solve_sized(*args).tolist()
    except Exception as exc:  # noqa: BLE001 - the probe reports whatever the kernel raised
        return f"{type(exc).__name__}: {exc}"


a = np.array([[2.0, 1.0], [1.0, 3.0]])
b = np.array([1.0, 2.0])
print(json.dumps({"solved": outcome(2, a, b), "negative": outcome(-1, a, b), "singular": outcome(2, a * 0.0, b),
                  "loaded": solve_sized.stats.cache_hits.total(),
                  "imported": sorted(m for m in ("numba.np.arrayobj", "numba.np.linalg") if m in sys.modules)}))
'''


@pytest.mark.timeout(300)
def test_given_a_cached_kernel_with_numbas_own_implementations_then_a_fresh_process_loads_it_and_raises_as_compiled(
        tmp_path):
    # jit._rebuild_env_unimported gives the environments of numba's implementation modules (arrayobj, linalg)
    # their constants but not their module dictionary, so loading does not import those modules; the loaded
    # kernel must still compute and raise exactly what the freshly compiled one did.
    (tmp_path / "probe_impl.py").write_text(NUMBA_IMPL_PROBE)

    def run() -> dict:
        out = subprocess.run([sys.executable, str(tmp_path / "probe_impl.py")], cwd=tmp_path,
                             env={"PYTHONPATH": f"{tmp_path}:{REPO}", "PATH": ""}, capture_output=True, text=True,
                             timeout=240, check=True)
        return __import__("json").loads(out.stdout.strip().splitlines()[-1])

    compiled, loaded = run(), run()
    assert compiled["loaded"] == 0 and loaded["loaded"] == 1
    assert loaded["imported"] == [] and compiled["imported"] == ["numba.np.arrayobj", "numba.np.linalg"]
    assert loaded["solved"] == compiled["solved"] == pytest.approx([0.2, 0.6])
    assert loaded["negative"] == compiled["negative"] and compiled["negative"].startswith("ValueError")
    assert loaded["singular"] == compiled["singular"] and compiled["singular"].startswith("LinAlgError")
