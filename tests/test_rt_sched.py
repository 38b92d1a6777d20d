"""Real-time scheduling of the realtime processes (qdelay_sitl/rt_sched.py, issue 10): the request, its
refusal, and a real router process whose every thread runs under the policy its log line names."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
from pathlib import Path

import pytest

from qdelay_sitl import rt_sched
from qdelay_sitl.rt_sched import check_priority, request_realtime

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _proc_helpers import PY, Procs, free_ports  # noqa: E402

SCHED_OTHER, SCHED_FIFO = 0, 1


@pytest.mark.parametrize("bad", [-1, 100, 1.5, True, "10"])
def test_given_a_priority_outside_0_to_99_when_checked_then_value_error_naming_it(bad):
    with pytest.raises(ValueError, match="0..99"):
        check_priority(bad)


def test_given_priority_0_when_requested_then_nothing_is_asked_of_the_os(monkeypatch):
    called = []
    monkeypatch.setattr(os, "sched_setscheduler", lambda *a: called.append(a), raising=False)
    assert request_realtime(0, logging.getLogger("t")) is False
    assert called == []


def test_given_the_os_refuses_when_requested_then_false_and_one_line_saying_normal_scheduler(monkeypatch, caplog):
    def refuse(*_a):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(rt_sched.os, "sched_setscheduler", refuse)
    with caplog.at_level(logging.INFO):
        assert request_realtime(10, logging.getLogger("t")) is False
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 1 and "not permitted" in lines[0] and "normal scheduler" in lines[0]


def test_given_a_process_that_requested_fifo_when_it_starts_a_thread_then_the_thread_inherits_the_policy():
    # in a child process: the test process's own scheduling is never changed
    code = (
        "import logging, os, threading\n"
        "from qdelay_sitl.rt_sched import request_realtime\n"
        "ok = request_realtime(10, logging.getLogger('t'))\n"
        "seen = []\n"
        "t = threading.Thread(target=lambda: seen.append(os.sched_getscheduler(0))); t.start(); t.join()\n"
        "print(ok, os.sched_getscheduler(0), seen[0], os.sched_getparam(0).sched_priority)\n"
    )
    out = subprocess.run([PY, "-c", code], capture_output=True, text=True, timeout=60, check=True).stdout.split()
    if out[0] == "True":
        assert out[1:] == [str(SCHED_FIFO), str(SCHED_FIFO), "10"]
    else:  # not permitted here: the request changed nothing
        assert out[1:3] == [str(SCHED_OTHER), str(SCHED_OTHER)]


def _policies(pid: int) -> set[int]:
    """The scheduling policy (field 41 of /proc/<pid>/task/<tid>/stat) of every thread of ``pid``."""
    out = set()
    for tid in os.listdir(f"/proc/{pid}/task"):
        stat = Path(f"/proc/{pid}/task/{tid}/stat").read_text()
        out.add(int(stat.rsplit(")", 1)[1].split()[38]))
    return out


def test_given_a_router_started_by_default_when_it_runs_then_every_thread_has_the_policy_its_log_names(tmp_path):
    (port,) = free_ports(1)
    with Procs(tmp_path) as procs:
        r = procs.start("router", [PY, "-m", "qdelay_sitl.cli", "router", "--listen", f"tcp/127.0.0.1:{port}"])
        r.wait_for("router ready", 30)
        policies = _policies(r.p.pid)
        text = r.text
    assert "real-time scheduling" in text, text
    expected = SCHED_FIFO if "SCHED_FIFO priority 10" in text else SCHED_OTHER
    assert policies == {expected}, (policies, text)


def test_given_rt_priority_0_when_a_router_runs_then_every_thread_keeps_the_normal_scheduler(tmp_path):
    (port,) = free_ports(1)
    with Procs(tmp_path) as procs:
        r = procs.start("router", [PY, "-m", "qdelay_sitl.cli", "router", "--listen", f"tcp/127.0.0.1:{port}",
                                   "--rt-priority", "0"])
        r.wait_for("router ready", 30)
        policies = _policies(r.p.pid)
        text = r.text
    assert policies == {SCHED_OTHER} and "SCHED_FIFO" not in text, text


def test_given_up_with_rt_priority_when_children_built_then_router_plant_and_gateway_all_get_it():
    from qdelay_sitl.cli import build_parser
    from qdelay_sitl.commands.up import children

    args = build_parser().parse_args(["up", "--router", "--rt-priority", "0"])
    specs = {s.name: s.argv for s in children(args)}
    assert set(specs) == {"router", "plant", "gateway"}
    for argv in specs.values():
        assert argv[argv.index("--rt-priority") + 1] == "0"
