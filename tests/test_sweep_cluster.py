"""``qdelay-sitl sweep`` on real parts: the shipped example campaign (200 runs of 5 s) on this machine (the CI
check of the example), on a real Dask scheduler with two real ``dask worker`` processes each in its own
network namespace (separate hosts, joined by veth pairs to the scheduler's host) with one of them killed
mid-campaign, and interrupted by SIGINT at about half-way then resumed. Each table must equal the local
one row for row, every number bit-identical (``wall_s`` aside), every run recorded once."""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from _proc_helpers import PY, REPO, Procs, free_ports, hosts_joined_to_this_one, ip

pytestmark = pytest.mark.timeout(300)

CAMPAIGN = REPO / "examples" / "campaigns" / "controller_comparison.toml"
SWEEP = [PY, "-m", "qdelay_sitl.cli", "sweep", str(CAMPAIGN)]
DASK = str(Path(PY).parent / "dask")


def _table(out: Path) -> list[dict]:
    return pq.read_table(out / "runs.parquet").to_pylist()


def _bits(v):
    """A value as compared: floats by their 64 bits (NaN equal to itself, -0.0 not equal to 0.0)."""
    return np.float64(v).view(np.uint64).item() if isinstance(v, float) else v


def assert_same_table(a: list[dict], b: list[dict]) -> None:
    assert len(a) == len(b)
    for ra, rb in zip(a, b, strict=True):
        diff = {k: (ra[k], rb[k]) for k in ra if k != "wall_s" and _bits(ra[k]) != _bits(rb[k])}
        assert not diff, f"run {ra['run']}: {diff}"


def _part_rows(out: Path) -> int:
    return sum(pq.read_metadata(p).num_rows for p in (out / "parts").glob("*.parquet"))


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "out"
    r = subprocess.run([*SWEEP, "--out", str(out)], capture_output=True, text=True, timeout=280)
    assert r.returncode == 0, r.stderr[-3000:]
    return out, r


def test_given_the_example_campaign_when_swept_locally_then_every_run_recorded_with_a_summary_and_report(
        local_run):
    out, r = local_run
    rows = _table(out)
    assert [x["run"] for x in rows] == list(range(200)) and len({x["key"] for x in rows}) == 200
    assert {x["status"] for x in rows} == {"ok"}
    summary = __import__("json").loads((out / "summary.json").read_text())
    assert summary["recorded"] == summary["runs"] == 200 and summary["failed"] == 0
    robust = summary["controllers"]["adaptive (robust)"]
    assert robust["runs"] == 50 and robust["bounded"] == sum(
        x["outcome"] == "bounded" for x in rows if x["controller"] == "adaptive (robust)")
    assert set(summary["axes"]) == {"delay", "payload_kg"}
    assert (out / "report.png").stat().st_size > 10_000 and "## Along `delay`" in (out / "report.md").read_text()
    assert re.search(r"sweep: 200/200 runs, 0 failed, .* ETA", r.stderr)


@pytest.fixture
def two_hosts():
    """Two network namespaces, each joined to this host by a veth pair: ``[(ns, host_ip, own_ip)]``."""
    tag = os.getpid() % 100000
    with hosts_joined_to_this_one([f"qsw0{tag}", f"qsw1{tag}"], 100 + (os.getpid() + 7) % 150) as hosts:
        yield hosts


@contextlib.contextmanager
def _sigint_ignored():
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def _wait_runs(proc, at_least: int, timeout: float) -> int:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        found = re.findall(r"sweep: (\d+)/200 runs", proc.text)
        if found and int(found[-1]) >= at_least:
            return int(found[-1])
        assert proc.p.poll() is None, proc.text[-3000:]
        time.sleep(0.1)
    raise AssertionError(f"not {at_least} runs within {timeout} s:\n{proc.text[-3000:]}")


def test_given_two_dask_workers_on_separate_hosts_when_one_is_killed_mid_campaign_then_the_table_equals_the_local(
        tmp_path, local_run, two_hosts):
    (port,) = free_ports(1)
    out = tmp_path / "cluster"
    with Procs(tmp_path) as procs:
        sched = procs.start("scheduler", [DASK, "scheduler", "--host", "0.0.0.0", "--port", str(port),
                                          "--no-dashboard"])
        sched.wait_for("Scheduler at", 60)
        workers = [procs.start(f"worker{i}", [DASK, "worker", f"tcp://{host_ip}:{port}", "--host", own_ip,
                                              "--nthreads", "1", "--no-nanny", "--no-dashboard"],
                               prefix=["ip", "netns", "exec", ns])
                   for i, (ns, host_ip, own_ip) in enumerate(two_hosts)]
        for w in workers:
            w.wait_for("Registered to", 60)
        for ns, _, _ in two_hosts:  # the hosts reach the scheduler's host, not each other directly
            other = next(h for h in two_hosts if h[0] != ns)[2]
            assert ip("-n", ns, "route", "get", other, check=False).returncode != 0
        sweep = procs.start("sweep", [*SWEEP, "--out", str(out), "--scheduler", f"tcp://127.0.0.1:{port}",
                                      "--batch-size", "10"])
        _wait_runs(sweep, 40, 200)
        workers[0].p.kill()  # SIGKILL: its tasks in flight are lost, the scheduler reschedules them
        assert sweep.wait_exit(240) == 0, sweep.text[-3000:]
        assert workers[1].p.poll() is None
    assert re.search(r"removed|Remove worker|lost", sched.text, re.I), sched.text[-2000:]
    rows = _table(out)
    assert len({r["key"] for r in rows}) == 200 and {r["status"] for r in rows} == {"ok"}
    assert_same_table(_table(local_run[0]), rows)


def test_given_a_campaign_interrupted_at_half_when_rerun_then_only_unfinished_runs_run_and_the_table_is_the_same(
        tmp_path):
    # the example campaign with 30 s flights instead of 5 s: at 5 s the 200 runs take ~3 s since the
    # serial per-run kernel (64 runs/s), and the second half finished before a SIGINT sent at 100 landed
    long = tmp_path / "long.toml"
    text = CAMPAIGN.read_text(encoding="utf-8")
    assert "duration_s = 5.0" in text
    long.write_text(text.replace("duration_s = 5.0", "duration_s = 30.0"), encoding="utf-8")
    sweep = [*SWEEP[:-1], str(long)]
    whole = tmp_path / "whole"
    r = subprocess.run([*sweep, "--out", str(whole)], capture_output=True, text=True, timeout=280)
    assert r.returncode == 0, r.stderr[-3000:]
    out = tmp_path / "resumed"
    with Procs(tmp_path) as procs, _sigint_ignored():
        # started as a CI step or `cmd &` in a script starts it: with SIGINT ignored, inherited. Python then
        # installs no Ctrl-C handler of its own, so the command must (before, this sweep ran on to 200/200)
        first = procs.start("first", [*sweep, "--out", str(out), "--batch-size", "10"])
        _wait_runs(first, 100, 250)
        first.signal(signal.SIGINT)
        assert first.wait_exit(60) == 130, first.text[-3000:]
    assert "the same command resumes" in first.text
    recorded = _part_rows(out)
    assert 100 <= recorded < 200, recorded
    assert len(_table(out)) == recorded  # runs.parquet holds what was recorded when it stopped
    r = subprocess.run([*sweep, "--out", str(out), "--batch-size", "10"], capture_output=True, text=True, timeout=280)
    assert r.returncode == 0, r.stderr[-3000:]
    assert f"200 runs, {200 - recorded} to run" in r.stderr
    assert f"({200 - recorded} run now)" in r.stdout or f"{200 - recorded} run now" in r.stdout
    assert _part_rows(out) == 200  # nothing ran twice
    assert_same_table(_table(whole), _table(out))
