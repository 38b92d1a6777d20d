"""Each command's start as a property (issue 25): hypothesis builds argument lists for every command of
``qdelay-sitl`` and for ``qdelay-plant`` / ``qdelay-gateway`` from its options and hostile values (non-finite,
huge, negative, wrong-typed, non-UTF-8 files and argv bytes, files where folders go), runs the real console
script, and asserts it either exits 2 with a message and no traceback, or exits 0, or -- when it got past
the door and started working -- stops on SIGINT without a traceback and leaves no child behind.

A subprocess per example, so the budget is small (``EXAMPLES`` per command)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from _proc_helpers import REPO, free_ports, loopback_config
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

pytestmark = pytest.mark.timeout(240)
BIN = Path(sys.executable).parent
EXAMPLES = 2
STARTED_AFTER_S = 10.0  # still running then: past the door, it is working (stopped with SIGINT)

NUMBERS = ["nan", "inf", "-inf", "1e300", "-1e300", "1e12", "-1", "0", "0.0001", "2", "abc", "", "70000",
           "9" * 30, b"\xff\xfe".decode("utf-8", "surrogateescape")]
FILES = ["g.toml", "dir.toml", "missing.toml", "afile", "ok.toml", "cnan.toml", "latin.toml"]
OUTS = ["afile", "afile/sub", "newout", "rdir", "fdir"]
VEHICLES = ["nan", "0", "-1", "abc", "11", "1", "1e300"]  # never a real fleet: that one binds the shared ports
# the processes' commands get a SITL config on fresh loopback ports unless the example gives one
NEEDS_CONFIG = ("up", "qdelay-plant", "qdelay-gateway")

# command -> (leading words, {option: values})
COMMANDS: dict[str, tuple[list[str], dict[str, list[str]]]] = {
    "run": (["qdelay-sitl", "run", "ok.toml"], {
        "--duration": NUMBERS, "--controller": ["pid", "lee"], "--controller-config": FILES,
        "--delay-on": ["all", "motors"], "--out": OUTS}),
    "run-scenario": (["qdelay-sitl", "run"], {"": FILES, "--out": OUTS, "--duration": ["0.002", "nan"]}),
    "fly": (["qdelay-sitl", "fly", "ok.toml"], {
        "--duration": NUMBERS, "--controller": ["pid", "nominal"], "--payload-kg": NUMBERS,
        "--control-dt": NUMBERS, "--out": OUTS, "--config": FILES}),
    "up": (["qdelay-sitl", "up"], {
        "--gcs-port": NUMBERS, "--api-port-base": NUMBERS, "--controller": ["pid"], "--payload-kg": NUMBERS,
        "--mavlink-link": ["garbage", "udpout:127.0.0.1:70000", "tcpin:x"], "--config": FILES, "--out": OUTS,
        "--vehicles": VEHICLES, "--scenario": FILES}),
    "reproduce": (["qdelay-sitl", "reproduce", "--quick"], {"--out": OUTS}),
    "margin": (["qdelay-sitl", "margin", "--quick"], {"--out": OUTS, "--mc-runs": NUMBERS, "--seed": NUMBERS}),
    "credentials": (["qdelay-sitl", "credentials"], {
        "--out": OUTS, "--vehicle": ["fleet", "uav1", "bad id", ""], "--observer": ["fleet", "a.b", "ok"]}),
    "router": (["qdelay-sitl", "router", "--listen", "tcp/127.0.0.1:0"], {
        "--credentials": FILES, "--config": FILES, "--vehicle": ["fleet", "uav1"]}),
    "qdelay-plant": (["qdelay-plant"], {
        "--config": FILES, "--controller": ["pid"], "--payload-kg": NUMBERS, "--vehicles": VEHICLES,
        "--scenario": FILES, "--controller-config": FILES}),
    "qdelay-gateway": (["qdelay-gateway"], {
        "--config": FILES, "--controller": ["pid"], "--payload-kg": NUMBERS, "--gcs-port": NUMBERS,
        "--scenario": FILES}),
}


@pytest.fixture(scope="module")
def door(tmp_path_factory) -> Path:
    """A working folder with the hostile files the argument lists name."""
    d = tmp_path_factory.mktemp("door")
    base = REPO / "qdelay_sitl" / "configs"
    (d / "g.toml").write_bytes(bytes(range(128, 256)) * 8)
    (d / "dir.toml").mkdir()
    (d / "afile").write_text("a file\n")
    (d / "ok.toml").write_text(f'include = "{base / "scenarios" / "paper_base.toml"}"\nduration_s = 0.5\n')
    (d / "cnan.toml").write_text((base / "controllers" / "robust.toml").read_text().replace(
        "c_hat = 0.0", "c_hat = nan"))
    (d / "latin.toml").write_bytes("name = 'caf\u00e9'\n".encode("latin-1"))
    (d / "rdir" / "results.json").mkdir(parents=True)
    (d / "fdir").mkdir()
    (d / "fdir" / "figures").write_text("")
    loopback_config(d, "door", {}, scenario=str(d / "ok.toml")).rename(d / "free.toml")
    return d


def _children(pid: int) -> list[int]:
    out = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                if int((p / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    out.append(int(p.name))
            except (OSError, IndexError, ValueError):
                continue
    return out


def _run(argv: list[str], cwd: Path) -> tuple[int, str, bool]:
    exe = [str(BIN / argv[0]), *argv[1:]]
    p = subprocess.Popen(exe, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         env=dict(os.environ, PYTHONUNBUFFERED="1"))
    started = False
    try:
        out, _ = p.communicate(timeout=STARTED_AFTER_S)
    except subprocess.TimeoutExpired:
        started = True
        kids = _children(p.pid)
        p.send_signal(signal.SIGINT)
        try:
            out, _ = p.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            p.kill()
            out, _ = p.communicate()
            text = out.decode(errors="replace")
            raise AssertionError(f"{argv}: did not stop within 30 s of SIGINT:\n{text}") from None
        time.sleep(0.5)
        alive = [k for k in kids if Path(f"/proc/{k}").exists()
                 and "Z" not in (Path(f"/proc/{k}/stat").read_text().rsplit(")", 1)[1].split()[0:1] or ["Z"])]
        assert not alive, f"{argv}: children {alive} left after SIGINT"
    return p.returncode, out.decode(errors="replace"), started


@st.composite
def argv_of(draw, name: str) -> list[str]:
    lead, options = COMMANDS[name]
    argv = list(lead)
    for opt in draw(st.lists(st.sampled_from(sorted(options)), min_size=1, max_size=3, unique=True)):
        value = draw(st.sampled_from(options[opt]))
        argv += [value] if opt == "" else [opt, value]
    if name in NEEDS_CONFIG and "--config" not in argv:
        argv += ["--config", "free.toml"]
    if name == "up":
        argv += ["--router-endpoint", f"tcp/127.0.0.1:{free_ports(1)[0]}"]
    if name == "credentials" and "--out" not in argv:
        argv += ["--out", "newout"]
    if name == "credentials" and "--vehicle" not in argv:
        argv += ["--vehicle", "uav1"]
    return argv


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_given_hostile_arguments_when_a_command_starts_then_exit_2_with_a_message_or_it_works_never_a_traceback(
        door, name):
    @settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck), database=None)
    @given(argv=argv_of(name))
    def check(argv):
        code, text, started = _run(argv, door)
        shown = f"{argv} -> exit {code}{' (stopped by SIGINT)' if started else ''}:\n{text[-3000:]}"
        assert "Traceback" not in text, shown
        if not started:
            assert code in (0, 2), shown
            if code == 2:
                assert text.strip(), shown  # a message saying what is wrong

    check()


@pytest.mark.parametrize("argv", [["fly", "--payload-kg", "1e300"], ["up", "--payload-kg", "1001"]])
def test_given_a_payload_no_quadrotor_lifts_when_given_on_the_command_line_then_exit_2_naming_the_range(argv):
    r = subprocess.run([sys.executable, "-m", "qdelay_sitl.cli", *argv, "--out", "/nonexistent/never"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--payload-kg: must be <= 1000" in r.stderr, r.stderr
