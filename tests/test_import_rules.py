"""The dependency rules of docs/architecture.md, checked on the source (every import, also inside
functions): plant/ and gateway/ never import each other; qdelay_sitl's shared core, tools/ with it (the
gateway writes results.json with it), imports neither process package; its tools (CLI, commands) import only
the processes' settings (plant/settings.py, gateway/settings.py: a config loaded before both start), its
console scripts (qdelay_sitl/console/) those (console/settings.py: the SITL config with both tables read, as
whoever starts both processes needs it) and their process's ``main`` and ``build_parser``, its testing kit
(qdelay_sitl/testing) anything, the one place where the two sides meet; the vehicle model (qdelay_sitl/model)
depends on nothing but itself and jit; and no two folders import each other, directly or round a longer loop
(a folder: a package under qdelay_sitl/, plant/ or gateway/, or a top-level module of qdelay_sitl); nor do
two modules inside a folder (testing/options.py and testing/secure.py once did)."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _imports_at(path: Path) -> dict[str, int]:
    """Every absolute module name ``path`` imports (``from a.b import c`` gives a.b and a.b.c), anywhere in the
    file (in a function too), with the first line that imports it."""
    out: dict[str, int] = {}
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        for name in names:
            out[name] = min(out.get(name, node.lineno), node.lineno)
    return out


def _imports(path: Path) -> set[str]:
    return set(_imports_at(path))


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


TOOLS = ("qdelay_sitl/testing/", "qdelay_sitl/commands/", "qdelay_sitl/cli.py",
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


PROJECT = ("qdelay_sitl", "plant", "gateway")


def _folder(module: str) -> str | None:
    """The folder ``module`` belongs to: ``qdelay_sitl.config`` (a package under qdelay_sitl/), ``qdelay_sitl.jit``
    (a top-level module, a folder of its own), ``gateway.mavlink`` (a package under gateway/), ``plant`` /
    ``gateway`` (their own top-level modules); None outside the project."""
    parts = module.split(".")
    if parts[0] not in PROJECT:
        return None
    if parts[0] == "qdelay_sitl":  # ``from qdelay_sitl import __version__``: the package itself, no folder
        sub = REPO / "qdelay_sitl" / parts[1] if len(parts) > 1 else None
        return f"qdelay_sitl.{parts[1]}" if sub and (sub.is_dir() or sub.with_suffix(".py").is_file()) else None
    return ".".join(parts[:2]) if len(parts) > 1 and (REPO / parts[0] / parts[1]).is_dir() else parts[0]


def _folder_edges() -> dict[str, dict[str, list[str]]]:
    """folder -> folder it imports -> the ``file:line`` of each import that makes the arrow (lazy ones too)."""
    edges: dict[str, dict[str, set[str]]] = {}
    for top in PROJECT:
        for path in sorted((REPO / top).rglob("*.py")):
            rel = path.relative_to(REPO)
            parts = list(rel.with_suffix("").parts)
            src = _folder(".".join(parts[:-1] if parts[-1] == "__init__" else parts)) or top
            for name, line in sorted(_imports_at(path).items()):
                dst = _folder(name)
                if dst is not None and dst != src:
                    edges.setdefault(src, {}).setdefault(dst, set()).add(f"{rel.as_posix()}:{line}")
    return {a: {b: sorted(where) for b, where in out.items()} for a, out in edges.items()}


def _cycles(edges: dict[str, dict[str, list[str]]]) -> list[str]:
    """Each group of folders (or modules) that import each other round a loop (strongly connected, Tarjan), with
    the imports that close it."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    groups: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(edges.get(v, {})):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while (w := stack.pop()) != v:
                group.append(w)
            groups.append(sorted([*group, v]))

    for v in sorted(set(edges) | {d for out in edges.values() for d in out}):
        if v not in index:
            visit(v)
    report = []
    for group in sorted(g for g in groups if len(g) > 1):
        arrows = [f"  {a} -> {b}: " + ", ".join(edges[a][b]) for a in group for b in sorted(edges.get(a, {}))
                  if b in group]
        report.append("cycle " + " <-> ".join(group) + "\n" + "\n".join(arrows))
    return report


def test_given_every_import_then_no_two_folders_import_each_other_round_a_loop():
    cycles = _cycles(_folder_edges())
    assert cycles == [], "folder-level import cycles (layers point down only):\n" + "\n".join(cycles)


def test_given_a_lazy_import_that_closes_a_loop_then_the_cycle_check_reports_it(tmp_path, monkeypatch):
    # the check itself can fail: a module-level arrow down and a function-level import back up is one cycle
    for folder, text in (("sim", "from qdelay_sitl.config.x import A\n"),
                         ("config", "def f():\n    from qdelay_sitl.sim.y import B\n    return B\n")):
        (tmp_path / "qdelay_sitl" / folder).mkdir(parents=True)
        (tmp_path / "qdelay_sitl" / folder / "m.py").write_text(text)
    monkeypatch.setattr(sys.modules[__name__], "REPO", tmp_path)
    assert _cycles(_folder_edges()) == [
        "cycle qdelay_sitl.config <-> qdelay_sitl.sim\n"
        "  qdelay_sitl.config -> qdelay_sitl.sim: qdelay_sitl/config/m.py:2\n"
        "  qdelay_sitl.sim -> qdelay_sitl.config: qdelay_sitl/sim/m.py:1",
    ]


def _module_of(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _module_edges() -> dict[str, dict[str, list[str]]]:
    """module -> project module it imports -> the ``file:line`` of each import (lazy ones too). ``from a import b``
    is an arrow to the module ``a.b`` when there is one (Python runs ``a/__init__.py`` first, but a package's
    submodules reaching each other through it is not a loop of theirs), else to ``a``."""
    paths = {_module_of(p): p for top in PROJECT for p in sorted((REPO / top).rglob("*.py"))}

    def resolve(name: str) -> str | None:
        while name and name not in paths:
            name = name.rpartition(".")[0]
        return name or None

    edges: dict[str, dict[str, set[str]]] = {}
    for src, path in paths.items():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [f"{node.module}.{a.name}" for a in node.names]
            else:
                continue
            where = f"{path.relative_to(REPO).as_posix()}:{node.lineno}"
            for dst in {resolve(n) for n in names} - {None, src}:
                edges.setdefault(src, {}).setdefault(dst, set()).add(where)
    return {a: {b: sorted(where) for b, where in out.items()} for a, out in edges.items()}


def test_given_every_import_then_no_two_modules_import_each_other_round_a_loop():
    cycles = _cycles(_module_edges())
    assert cycles == [], "module-level import cycles:\n" + "\n".join(cycles)


def test_given_two_modules_of_one_folder_that_import_each_other_then_the_module_check_reports_it(tmp_path, monkeypatch):
    # the check itself can fail: options -> secure at the top, secure -> options in a function, one folder
    pkg = tmp_path / "qdelay_sitl" / "testing"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "options.py").write_text("from qdelay_sitl.testing.secure import S\n")
    (pkg / "secure.py").write_text("def f():\n    from qdelay_sitl.testing import options\n    return options\n")
    monkeypatch.setattr(sys.modules[__name__], "REPO", tmp_path)
    assert _cycles(_folder_edges()) == []
    assert _cycles(_module_edges()) == [
        "cycle qdelay_sitl.testing.options <-> qdelay_sitl.testing.secure\n"
        "  qdelay_sitl.testing.options -> qdelay_sitl.testing.secure: qdelay_sitl/testing/options.py:1\n"
        "  qdelay_sitl.testing.secure -> qdelay_sitl.testing.options: qdelay_sitl/testing/secure.py:2",
    ]
