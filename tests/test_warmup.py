"""The install's warm-up (``python -m qdelay_sitl.sim.warmup``, run by ``make venv``) writes the project's bytecode,
so that a command does not compile its modules from source in every process (issue 24)."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def test_given_no_bytecode_written_by_imports_when_warmup_writes_it_then_a_command_compiles_no_module_from_source(
        tmp_path):
    root = tmp_path / "src"
    for pkg in ("qdelay_sitl", "plant", "gateway"):
        shutil.copytree(REPO / pkg, root / pkg, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    env = dict(os.environ, PYTHONPATH=str(root), PYTHONDONTWRITEBYTECODE="1")

    def compiled_from_source() -> list[str]:
        r = subprocess.run([sys.executable, "-v", "-c", "import qdelay_sitl.commands.run, qdelay_sitl.sim.runner"],
                           cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300, check=True)
        return [ln for ln in r.stderr.splitlines() if ln.startswith(f"# code object from {root}")]

    before = compiled_from_source()
    assert len(before) > 30  # the imports alone write nothing under PYTHONDONTWRITEBYTECODE
    r = subprocess.run([sys.executable, "-c", "from qdelay_sitl.sim.warmup import write_bytecode\n"
                        "print(write_bytecode())"], cwd=tmp_path, env=env, capture_output=True, text=True,
                       timeout=300, check=True)
    assert r.stdout.strip() == "True", r.stderr
    assert (root / "plant" / "__pycache__").is_dir() and (root / "gateway" / "__pycache__").is_dir()
    assert compiled_from_source() == []
