"""Compose, don't inherit (docs/architecture.md): no production class has two or more project base classes.

``python tests/test_composition.py`` lists every production class (qdelay_sitl/, plant/, gateway/) with a
project base class, as ``path::Class(bases)``: the classes to read when the rule is in doubt."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PROJECT = ("qdelay_sitl", "plant", "gateway")


def _project_names(tree: ast.Module) -> set[str]:
    """The names a module binds to project objects: its own classes and what it imports from the project."""
    names = {n.name for n in ast.walk(tree) if isinstance(n, ast.ClassDef)}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.level > 0 or (node.module or "").split(".")[0] in PROJECT):
            names.update(a.asname or a.name for a in node.names)
        elif isinstance(node, ast.Import):
            names.update((a.asname or a.name).split(".")[0] for a in node.names if a.name.split(".")[0] in PROJECT)
    return names


def _root(expr: ast.expr) -> str | None:
    """The first name of a base expression (``a`` of ``a.b.C``, ``C`` of ``C[int]``)."""
    while isinstance(expr, ast.Attribute | ast.Subscript):
        expr = expr.value
    return expr.id if isinstance(expr, ast.Name) else None


def project_bases() -> list[tuple[str, str, list[str]]]:
    """(path, class, its project base classes) of every production class that has one."""
    out = []
    for top in PROJECT:
        for path in sorted((REPO / top).rglob("*.py")):
            tree = ast.parse(path.read_text(), str(path))
            own = _project_names(tree)
            for node in ast.walk(tree):
                if isinstance(node, ast.ClassDef):
                    bases = [ast.unparse(b) for b in node.bases if _root(b) in own]
                    if bases:
                        out.append((path.relative_to(REPO).as_posix(), node.name, bases))
    return out


def test_given_the_production_classes_then_none_has_two_or_more_project_base_classes():
    assert [(p, c, b) for p, c, b in project_bases() if len(b) >= 2] == []


def test_given_a_class_of_two_project_mixins_then_the_check_finds_it(tmp_path, monkeypatch):
    # the check can fail: a class over a same-module base and an imported project base is found
    (tmp_path / "plant").mkdir()
    (tmp_path / "plant" / "n.py").write_text(
        "import threading\nfrom plant.pub import Publishing\n\nclass Base:\n    pass\n\n"
        "class Node(Publishing, Base, threading.Thread):\n    pass\n")
    monkeypatch.setattr(sys.modules[__name__], "REPO", tmp_path)
    assert project_bases() == [("plant/n.py", "Node", ["Publishing", "Base"])]


if __name__ == "__main__":
    rows = project_bases()
    for path, cls, bases in rows:
        print(f"{path}::{cls}({', '.join(bases)})")
    print(f"{len(rows)} classes with a project base class, {sum(len(b) >= 2 for _, _, b in rows)} with two or more")
