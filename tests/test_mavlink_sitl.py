"""Ground stations fly the real SITL: ``qdelay-sitl up`` starts plant and gateway as real processes
(Zenoh peers on free loopback ports, realtime, the ``sitl`` scenario: landed and disarmed at the origin,
the unknown-delay headline controller, split "outer"), and a client on real UDP flies the vehicle across the Zenoh link:

* a pymavlink client doing QGroundControl's connect sequence (AUTOPILOT_VERSION, PROTOCOL_VERSION,
  full parameter download, mission/fence/rally lists, SET_MODE) flies arm -> takeoff -> offboard circle
  -> land -> disarm under both identities;
* MAVSDK-Python (bundled mavsdk_server) connects, sees health OK, arms, takes off, flies offboard, lands.

Afterwards: ``up`` exits 0 on SIGTERM, no child is left, the .tlog lies beside the plant's ground truth
(``plant.npz``), pymavlink reads it, it holds both directions, and the ground truth agrees with what
the vehicle reported. Every wait is bounded; children are killed in ``finally``.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import re
import signal
import socket
import time
from pathlib import Path

import numpy as np
import pytest
import test_mavlink_udp as udp
from _async_helpers import first_matching
from _proc_helpers import PY, REPO, Procs, loopback_config

from gateway.mavlink.modes import Identity, Mode, custom_mode
from gateway.mavlink.transport import mavlink as M

pytestmark = pytest.mark.timeout(180)
SITL_SCENARIO = REPO / "qdelay_sitl" / "configs" / "scenarios" / "sitl.toml"
CLI = [PY, "-m", "qdelay_sitl.cli"]


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def _pids(text: str) -> dict[str, int]:
    return {m.group(1): int(m.group(2)) for m in re.finditer(r"started (\w+) \(pid (\d+)\)", text)}


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _sitl_config(tmp: Path, vehicle: str) -> Path:
    """The SITL config a GCS session runs with (configs/sitl/gcs.toml's settings) on free Zenoh ports."""
    return loopback_config(tmp, vehicle, {"sim": {"control_dt_s": 0.004}}, scenario=str(SITL_SCENARIO),
                           mode="realtime")


def _stop_up(procs: Procs, up) -> None:
    """SIGTERM ``up``: it exits 0 within a few seconds and leaves no child."""
    pids = _pids(up.text)
    assert set(pids) >= {"plant", "gateway"}, up.text
    up.signal(signal.SIGTERM)
    assert up.wait_exit(10) == 0, up.text
    assert all(_gone(pid) for pid in pids.values()), pids
    assert "did not stop" not in up.text


def _read_tlog(path: Path) -> list:
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path), dialect="common")
    out = []
    try:
        while (m := conn.recv_match()) is not None:
            if m.get_type() != "BAD_DATA":
                out.append(m)
    finally:
        conn.close()
    return out


def _check_logs(out: Path, gcs_sysid: int) -> dict:
    """.tlog beside plant.npz; both directions recorded; ground truth agrees with the telemetry."""
    tlogs, truth = sorted(out.glob("mavlink-*.tlog")), out / "plant.npz"
    assert len(tlogs) == 1 and truth.is_file(), sorted(p.name for p in out.iterdir())  # one session, one file
    tlog = tlogs[0]
    msgs = _read_tlog(tlog)
    from_gcs = [m for m in msgs if m.get_srcSystem() == gcs_sysid]
    from_vehicle = [m for m in msgs if m.get_srcSystem() == 1 and m.get_srcComponent() == 1]
    assert "COMMAND_LONG" in {m.get_type() for m in from_gcs}
    assert {"HEARTBEAT", "COMMAND_ACK", "LOCAL_POSITION_NED"} <= {m.get_type() for m in from_vehicle}
    stamps = [m._timestamp for m in msgs]
    assert stamps == sorted(stamps) and stamps[-1] - stamps[0] > 5.0
    d = np.load(truth)
    p_true = d["p_enu_m"]
    lp = [m for m in from_vehicle if m.get_type() == "LOCAL_POSITION_NED"]
    # the highest point the vehicle reported is the highest point the plant flew (NED z = -ENU z)
    assert max(-m.z for m in lp) == pytest.approx(float(p_true[:, 2].max()), abs=0.15)
    return {"tlog_messages": len(msgs), "from_gcs": len(from_gcs), "truth": p_true}


def _fly_over_processes(gcs: udp.Gcs, identity: Identity, info: dict) -> dict:
    """Arm -> takeoff -> offboard circle -> land -> disarm, observed through MAVLink only."""
    home_amsl = info["global"].alt / 1000.0
    hb = gcs.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1)
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED  # up: disarmed ...
    es = gcs.wait("EXTENDED_SYS_STATE")
    assert es.landed_state == M.MAV_LANDED_STATE_ON_GROUND  # ... and landed
    if identity == Identity.PX4:
        hold = custom_mode(identity, Mode.HOLD)
        gcs.send(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, hold))  # QGC: SET_MODE
        gcs.wait("HEARTBEAT", lambda m: m.custom_mode == hold)
        assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, -1, 0, 0, math.nan, math.nan, math.nan, home_amsl + 2.0) == 0
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        gcs.wait("HEARTBEAT", lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        gcs.wait("HEARTBEAT", lambda m: m.custom_mode == hold, timeout=15.0)  # takeoff done -> Hold
    else:
        guided = custom_mode(identity, Mode.GUIDED)
        gcs.send(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, guided))
        gcs.wait("HEARTBEAT", lambda m: m.custom_mode == guided)
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0) == M.MAV_RESULT_ACCEPTED
    rel = gcs.wait("GLOBAL_POSITION_INT", lambda m: m.relative_alt > 1700, timeout=15.0)
    assert rel.relative_alt < 2600
    gcs.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_IN_AIR, timeout=5.0)

    errors: list[float] = []
    if identity == Identity.PX4:
        assert gcs.command(M.MAV_CMD_DO_SET_MODE, 1, 6, 0) == M.MAV_RESULT_DENIED  # no stream yet
        udp.stream_offboard(gcs, 0.5, 2.0, [])
        assert gcs.command(M.MAV_CMD_DO_SET_MODE, 1, 6, 0) == M.MAV_RESULT_ACCEPTED
        offboard = custom_mode(identity, Mode.OFFBOARD)
    track: list = []
    modes: list[int] = []
    t_stream = time.monotonic()
    udp.stream_offboard(gcs, 12.6, 2.0, errors, track=track)  # one full circle of radius 1 m
    modes = [m.custom_mode for t, m in gcs.log if t >= t_stream and m.get_type() == "HEARTBEAT"]
    med = float(np.median(errors))
    print(f"{identity.value}: offboard tracking error median {med:.3f} m, max {max(errors):.3f} m "
          f"({len(errors)} samples)")
    assert errors and med < 0.4, (med, max(errors))
    track = np.array(track)
    assert np.ptp(track[:, 0]) > 1.7 and np.ptp(track[:, 1]) > 1.7
    if identity == Identity.PX4:
        assert modes and all(m == offboard for m in modes), modes
        hold = custom_mode(identity, Mode.HOLD)
        gcs.wait("HEARTBEAT", lambda m: m.custom_mode == hold, timeout=4.0)  # COM_OF_LOSS_T -> Hold
        assert gcs.command(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    else:
        guided = custom_mode(identity, Mode.GUIDED)
        assert modes and all(m == guided for m in modes), modes
        assert gcs.command(M.MAV_CMD_DO_SET_MODE, 1, 9) == M.MAV_RESULT_ACCEPTED  # LAND
    gcs.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_ON_GROUND, timeout=20.0)
    gcs.wait("HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, timeout=6.0)
    texts = [m.text for _, m in gcs.log if m.get_type() == "STATUSTEXT"]
    assert "Landing detected" in texts and "Disarmed after landing" in texts
    return {"median_error_m": med, "max_error_m": max(errors)}


@pytest.mark.parametrize("identity", [Identity.PX4, Identity.ARDUPILOT])
def test_given_sitl_up_when_qgc_style_client_flies_over_zenoh_then_it_lands_disarmed_with_tlog_beside_truth(
        tmp_path, identity):
    gcs = udp.Gcs(command_retries=3)  # over real processes: a GCS's retries (MAVSDK: 3)
    out = tmp_path / "out"
    with Procs(tmp_path) as procs:
        try:
            cfg = _sitl_config(tmp_path, f"gcs_{identity.value}")
            up = procs.start("up", [*CLI, "up", "--config", str(cfg), "--identity", identity.value,
                                    "--mavlink-link", f"udpout:127.0.0.1:{gcs.port}", "--out", str(out)])
            gcs.wait("HEARTBEAT", timeout=30.0)
            up.wait_for(r"\[gateway\] .*MAVLink " + identity.value, 5)
            info = udp.qgc_connect(gcs, identity)
            figures = _fly_over_processes(gcs, identity, info)
            acks = [m for _, m in gcs.log if m.get_type() == "COMMAND_ACK"]
            sent = {(m.command) for m in acks}
            assert {M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_NAV_TAKEOFF} <= sent
            time.sleep(1.0)  # disarmed on the ground stays there
            lp = gcs.wait("LOCAL_POSITION_NED")
            assert -lp.z == pytest.approx(0.0, abs=0.05)
            _stop_up(procs, up)
        finally:
            gcs.close()
    logs = _check_logs(out, gcs_sysid=255)
    assert logs["truth"][-1, 2] == pytest.approx(0.0, abs=0.05)  # the plant agrees: on the ground
    print(identity.value, figures, {k: v for k, v in logs.items() if k != "truth"})


async def _mavsdk_mission(drone, log: list) -> None:
    from mavsdk.offboard import PositionNedYaw

    await first_matching(drone.core.connection_state(), lambda s: s.is_connected, 30.0)
    health = await first_matching(
        drone.telemetry.health(),
        lambda h: h.is_global_position_ok and h.is_home_position_ok and h.is_armable and h.is_local_position_ok,
        20.0,
    )
    log.append(("health", health))
    await drone.action.set_takeoff_altitude(3.0)  # PARAM_SET MIS_TAKEOFF_ALT
    await drone.action.arm()
    await first_matching(drone.telemetry.armed(), lambda a: a, 5.0)
    await drone.action.takeoff()  # NAV_TAKEOFF with NaN altitude -> MIS_TAKEOFF_ALT
    await first_matching(drone.telemetry.position(), lambda p: p.relative_altitude_m > 2.6, 25.0)
    await first_matching(drone.telemetry.in_air(), lambda a: a, 5.0)
    await drone.offboard.set_position_ned(PositionNedYaw(0.0, 0.0, -3.0, 90.0))
    await drone.offboard.start()
    await first_matching(drone.telemetry.flight_mode(), lambda m: m.name == "OFFBOARD", 5.0)
    target_ned = (2.0, 1.0, -3.0)
    await drone.offboard.set_position_ned(PositionNedYaw(*target_ned, 90.0))
    await asyncio.sleep(8.0)
    errs = []

    async def sample():
        async for pv in drone.telemetry.position_velocity_ned():
            p = pv.position
            errs.append(math.dist((p.north_m, p.east_m, p.down_m), target_ned))

    with contextlib.suppress(asyncio.TimeoutError):
        await asyncio.wait_for(sample(), 3.0)
    log.append(("offboard_error_m median/max", float(np.median(errs)), max(errs)))
    assert errs and float(np.median(errs)) < 0.4, errs
    await drone.offboard.stop()
    await drone.action.land()
    await first_matching(drone.telemetry.landed_state(), lambda s: s.name == "ON_GROUND", 25.0)
    await first_matching(drone.telemetry.armed(), lambda a: not a, 10.0)


def test_given_sitl_up_when_mavsdk_flies_offboard_over_zenoh_then_it_lands_where_it_was_sent(tmp_path):
    from _mavsdk_helpers import fly_up_with_mavsdk  # it imports this module's _free_udp_port and _stop_up

    out = tmp_path / "out"
    with Procs(tmp_path) as procs:  # px4 by default (the sitl scenario)
        fly_up_with_mavsdk(procs, ["--config", str(_sitl_config(tmp_path, "gcs_mavsdk")), "--out", str(out)],
                           _mavsdk_mission, [], 100.0, "MAVSDK flight over the processes")
    truth = np.load(out / "plant.npz")["p_enu_m"]
    assert np.allclose(truth[-1], [1.0, 2.0, 0.0], atol=0.4), truth[-1]  # ENU (east, north, up)
    assert truth[:, 2].max() > 2.6


def test_given_lockstep_config_when_mavlink_is_asked_for_then_both_processes_refuse_to_start(tmp_path):
    """A ground station flies on the wall clock: MAVLink with lockstep is a config error that names the
    key, before any Zenoh session or MAVLink socket opens: each process refuses it (exit 2), and ``up``,
    which loads both processes' configs before starting them, refuses it itself (exit 2, no child)."""
    cfg = loopback_config(tmp_path, "gcs_bad", {}, scenario=str(SITL_SCENARIO), mode="lockstep")
    with Procs(tmp_path) as procs:
        up = procs.start("up", [*CLI, "up", "--config", str(cfg)])
        assert up.wait_exit(60) == 2, up.text
        gw = procs.start("gateway", [PY, "-m", "gateway.process", "--config", str(cfg)])
        assert gw.wait_exit(60) == 2, gw.text
    assert "gateway.mavlink" in up.text and "started" not in up.text
    assert "gateway.mavlink" in gw.text
    assert "opening zenoh session" not in up.text + gw.text
