"""Process faults mid-flight with real processes: SIGKILL the plant, the gateway, or the Zenoh router
(plant and gateway as clients of ``qdelay-sitl router``), then restart it. Each case asserts that the
fault is detected (the gateway's liveliness subscriber, the plant's command watchdog), that the plant
goes to its failsafe where it should, and that the loop resyncs after the restart; the times are
measured, printed and recorded, and only checked against generous bounds (shared 2-core machine)."""

from __future__ import annotations

import re
import signal
import time

import numpy as np
import pytest
from _proc_helpers import Procs, Routed

from ._rob import Monitor, flight_config, load_flight_log, write_scenario

pytestmark = pytest.mark.timeout(30)

CONST0 = {"kind": "constant", "delay_s": 0.0}
GENEROUS_S = 2.0  # detection bound asserted; the goals are far tighter, the figures are printed
FAILSAFE_RX = r"FAILSAFE: no command for [0-9.]+ s \(watchdog 0.100 s\)"


def seen_at(proc, pattern: str, timeout: float, after: int = 0) -> tuple[float, re.Match]:
    """Wait until ``pattern`` appears in ``proc``'s log past offset ``after``; returns (monotonic time it
    was seen, match). Polls every 10 ms, so times are upper bounds by up to ~10 ms."""
    deadline = time.monotonic() + timeout
    rx = re.compile(pattern)
    while time.monotonic() < deadline:
        m = rx.search(proc.text, after)
        if m:
            return time.monotonic(), m
        if proc.p.poll() is not None:
            m = rx.search(proc.text, after)
            if m:
                return time.monotonic(), m
            raise AssertionError(f"{proc.name} exited ({proc.p.returncode}) before /{pattern}/:\n{proc.text}")
        time.sleep(0.01)
    raise AssertionError(f"{proc.name}: no /{pattern}/ within {timeout} s:\n{proc.text}")


def _sod(t_wall: float) -> float:
    """Seconds of the local day of a ``time.time()`` value (the processes log local ``%H:%M:%S.msec``)."""
    lt = time.localtime(t_wall)
    return lt.tm_hour * 3600 + lt.tm_min * 60 + lt.tm_sec + (t_wall % 1.0)


def logged_after(proc, pattern: str, t_wall: float, timeout: float) -> float:
    """Wait for a log line matching ``pattern``; return how long after ``t_wall`` (``time.time()``) the
    process logged it [s], from the line's own millisecond timestamp (no polling error)."""
    proc.wait_for(pattern, timeout)
    rx = re.compile(pattern)
    for line in proc.text.splitlines():
        if rx.search(line):
            h, m, sec = line.split()[0].split(":")
            return (int(h) * 3600 + int(m) * 60 + float(sec) - _sod(t_wall)) % 86400.0
    raise AssertionError(pattern)


def _cfg(tmp_path, vehicle, duration_s, mode="realtime", name="scenario", log="plant.npz"):
    scen = write_scenario(tmp_path, CONST0, duration_s=duration_s, name=name)
    return flight_config(tmp_path, vehicle, scen, mode,
                         plant={"watchdog_s": 0.1, "failsafe": "cut", "link_rate_hz": 20.0,
                                "log": tmp_path / log})


def test_given_realtime_flight_when_plant_sigkilled_and_restarted_then_gateway_detects_and_resyncs(
        tmp_path, record):
    vehicle = "rob_pk"
    cfg = _cfg(tmp_path, vehicle, 30.0)
    cfg2 = tmp_path / "sitl2.toml"  # the restarted plant: same ports, a short flight, its own log
    scen2 = write_scenario(tmp_path, CONST0, duration_s=2.0, name="scenario2")
    cfg2.write_text(cfg.read_text().replace(str(tmp_path / "plant.npz"), str(tmp_path / "plant2.npz"))
                    .replace(str(tmp_path / "scenario.toml"), str(scen2)))
    with Procs(tmp_path) as procs:
        gw = procs.gateway(cfg)
        plant = procs.plant(cfg)
        plant.wait_for(r"gateway alive", 20)
        gw.wait_for(r"plant alive", 20)
        time.sleep(1.5)
        t_kill = time.monotonic()
        plant.p.send_signal(signal.SIGKILL)
        plant.p.wait(5)
        m = gw.wait_for(r"plant liveliness lost \(mono ([0-9.]+)\): stopped commanding", 10)
        detect_s = float(m.group(1)) - t_kill
        t_restart = time.monotonic()
        plant2 = procs.plant(cfg2, "plant2")
        m = gw.wait_for(r"plant back \(mono ([0-9.]+)\): resync with a fresh controller", 20)
        back_s = float(m.group(1)) - t_restart
        assert plant2.wait_exit(20) == 0, plant2.text
        resync_flight_s = time.monotonic() - t_restart
        assert gw.p.poll() is None  # the same gateway served both plants
    assert "flight done: 500/500 steps" in plant2.text
    log2 = load_flight_log(tmp_path / "plant2.npz")
    assert log2.meta["complete"] and log2.meta["stopped_at_step"] == -1
    assert log2.link["received"] >= 495  # commanded again from the first steps after the restart
    print(f"plant SIGKILL: gateway detected it in {1e3 * detect_s:.1f} ms; restarted plant seen alive "
          f"{back_s:.2f} s after its launch (process start included); its 2 s flight done "
          f"{resync_flight_s:.2f} s after the launch")
    assert 0 <= detect_s < GENEROUS_S
    record("process_fault", fault="plant SIGKILL + restart", detector="gateway liveliness",
           detect_s=detect_s, failsafe="gateway stops commanding", resync_s=back_s,
           restarted_flight_s=resync_flight_s, received_after_restart=log2.link["received"])


def test_given_realtime_flight_when_gateway_sigkilled_and_restarted_then_plant_failsafe_then_resync(
        tmp_path, record):
    vehicle = "rob_gk"
    cfg = _cfg(tmp_path, vehicle, 12.0)
    with Procs(tmp_path) as procs, Monitor(cfg, vehicle) as mon:
        gw = procs.gateway(cfg)
        plant = procs.plant(cfg)
        plant.wait_for(r"gateway alive", 20)
        time.sleep(1.5)
        assert "FAILSAFE" not in plant.text
        t_kill, t_kill_wall = time.monotonic(), time.time()
        gw.p.send_signal(signal.SIGKILL)
        gw.p.wait(5)
        detect_s = logged_after(plant, FAILSAFE_RX + r": rotors -> cut", t_kill_wall, 10)
        liveliness_s = logged_after(plant, r"gateway liveliness lost", t_kill_wall, 10)
        t_restart = time.monotonic()
        gw2 = procs.gateway(cfg, "gateway2")
        t_resumed, m = seen_at(plant, r"commands resumed \(seq (\d+)\): leaving failsafe", 20)
        code = plant.wait_exit(20)
        gw2.stop()
    assert code == 0, plant.text
    log = load_flight_log(tmp_path / "plant.npz")
    # one failsafe for the kill; on a loaded shared machine a >0.1 s command gap after the resync can
    # trip the tight watchdog again, which is the watchdog doing its job
    assert log.meta["failsafe_events"] >= 1 and log.meta["complete"]
    assert int(m.group(1)) > 0  # the new gateway answered the plant's current step, no restart of the flight
    flagged = [t for t, st in mon.c.links if st.flags & 1]
    assert flagged, "link statistics never carried the failsafe flag"
    assert mon.c.commands_nonfinite == 0 and mon.c.states_nonfinite == 0
    resync_s = t_resumed - t_restart
    print(f"gateway SIGKILL: plant watchdog (0.1 s) failsafe after {1e3 * detect_s:.0f} ms, liveliness lost "
          f"after {1e3 * liveliness_s:.0f} ms, link flag after {1e3 * (flagged[0] - t_kill):.0f} ms; restarted "
          f"gateway commanding {resync_s:.2f} s after its launch (process start included)")
    assert 0 < detect_s < GENEROUS_S and 0 <= liveliness_s < GENEROUS_S
    record("process_fault", fault="gateway SIGKILL + restart", detector="plant watchdog 0.1 s",
           detect_s=detect_s, liveliness_s=liveliness_s, failsafe="rotors cut", failsafe_entered=True,
           failsafe_events=log.meta["failsafe_events"], resync_s=resync_s)


@pytest.mark.timeout(60)
def test_given_client_mode_flight_when_router_sigkilled_and_restarted_then_both_detect_and_resync(
        tmp_path, record):
    vehicle = "rob_rk"
    cfg = _cfg(tmp_path, vehicle, 14.0)
    with Procs(tmp_path) as procs:
        net = Routed(procs).start()
        router = net.router
        plant, gw = net.pair(cfg, timeout=20)
        assert "mode=client" in plant.text and "mode=client" in gw.text
        time.sleep(1.5)
        t_kill, t_kill_wall = time.monotonic(), time.time()
        router.p.send_signal(signal.SIGKILL)
        router.p.wait(5)
        m = gw.wait_for(r"plant liveliness lost \(mono ([0-9.]+)\)", 10)
        gw_detect_s = float(m.group(1)) - t_kill
        plant_detect_s = logged_after(plant, FAILSAFE_RX, t_kill_wall, 10)
        # a real outage, long enough for the cut vehicle to come down (< 0.8 s from the reference's 3 m top)
        time.sleep(1.5)
        t_restart = time.monotonic()
        router2 = net.restart_router("router2")  # gw_back_s below: from the gateway's own mono stamp
        m = gw.wait_for(r"plant back \(mono ([0-9.]+)\): resync", 20)
        gw_back_s = float(m.group(1)) - t_restart
        t_resumed, _ = seen_at(plant, r"commands resumed .*leaving failsafe", 20)
        code = plant.wait_exit(25)
        gw.stop()
        router2.stop()
    assert code == 0, plant.text
    log = load_flight_log(tmp_path / "plant.npz")
    assert log.meta["failsafe_events"] >= 1 and log.meta["complete"], log.meta
    # the vehicle came down and rested on the ground (plant/crash.py), and the flight went on to its end
    assert "ground at z = 0.000 m" in plant.text
    assert log.meta["stopped_at_step"] == -1 and "flight done: 3500/3500 steps" in plant.text, plant.text
    z = log.arrays["p_enu_m"][:, 2]
    rest = np.flatnonzero(z == 0.0)  # the ground clamp puts it exactly at the ground height
    assert rest.size >= 10, f"never rested on the ground: lowest z {z.min():.3f} m"
    assert z[-1] > 0.5, f"did not take off again after the resync: z {z[-1]:.3f} m at the end"
    assert np.all(np.isfinite(log.arrays["p_enu_m"]))
    resync_s = t_resumed - t_restart
    print(f"router SIGKILL: gateway saw the plant gone after {1e3 * gw_detect_s:.1f} ms, plant failsafe after "
          f"{1e3 * plant_detect_s:.0f} ms; restarted router: gateway saw the plant again after "
          f"{gw_back_s:.2f} s, plant commanded again after {resync_s:.2f} s (router start included)")
    assert 0 <= gw_detect_s < GENEROUS_S and 0 < plant_detect_s < GENEROUS_S
    record("process_fault", fault="router SIGKILL + restart (client mode)",
           detector="gateway liveliness + plant watchdog 0.1 s", detect_s=max(gw_detect_s, plant_detect_s),
           gateway_detect_s=gw_detect_s, plant_detect_s=plant_detect_s, failsafe="rotors cut",
           failsafe_entered=True, resync_s=resync_s, gateway_resync_s=gw_back_s)

