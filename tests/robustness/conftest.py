"""Fixtures of the robustness suite: a results directory for ``benchmarks/robustness_summary.py`` and a
check, after every test, that no process the test started is still running."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import pytest

RESULTS_ENV = "QDELAY_ROBUSTNESS_RESULTS"


@pytest.fixture(scope="session")
def results_dir(tmp_path_factory) -> Path:
    """Where tests write one JSON of figures each: ``$QDELAY_ROBUSTNESS_RESULTS`` or a pytest tmp dir."""
    env = os.environ.get(RESULTS_ENV)
    d = Path(env) if env else tmp_path_factory.mktemp("robustness_results")
    d.mkdir(parents=True, exist_ok=True)
    return d


@pytest.fixture
def record(results_dir, request):
    """``record(category, **figures)``: write this test's figures as ``<results_dir>/<test id>.json``."""

    def _record(category: str, **figures) -> None:
        name = re.sub(r"[^A-Za-z0-9_.-]+", "_", request.node.nodeid.split("::", 1)[-1])
        doc = {"test": request.node.nodeid, "category": category, **figures}
        (results_dir / f"{name}.json").write_text(json.dumps(doc, indent=1, default=float) + "\n")

    return _record


def _cmdlines() -> dict[int, str]:
    out = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                out[int(d.name)] = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                continue
    return out


@pytest.fixture(autouse=True)
def no_process_left(tmp_path):
    """Fail the test if any process whose command line names its tmp_path (every config, log and
    trace of a test lives there) outlives it."""
    yield
    me = os.getpid()
    left = {pid: c for pid, c in _cmdlines().items() if str(tmp_path) in c and pid != me}
    assert not left, f"processes left behind: {left}"
