"""The pytest latency-injection kit (``qdelay_sitl.testing``, pytest11 entry point ``qdelay_sitl``).

Inner test files are run by a real ``pytest`` subprocess in their own directory, as a user's CI runs
them: the plugin loads from the installed entry point, fixtures start real plant and gateway processes
over real Zenoh, and afterwards no process of the inner run may be left - also when the inner test
fails or times out. Pure parts (config overlay, tracking score, frames) are tested in-process.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from qdelay_sitl.strict import ConfigError
from qdelay_sitl.testing.options import SitlOptions, scenario_overlay, write_configs
from qdelay_sitl.testing.tracking import CommandedPath, check_tracks, constant, tracking_report

REPO = Path(__file__).resolve().parent.parent
CONFIGS = REPO / "qdelay_sitl" / "configs"
ROBUST = CONFIGS / "controllers" / "robust.toml"
# Hang guards, not speed limits: an inner run that starts two SITLs took 10-31 s at load 1-10 on the 2-core CI
# machine and 50.4 s at load 15 (three realtime loops and two builds beside it), where the old 50 s guard
# killed a run that was working. A run that hangs is still caught, with its output (run_inner).
INNER_GUARD_S = 180.0
pytestmark = pytest.mark.timeout(INNER_GUARD_S + 60)


# ---------------------------------------------------------------------------------------------- helpers
def _cmdlines() -> dict[int, str]:
    out = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                out[int(d.name)] = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                continue
    return out


def _left_behind(marker: str) -> dict[int, str]:
    me = os.getpid()
    return {pid: c for pid, c in _cmdlines().items() if marker in c and pid != me}


def run_inner(tmp_path: Path, source: str, *args: str,
              timeout_s: float = INNER_GUARD_S) -> subprocess.CompletedProcess:
    """Run ``source`` as ``test_inner.py`` with a fresh pytest in ``tmp_path/inner``; afterwards assert no
    process whose command line names that directory (every config and log of the run lives there) is
    alive."""
    d = tmp_path / "inner"
    d.mkdir()
    (d / "test_inner.py").write_text(textwrap.dedent(source))
    base = d / "basetemp"
    cmd = [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-q", "-rA", f"--basetemp={base}",
           str(d / "test_inner.py"), *args]
    p = subprocess.Popen(cmd, cwd=d, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                         start_new_session=True)
    hung = False
    try:
        out, _ = p.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        hung = True
        os.killpg(p.pid, 9)
        try:
            out, _ = p.communicate(timeout=10)
        except subprocess.TimeoutExpired:  # a grandchild still holds the pipe: report without its output
            out = ""
    finally:
        if p.poll() is None:
            os.killpg(p.pid, 9)
            p.wait(5)
    res = subprocess.CompletedProcess(cmd, p.returncode, out, "")
    deadline = time.monotonic() + 2.0
    while (left := _left_behind(str(d))) and time.monotonic() < deadline:
        time.sleep(0.1)
    for pid in left:  # keep the machine clean even when the assertion below fails
        try:
            os.kill(pid, 9)
        except ProcessLookupError:
            pass
    assert not left, f"processes left behind by the inner run: {left}\n{out}"
    assert not hung, f"the inner run did not end within {timeout_s} s; its output:\n{out}"
    return res


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    stat = Path(f"/proc/{pid}/stat")
    return stat.exists() and stat.read_text().rsplit(")", 1)[1].split()[0] == "Z"


# ---------------------------------------------------------------------------------------------- pure parts
def test_overlay_replaces_only_what_the_options_set(tmp_path):
    opts = SitlOptions(scenario="table2/0.2", payload_kg=0.3, delay={"kind": "paper_variable",
                       "loss": {"probability": 0.1, "seed": 3}}, duration_s=7.0, controller="lee")
    w = write_configs(opts, tmp_path)
    s = w.scenario
    assert s.name == "table2/0.2" and s.duration_s == 7.0 and s.control_dt_s == 0.004
    plain = write_configs(SitlOptions(scenario="table2/0.2"), tmp_path / "plain").scenario
    assert s.payload_kg == 0.3 and s.vehicle.mass_kg == pytest.approx(plain.vehicle.mass_kg + 0.3)
    assert scenario_overlay(opts)["include"] == str(CONFIGS / "scenarios" / "table2" / "0.2.toml")
    assert s.delay == {"kind": "paper_variable", "loss": {"probability": 0.1, "seed": 3}}  # whole table replaced
    assert w.cfg.controller == "lee" and w.cfg.mode == "lockstep"
    assert w.cfg.plant.log == tmp_path / "plant.npz" and w.cfg.gateway.log == tmp_path / "gateway.npz"
    eps = {w.cfg.plant.listen[0], w.cfg.gateway.listen[0]}
    assert len(eps) == 2 and all(e.startswith("tcp/127.0.0.1:") for e in eps)
    assert w.cfg.plant.connect == w.cfg.gateway.listen and w.cfg.gateway.connect == w.cfg.plant.listen


def test_given_bad_delay_table_when_starting_then_config_error_names_the_key_and_nothing_starts(tmp_path):
    from qdelay_sitl.testing import Sitl

    h = Sitl(SitlOptions(scenario="table2/0", delay={"kind": "constant", "delay_s": -0.2}), tmp_path)
    with pytest.raises(ConfigError, match=r"delay\.delay_s"):
        h.start()
    assert h.children == [] and not (tmp_path / "plant.log").exists()
    with pytest.raises(ConfigError, match="dealy_s"):
        write_configs(SitlOptions(delay={"kind": "constant", "dealy_s": 0.2}), tmp_path / "b")
    with pytest.raises(ValueError, match="mode"):
        SitlOptions(mode="fast").check()
    with pytest.raises(ValueError, match="identity"):
        SitlOptions(identity="betaflight").check()


def test_tracking_report_scores_each_axis_and_the_message_names_the_axis_over_its_limit():
    t = np.arange(0, 10, 0.01)
    path = CommandedPath()
    path.add(0.0, 5.0, constant((0, 0, 2)))
    path.add(5.0, 10.0, constant((2, 0, 2)))
    p = np.where(t[:, None] < 5.0, [0.0, 0.0, 2.0], [2.0, 0.0, 2.0]) + [0.0, 0.1, -0.05]
    p[(t >= 5.0) & (t < 6.0), 0] = 0.0  # a 1 s transient after the step
    with_transient = tracking_report(t, p, path.sample(t))
    settled = tracking_report(t, p, path.sample(t, settle_s=1.0))
    assert settled.rmse_m == pytest.approx((0.0, 0.1, 0.05)) and settled.samples == 800
    assert with_transient.rmse_m[0] == pytest.approx(math.sqrt(100 * 4 / 1000))
    assert with_transient.max_error_m == pytest.approx(math.sqrt(4 + 0.01 + 0.0025))
    check_tracks(settled, rmse_below=0.11)
    with pytest.raises(AssertionError) as e:
        check_tracks(settled, rmse_below=(0.2, 0.05, 0.2))
    msg = str(e.value)
    assert "did not track: y 0.100 m >= 0.050 m" in msg and "x 0.000 m" in msg and "800 samples" in msg
    p[300, 2] = math.nan
    with pytest.raises(AssertionError, match="non-finite ground truth at t = 3.000 s"):
        tracking_report(t, p, path.sample(t))
    with pytest.raises(AssertionError, match="no ground-truth sample"):
        tracking_report(t, p, path.sample(t), since_s=20.0)


@settings(max_examples=40, deadline=None)
@given(st.tuples(*[st.floats(-3, 3)] * 3))
def test_a_constant_offset_scores_its_size_on_each_axis(offset):
    t = np.linspace(0, 4, 401)
    path = CommandedPath()
    path.add(0.0, 5.0, lambda tt: np.stack([np.sin(tt), np.cos(tt), tt], axis=-1))
    p = path.sample(t) + np.asarray(offset)
    r = tracking_report(t, p, path.sample(t))
    assert r.rmse_m == pytest.approx(tuple(abs(v) for v in offset), abs=1e-9)
    assert r.rmse_3d_m == pytest.approx(math.dist((0, 0, 0), offset), abs=1e-9)


def test_pilot_frames_and_mode_names_match_the_gateways():
    from gateway.mavlink import frames
    from gateway.mavlink.modes import Identity, custom_mode, modes_of
    from qdelay_sitl.testing.pilot import mode_name, ned_from_enu, yaw_ned_from_enu

    for ident in Identity:
        for m in modes_of(ident):
            shown = "AUTO" if (ident == Identity.ARDUPILOT and m.value == "Mission") else m.value  # Copter's name
            assert mode_name(ident.value, custom_mode(ident, m)).lower() == shown.lower()
    p = (1.0, -2.0, 3.0)
    assert ned_from_enu(p) == pytest.approx(tuple(frames.ned_from_enu(np.array(p))))
    for yaw in (0.0, 0.3, math.pi / 2, -2.5, 3.0):
        assert frames.yaw_enu_from_ned(yaw_ned_from_enu(yaw)) == pytest.approx(math.remainder(yaw, 2 * math.pi))


# ---------------------------------------------------------------------------------------------- real processes
def test_lockstep_paper_row_with_injected_delay_flies_through_the_fixture(tmp_path):
    figures = tmp_path / "figures.json"
    res = run_inner(tmp_path, f"""
        import json, pytest

        @pytest.mark.sitl(scenario="table2/0.2", duration_s=10.0, controller_config={str(ROBUST)!r},
                          delay={{"kind": "constant", "delay_s": 0.2}})
        def test_delayed_row_tracks(sitl):
            live = sitl.truth()                     # ground truth over Zenoh while it flies
            result = sitl.run_to_end()
            assert not result.diverged
            report = sitl.assert_tracks(rmse_below=(0.2, 0.2, 1.5))
            stats = sitl.link_stats()
            t, x = sitl.truth_history()
            log = sitl.flight_log()
            json.dump({{"rmse": list(result.rmse_m), "report": list(report.rmse_m), "live_t0": live.t_s,
                       "n_live": len(t), "t_last": float(t[-1]), "applied_delay_s": stats.applied_delay_s,
                       "received": stats.received, "lost": stats.lost, "applied": stats.applied,
                       "log_z_max": float(log["p_enu_m"][:, 2].max()), "live_z_max": float(x[:, 2].max()),
                       "pids": sitl.pids()}}, open({str(figures)!r}, "w"))
    """)
    assert res.returncode == 0, res.stdout
    f = json.loads(figures.read_text())
    assert f["report"] == pytest.approx(f["rmse"])  # assert_tracks scores what qdelay-sitl fly scores
    assert f["rmse"][0] < 0.2 and f["rmse"][1] < 0.2
    assert f["applied_delay_s"] == pytest.approx(0.2)
    assert f["received"] == 2500 and f["lost"] == 0  # 10 s at 250 Hz, lockstep: every command
    assert f["applied"] == 2500 - 50  # the last 0.2 s of commands were still in flight when the run ended
    assert f["n_live"] >= 2000 and f["t_last"] == pytest.approx(9.996)
    assert f["live_z_max"] == pytest.approx(f["log_z_max"], abs=0.05)
    assert all(_gone(pid) for pid in f["pids"])


def test_variable_delay_with_jitter_and_loss_shows_in_the_link_statistics(tmp_path):
    figures = tmp_path / "figures.json"
    res = run_inner(tmp_path, f"""
        import json

        def test_lossy(sitl_factory):
            sitl = sitl_factory(scenario="table2/variable", duration_s=8.0, controller_config={str(ROBUST)!r},
                                delay={{"kind": "paper_variable", "jitter": {{"kind": "uniform", "width_s": 0.02,
                                       "seed": 1}}, "loss": {{"probability": 0.1, "seed": 2}}}})
            result = sitl.run_to_end()
            s = sitl.link_stats()
            json.dump({{"received": s.received, "lost": s.lost, "late": s.late, "diverged": result.diverged,
                       "delay_max": float(max(d for d in result.delay_s if d == d))}}, open({str(figures)!r}, "w"))
    """)
    assert res.returncode == 0, res.stdout
    f = json.loads(figures.read_text())
    # lockstep: every one of the 2000 steps' commands arrives; the profile's 10 % loss drops them in the
    # plant's delay line, where they are counted as lost
    assert f["received"] == 2000 and 0.05 < f["lost"] / f["received"] < 0.15, f
    assert not f["diverged"] and 0.0 < f["delay_max"] <= 0.8 * (1 - math.cos(2 * math.pi * 8 / 20)) / 2 + 0.05


def test_given_inner_test_fails_then_teardown_leaves_no_process_and_the_report_has_the_logs(tmp_path):
    pidfile = tmp_path / "pids.json"
    res = run_inner(tmp_path, f"""
        import json

        def test_fails(sitl_factory):
            a = sitl_factory(scenario="table2/0", duration_s=3600.0)     # a flight far longer than the test
            b = sitl_factory(scenario="table2/0", duration_s=3600.0, vehicle_id="uav2")
            json.dump(a.pids() + b.pids(), open({str(pidfile)!r}, "w"))
            assert a.truth().t_s >= 0.0 and b.truth().t_s >= 0.0
            assert False, "deliberate failure"
    """)
    assert res.returncode == 1 and "1 failed" in res.stdout, res.stdout
    assert "deliberate failure" in res.stdout
    assert "sitl sitl0 logs" in res.stdout and "sitl sitl1 logs" in res.stdout and "plant up" in res.stdout
    pids = json.loads(pidfile.read_text())
    assert len(pids) == 4 and all(_gone(pid) for pid in pids)


def test_given_inner_test_times_out_then_teardown_still_stops_everything(tmp_path):
    pidfile = tmp_path / "pids.json"
    res = run_inner(tmp_path, f"""
        import json, time, pytest

        # the test body's timeout, not the fixture's start (under load a start took longer than 8 s and the
        # timeout then fired before the test had its pids: a different test)
        @pytest.mark.timeout(8, func_only=True)
        @pytest.mark.sitl(scenario="table2/0", duration_s=3600.0)
        def test_hangs(sitl):
            json.dump(sitl.pids(), open({str(pidfile)!r}, "w"))
            time.sleep(60)
    """)
    assert res.returncode == 1 and "Timeout" in res.stdout, res.stdout
    pids = json.loads(pidfile.read_text())
    assert len(pids) == 2 and all(_gone(pid) for pid in pids)


def test_assert_tracks_failure_message_says_what_did_not_track(tmp_path):
    res = run_inner(tmp_path, f"""
        import pytest

        @pytest.mark.sitl(scenario="table2/0.2", duration_s=4.0, controller_config={str(ROBUST)!r})
        def test_too_tight(sitl):
            sitl.run_to_end()
            sitl.assert_tracks(rmse_below=0.001)
    """)
    assert res.returncode == 1, res.stdout
    assert "the vehicle did not track: x " in res.stdout
    assert "against the 'paper' trajectory of table2/0.2" in res.stdout


EXAMPLE = REPO / "examples" / "user_project" / "tests" / "test_vehicle_with_delay.py"


def test_the_documented_example_passes_as_a_users_ci_would_run_it(tmp_path):
    """Given the README's example file copied as is, when pytest runs it in a fresh directory, then it passes
    (real plant and gateway, 0.2 s injected delay, MAVLink arm/takeoff/setpoints/land) and leaves nothing."""
    res = run_inner(tmp_path, EXAMPLE.read_text())
    assert res.returncode == 0 and "1 passed" in res.stdout, res.stdout


def test_ardupilot_identity_flies_guided_setpoints_through_the_kit(tmp_path):
    """Given the ArduPilot identity, when the kit arms (GUIDED), takes off and flies two setpoints, then the
    vehicle tracks them and lands; nothing is left running."""
    res = run_inner(tmp_path, """
        import pytest

        @pytest.mark.timeout(70)
        @pytest.mark.sitl(scenario="sitl", identity="ardupilot", delay={"kind": "constant", "delay_s": 0.1})
        def test_guided(sitl):
            sitl.arm()
            sitl.wait_mode("GUIDED", timeout_s=5.0)
            sitl.takeoff(2.0)
            sitl.fly_setpoints([(0.0, 0.0, 0.0, 2.0, 0.0), (5.0, 1.0, -1.0, 2.0, 0.0)], hold_last_s=5.0)
            sitl.assert_tracks(rmse_below=0.3, settle_s=3.0)
            sitl.land()
            sitl.wait_landed(timeout_s=30.0)
    """)
    assert res.returncode == 0 and "1 passed" in res.stdout, res.stdout


def test_given_the_users_pytest_is_killed_outright_then_the_kits_processes_stop_themselves(tmp_path):
    """A CI job's timeout kills pytest with SIGKILL: no teardown runs. The kit's plant and gateway see their
    parent gone (procutil.stop_when_parent_gone) and stop as on SIGTERM, saying why in their logs, instead of
    flying their 3600 s on."""
    d = tmp_path / "inner"
    d.mkdir()
    pidfile = tmp_path / "pids.json"
    (d / "test_inner.py").write_text(textwrap.dedent(f"""
        import json, time

        def test_runs_long(sitl_factory):
            a = sitl_factory(scenario="table2/0", duration_s=3600.0)
            json.dump(a.pids(), open({str(pidfile)!r}, "w"))
            time.sleep(600)
    """))
    cmd = [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-q", f"--basetemp={d / 'basetemp'}",
           str(d / "test_inner.py")]
    p = subprocess.Popen(cmd, cwd=d, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    pids: list[int] = []
    try:
        deadline = time.monotonic() + INNER_GUARD_S
        while not pidfile.exists() and p.poll() is None and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(0.5)  # the file is written whole by then
        pids = json.loads(pidfile.read_text())
        assert len(pids) == 2 and not any(_gone(pid) for pid in pids)
        os.kill(p.pid, signal.SIGKILL)  # the pytest process alone, as a job runner's timeout does
        p.wait(5)
        deadline = time.monotonic() + 15.0
        while not all(_gone(pid) for pid in pids) and time.monotonic() < deadline:
            time.sleep(0.1)
        left = [pid for pid in pids if not _gone(pid)]
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
        for pid in _left_behind(str(d)):
            os.kill(pid, signal.SIGKILL)
    assert not left, f"kit processes still running 15 s after their pytest was killed: {left}"
    logs = "".join(f.read_text(errors="replace") for f in (d / "basetemp").rglob("*.log"))
    assert "is gone: stopping as on SIGTERM" in logs, logs[-2000:]
