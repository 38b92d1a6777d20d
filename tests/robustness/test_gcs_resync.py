"""A ground-station session survives what a long session meets (issue 10): a pymavlink GCS takes off, then
the Zenoh router, the plant or the gateway is SIGKILLed mid-hover and restarted. Each case, over the real
processes (plant and gateway as clients of ``qdelay-sitl router``, real UDP MAVLink):

* the fault is detected on both sides (the gateway loses the plant's liveliness, or the plant's command
  watchdog cuts the rotors) and the GCS is told (failsafe STATUSTEXT, or heartbeats stop);
* the vehicle comes down and rests on the ground (the plant keeps running and publishing: plant/crash.py);
* after the restart the pair resyncs and the same GCS, without restarting anything else, arms and takes
  off again to its takeoff height; the plant's ground truth shows the rest on the ground and the climb.

Times are printed, only checked against generous bounds (shared 2-core machine); every wait is bounded."""

from __future__ import annotations

import signal
import time

import numpy as np
import pytest
from _proc_helpers import Procs, Routed

from gateway.mavlink.transport import mavlink as M

from ._mav import LiveGcs, sitl_config, takeoff
from ._rob import load_flight_log

pytestmark = pytest.mark.timeout(120)

HEIGHT_M = 2.0


def _armed(m) -> bool:
    return bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)


def _vehicle_heartbeat(m) -> bool:
    return m.get_srcComponent() == 1


def _climb_to(gcs: LiveGcs, height_m: float, timeout_s: float = 20.0):
    """Take off (``_mav.takeoff``: Hold, NAV_TAKEOFF, arm, "Takeoff complete"), then wait until the
    reported height above home is within 0.2 m of ``height_m`` (the takeoff is declared complete before
    the shaped climb settles); returns that GLOBAL_POSITION_INT."""
    try:
        takeoff(gcs, height_m)
    except AssertionError as e:
        texts = [(round(t, 2), m.text) for t, m in gcs.messages("STATUSTEXT")]
        raise AssertionError(f"takeoff to {height_m} m failed: {e}; status texts {texts}") from None
    return gcs.wait("GLOBAL_POSITION_INT", lambda m: abs(m.relative_alt / 1000.0 - height_m) < 0.2, timeout_s)


def _z_at_rest(z: np.ndarray) -> np.ndarray:
    """Indices of logged samples resting on the ground (the ground clamp puts z exactly at 0)."""
    return np.flatnonzero(z == 0.0)


@pytest.mark.parametrize("fault", ["router", "plant", "gateway"])
def test_given_gcs_hover_when_process_sigkilled_and_restarted_then_vehicle_rests_and_gcs_flies_again(
        tmp_path, fault, record):
    gcs = LiveGcs()
    cfg = sitl_config(tmp_path, f"rob_gcs_{fault}", gcs.port)
    try:
        with Procs(tmp_path) as procs:
            net = Routed(procs).start()
            router = net.router
            plant, gw = net.pair(cfg)
            gcs.wait("HEARTBEAT", _vehicle_heartbeat, timeout=20.0)
            _climb_to(gcs, HEIGHT_M)
            time.sleep(1.0)  # hovering

            i_fault = len(gcs.log)
            t_kill = time.monotonic()
            victim = {"router": router, "plant": plant, "gateway": gw}[fault]
            victim.p.send_signal(signal.SIGKILL)
            victim.p.wait(5)
            if fault in ("router", "plant"):
                gw.wait_for(r"plant liveliness lost", 10)
                gcs.wait("STATUSTEXT", lambda m: m.text == "Failsafe: vehicle state lost", 10.0, since=i_fault)
            if fault in ("router", "gateway"):
                plant.wait_for(r"FAILSAFE: no command", 10)  # the watchdog cut the rotors: it comes down
            if fault == "gateway":
                plant.wait_for(r"gateway liveliness lost", 10)
            detect_s = time.monotonic() - t_kill
            time.sleep(1.5)  # a real outage: the cut vehicle falls 2 m in ~0.65 s and rests on the ground

            t_restart = time.monotonic()
            if fault == "gateway":  # the GCS's sign: the vehicle's heartbeats stopped
                assert not gcs.heartbeats(t_kill + 0.1, t_restart), "heartbeats from a killed gateway"
            if fault == "router":
                net.restart_router("router2")
            elif fault == "plant":
                plant = net.plant(cfg, "plant2")
            else:
                gw = net.gateway(cfg, "gateway2")
            if fault == "gateway":
                plant.wait_for(r"commands resumed .*leaving failsafe", 30)
            else:
                gw.wait_for(r"plant back \(mono [0-9.]+\): resync", 30)
            if fault == "router":
                plant.wait_for(r"commands resumed .*leaving failsafe", 30)
            resync_s = time.monotonic() - t_restart

            # the GCS sees the vehicle disarmed on the ground (landing detected after the resync, a fresh
            # gateway, or a fresh plant), then arms and takes off again with nothing else restarted
            i_back = len(gcs.log)
            gcs.wait("HEARTBEAT", lambda m: _vehicle_heartbeat(m) and not _armed(m), timeout=30.0, since=i_back)
            gp = gcs.wait("GLOBAL_POSITION_INT", timeout=5.0, since=i_back)
            assert abs(gp.relative_alt / 1000.0) < 0.3, f"not on the ground before re-arming: {gp}"
            t_rearm = time.monotonic()
            gp = _climb_to(gcs, HEIGHT_M)
            again_s = time.monotonic() - t_rearm
            time.sleep(0.5)
            plant.signal(signal.SIGTERM)
            code = plant.wait_exit(10)
            gw.signal(signal.SIGTERM)
            gw_code = gw.wait_exit(10)
    finally:
        gcs.close()
    assert code == 0 and gw_code == 0, (plant.text, gw.text)
    assert "Traceback" not in plant.text + gw.text

    # ground truth of the plant that flew through the fault (the restarted one for a plant kill)
    log = load_flight_log(tmp_path / "plant.npz")
    p = log.arrays["p_enu_m"]
    assert np.all(np.isfinite(p)) and log.meta["stopped_at_step"] == -1, log.meta
    z = p[:, 2]
    up = np.flatnonzero(z > HEIGHT_M - 0.3)
    assert up.size > 0, f"never at the takeoff height: highest z {z.max():.3f} m"
    if fault == "plant":  # the restarted plant starts on the ground: rest, then the climb of the re-arm
        rest = _z_at_rest(z[: up[0]])
    else:  # the same plant: it climbed, came down, rested on the ground, and climbed again
        assert log.meta["failsafe_events"] >= 1
        rest = up[0] + _z_at_rest(z[up[0]:])
        assert rest.size >= 50, f"rested only {rest.size} samples (10 ms each) after the first climb"
        assert z[rest[-1]:].max() > HEIGHT_M - 0.3, "no climb after the rest on the ground"
    assert rest.size > 0, f"never on the ground: lowest z {z.min():.3f} m"
    assert z[-1] > HEIGHT_M - 0.5, f"z {z[-1]:.3f} m at the end"
    print(f"GCS {fault} SIGKILL: detected in {detect_s:.2f} s (polled), resync {resync_s:.2f} s after the "
          f"restart, re-armed, within 0.2 m of {HEIGHT_M} m {again_s:.2f} s later; rested {rest.size} samples")
    record("process_fault", fault=f"{fault} SIGKILL + restart (GCS session, client mode)",
           detector="gateway liveliness / plant watchdog", detect_s=detect_s, failsafe="rotors cut",
           resync_s=resync_s, rearm_takeoff_s=again_s)
