"""Ctrl-C never costs a finished run (issue 25): ``qdelay-sitl reproduce --quick`` over an existing results
folder, sent SIGINT at several moments -- during the batch, as the staging folder gets its first figures (after
results.json), as it gets report.md (the last file) -- ends with one line, exit 130 and no traceback, and the
results folder is afterwards either the old one, byte for byte, or a whole new one; no staging folder is left beside it.

The real console script in a subprocess; the moments are found by watching the staging folder, not by
sleeping, so each lands where it is meant to (or, on a fast machine, after the run finished: then the
folder must be the new one, whole)."""

from __future__ import annotations

import hashlib
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.timeout(600)
SCRIPT = str(Path(sys.executable).parent / "qdelay-sitl")


def _tree(d: Path) -> dict[str, str]:
    return {str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir"
            for p in sorted(d.rglob("*"))}


def _whole(d: Path, like: dict[str, str]) -> bool:
    """A complete results folder: the same entries as a complete one and a results.json that parses."""
    names = set(_tree(d))
    try:
        json.loads((d / "results.json").read_text())
    except (OSError, ValueError):
        return False
    return names == set(like)


def _stage(out: Path) -> Path | None:
    hits = [p for p in out.parent.glob(f".{out.name}.partial-*") if not p.name.endswith(".old")]
    return hits[0] if hits else None


MOMENTS = {
    "batch": lambda st: False,  # 4 s after the start: loading, compiling or flying
    "figures": lambda st: any((st / "figures").glob("*.png")) if (st / "figures").is_dir() else False,
    "report.md": lambda st: (st / "report.md").exists(),
}


@pytest.fixture(scope="module")
def previous(tmp_path_factory) -> tuple[Path, dict[str, str]]:
    """A results folder written by a whole ``reproduce --quick``, and its tree (names and digests)."""
    d = tmp_path_factory.mktemp("rep")
    out = d / "results"
    r = subprocess.run([SCRIPT, "reproduce", "--quick", "--out", str(out)], capture_output=True, text=True,
                       timeout=500, cwd=d)
    assert r.returncode == 0, r.stderr[-3000:]
    assert _stage(out) is None and (out / "report.md").is_file()
    return out, _tree(out)


@pytest.mark.parametrize("moment", list(MOMENTS))
def test_given_previous_results_when_reproduce_is_interrupted_then_they_are_intact_or_the_new_ones_whole(
        previous, moment):
    out, before = previous
    p = subprocess.Popen([SCRIPT, "reproduce", "--quick", "--out", str(out)], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, cwd=out.parent)
    t0 = time.monotonic()
    while p.poll() is None:
        st = _stage(out)
        if (moment == "batch" and time.monotonic() - t0 > 4.0) or (st is not None and MOMENTS[moment](st)):
            p.send_signal(signal.SIGINT)
            break
        time.sleep(0.002)
    _, err = p.communicate(timeout=120)
    print(f"{moment}: exit {p.returncode}: {err.strip().splitlines()[-1] if err.strip() else ''}")
    assert "Traceback" not in err, err
    assert _stage(out) is None and not list(out.parent.glob(".*.partial-*")), "a staging folder was left"
    after = _tree(out)
    if p.returncode == 130:
        last = err.strip().splitlines()[-1]
        assert last.startswith("qdelay-sitl reproduce: interrupted"), err
        kept = "as they were" in last or "before any results were written" in last
        assert (kept and after == before) or ("are whole" in last and _whole(out, before)), (
            f"{last}\nbefore {sorted(before)}\nafter {sorted(after)}")
    else:
        assert p.returncode == 0, err  # the signal came after the end: the new results, whole
        assert _whole(out, before)
    if after != before:  # the new results are the previous ones for the next moment
        before.clear()
        before.update(after)
