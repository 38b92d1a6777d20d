"""The house plan's sizes (docs/architecture.md, "Size exceptions"): no production module over 400 lines, no
function over 60 lines, outside tests. The scripts of benchmarks/ that print one figure after another are the
listed exceptions; a new one is a change to that table first."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FOLDERS = ("qdelay_sitl", "plant", "gateway", "benchmarks", "docker", "examples")
MAX_MODULE_LINES = 400
MAX_FUNCTION_LINES = 60
# docs/architecture.md's table: scripts, one figure after another, printed in order
EXCEPTIONS = {"benchmarks/bench_core.py::main", "benchmarks/soak.py::main",
              "benchmarks/robustness_summary.py::summarise"}


def _sources() -> list[Path]:
    return [p for folder in FOLDERS for p in sorted((REPO / folder).rglob("*.py"))]


def oversized(paths: list[Path]) -> list[str]:
    """``path: N lines`` of each module over the limit and ``path::function: N lines`` of each function over
    its limit (decorators not counted, nested functions on their own too)."""
    out = []
    for path in paths:
        rel = path.relative_to(REPO).as_posix()
        text = path.read_text()
        if (n := len(text.splitlines())) > MAX_MODULE_LINES:
            out.append(f"{rel}: {n} lines")
        for node in ast.walk(ast.parse(text, rel)):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_FUNCTION_LINES and f"{rel}::{node.name}" not in EXCEPTIONS:
                    out.append(f"{rel}::{node.name}: {n} lines")
    return out


def test_given_the_production_code_then_no_module_is_over_400_lines_and_no_function_over_60():
    assert oversized(_sources()) == []


def test_given_a_long_function_and_a_long_module_then_the_check_names_both(tmp_path, monkeypatch):
    # the check can fail: a 61-line function in a 401-line module is found twice
    path = tmp_path / "plant" / "big.py"
    path.parent.mkdir()
    body = "def f():\n" + "    x = 1\n" * 60 + "\n" * 340
    path.write_text(body)
    monkeypatch.setattr(sys.modules[__name__], "REPO", tmp_path)
    assert len(body.splitlines()) == 401
    assert oversized([path]) == ["plant/big.py: 401 lines", "plant/big.py::f: 61 lines"]


def test_given_the_listed_exceptions_then_each_is_still_over_the_limit():
    # an exception that shrank below the limit leaves the table (docs/architecture.md) with it
    found = set()
    for path in _sources():
        rel = path.relative_to(REPO).as_posix()
        for node in ast.walk(ast.parse(path.read_text(), rel)):
            if isinstance(node, ast.FunctionDef) and node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES:
                found.add(f"{rel}::{node.name}")
    assert EXCEPTIONS <= found
