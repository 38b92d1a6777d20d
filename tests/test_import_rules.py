"""The dependency rules of docs/architecture.md, checked on the source (every import, also inside
functions): plant/ and gateway/ never import each other; qdelay_sitl's shared core imports neither process
package; its tools (CLI, commands, tools/) import only the processes' settings (plant/settings.py,
gateway/settings.py: a config loaded before both start), its console scripts (qdelay_sitl/console/) those and
their process's ``main`` and ``build_parser``, its testing kit (qdelay_sitl/testing) anything, the
one place where the two sides meet; the vehicle model (qdelay_sitl/model) depends on nothing but itself and jit."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _imports(path: Path) -> set[str]:
    """Every absolute module name ``path`` imports (``from a.b import c`` gives a.b and a.b.c)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
            out.update(f"{node.module}.{a.name}" for a in node.names)
    return out


def _violations(package: str, forbidden: tuple[str, ...], allowed_under: tuple[str, ...] = ()) -> list[str]:
    bad = []
    root = REPO / package
    for path in [root] if root.is_file() else sorted(root.rglob("*.py")):
        rel = path.relative_to(REPO).as_posix()
        if any(rel.startswith(a) for a in allowed_under):
            continue
        for name in sorted(_imports(path)):
            if name.split(".")[0] in forbidden or any(name == f or name.startswith(f + ".") for f in forbidden):
                bad.append(f"{rel} imports {name}")
    return bad


@pytest.mark.parametrize(("package", "other"), [("plant", "gateway"), ("gateway", "plant")])
def test_given_the_two_process_packages_then_neither_imports_the_other(package, other):
    assert _violations(package, (other,)) == []


TOOLS = ("qdelay_sitl/testing/", "qdelay_sitl/commands/", "qdelay_sitl/tools/", "qdelay_sitl/cli.py",
         "qdelay_sitl/console/")
SETTINGS = ("plant.settings", "gateway.settings")
# the console scripts qdelay-plant / qdelay-gateway start their process's main with both tables' reader
ENTRY_POINTS = {f"qdelay_sitl/console/{role}.py": (f"{role}.process.main", f"{role}.process.build_parser")
                for role in ("plant", "gateway")}


def test_given_the_shared_core_then_it_imports_no_process_package():
    assert _violations("qdelay_sitl", ("plant", "gateway"), allowed_under=TOOLS) == []


def test_given_the_tools_then_only_the_testing_kit_imports_more_of_a_process_package_than_its_settings():
    bad = []
    for tools in TOOLS[1:]:
        for line in _violations(tools.rstrip("/"), ("plant", "gateway")):
            where, name = line.split(" imports ", 1)
            entry = ENTRY_POINTS.get(where, ())
            if not any(name == s or name.startswith(s + ".") for s in SETTINGS) and name not in entry and not any(
                    e.startswith(name + ".") for e in entry):
                bad.append(line)
    assert bad == []


def test_given_the_vehicle_model_then_it_imports_nothing_of_the_project_but_itself_and_jit():
    bad = []
    for path in sorted((REPO / "qdelay_sitl/model").rglob("*.py")):
        for name in sorted(_imports(path)):
            top = name.split(".")[0]
            if top in ("plant", "gateway") or (
                top == "qdelay_sitl" and not name.startswith(("qdelay_sitl.model", "qdelay_sitl.jit"))
            ):
                bad.append(f"{path.relative_to(REPO).as_posix()} imports {name}")
    assert bad == []


def test_given_a_forbidden_import_then_the_check_reports_it(tmp_path, monkeypatch):
    # the check itself can fail: a gateway module importing the plant is caught, in a function too
    pkg = tmp_path / "gateway"
    pkg.mkdir()
    (pkg / "x.py").write_text("def f():\n    from plant.core import PlantCore\n    return PlantCore\n")
    monkeypatch.setattr(sys.modules[__name__], "REPO", tmp_path)
    assert _violations("gateway", ("plant",)) == [
        "gateway/x.py imports plant.core", "gateway/x.py imports plant.core.PlantCore",
    ]
