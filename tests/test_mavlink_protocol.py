"""Protocol details over real UDP: parameters, bad input, signing, .tlog, stream rates, missions."""

from __future__ import annotations

import math
import socket
import struct
import time

import numpy as np
import pytest
import test_mavlink_udp as udp

from gateway.mavlink.config import ConfigError, config_from_dict, load_config
from gateway.mavlink.modes import Identity, Mode, custom_mode
from gateway.mavlink.transport import mavlink as M

pytestmark = pytest.mark.timeout(120)
Gcs = udp.Gcs
sim = udp.sim  # the fixture: vehicle + in-process plant/controller + a GCS socket
REPO = __import__("pathlib").Path(__file__).resolve().parents[1]


def _param(gcs: Gcs, name: str):
    gcs.send(M.MAVLink_param_request_read_message(1, 1, name.encode(), -1))
    return gcs.wait("PARAM_VALUE", lambda m: m.param_id == name)


def test_param_read_by_name_and_index_and_set_echoes(sim):
    vehicle, backend, gcs = sim()
    pv = _param(gcs, "MIS_TAKEOFF_ALT")
    assert pv.param_value == pytest.approx(2.5) and pv.param_type == M.MAV_PARAM_TYPE_REAL32
    gcs.send(M.MAVLink_param_request_read_message(1, 1, b"", pv.param_index))
    assert gcs.wait("PARAM_VALUE", lambda m: m.param_index == pv.param_index).param_id == "MIS_TAKEOFF_ALT"
    gcs.send(M.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", 4.0, M.MAV_PARAM_TYPE_REAL32))
    echo = gcs.wait("PARAM_VALUE", lambda m: m.param_id == "MIS_TAKEOFF_ALT")
    assert echo.param_value == pytest.approx(4.0) and vehicle.manager.settings.takeoff_alt_m == 4.0
    # INT32 parameter, PX4's bytewise encoding both ways
    wire = struct.unpack("<f", struct.pack("<i", 2))[0]
    gcs.send(M.MAVLink_param_set_message(1, 1, b"GF_ACTION", wire, M.MAV_PARAM_TYPE_INT32))
    echo = gcs.wait("PARAM_VALUE", lambda m: m.param_id == "GF_ACTION")
    assert struct.unpack("<i", struct.pack("<f", echo.param_value))[0] == 2
    assert vehicle.manager.settings.fence_action == 2


@pytest.mark.parametrize("bad", [math.nan, math.inf, -3.0, 1e6])
def test_bad_param_values_are_refused_with_statustext_and_current_value_echoed(sim, bad):
    vehicle, backend, gcs = sim()
    gcs.send(M.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", bad, M.MAV_PARAM_TYPE_REAL32))
    echo = gcs.wait("PARAM_VALUE", lambda m: m.param_id == "MIS_TAKEOFF_ALT")
    assert echo.param_value == pytest.approx(2.5) and vehicle.manager.settings.takeoff_alt_m == 2.5
    gcs.pump(0.2)
    assert any("MIS_TAKEOFF_ALT" in m.text for _, m in gcs.log if m.get_type() == "STATUSTEXT")


def test_controller_parameters_retune_the_live_controller(sim):
    vehicle, backend, gcs = sim()
    assert _param(gcs, "QD_P_ALPHA").param_value == pytest.approx(backend.ctrl.cfg.position.alpha)
    gcs.send(M.MAVLink_param_set_message(1, 1, b"QD_P_ALPHA", 3.5, M.MAV_PARAM_TYPE_REAL32))
    gcs.wait("PARAM_VALUE", lambda m: m.param_id == "QD_P_ALPHA" and m.param_value == pytest.approx(3.5))
    gcs.send(M.MAVLink_param_set_message(1, 1, b"QD_A_K1_Z", 2.0, M.MAV_PARAM_TYPE_REAL32))
    gcs.wait("PARAM_VALUE", lambda m: m.param_id == "QD_A_K1_Z" and m.param_value == pytest.approx(2.0))
    assert backend.ctrl.cfg.position.alpha == 3.5 and backend.ctrl.cfg.attitude.k1[2] == 2.0
    from qdelay_sitl.control.layout import CP_ALPHA_P

    assert backend.ctrl.row[CP_ALPHA_P] == 3.5  # the kernels' parameter row was rebuilt


def test_malformed_frames_are_counted_and_ignored_and_the_vehicle_keeps_answering(sim):
    vehicle, backend, gcs = sim()
    good = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0).pack(gcs.mav)
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    junk = [bytes(bad_crc), b"\x00\x01garbage", good[:7], bytes([0xFD, 200]) + bytes(20), b"\xfe\x05" + bytes(3)]
    for j in junk:
        gcs.send_raw(j)
    time.sleep(0.3)
    assert vehicle.malformed >= len(junk)
    assert gcs.command(M.MAV_CMD_REQUEST_MESSAGE, 148) == M.MAV_RESULT_ACCEPTED
    assert not vehicle.manager.armed


def test_nan_and_out_of_fence_setpoints_are_rejected_and_never_reach_the_controller(sim):
    vehicle, backend, gcs = sim()
    nan_sp = M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, math.nan, 0, -2, 0, 0, 0, 0, 0, 0, 0, 0
    )
    far = M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, 5000.0, 0, -2, 0, 0, 0, 0, 0, 0, 0, 0
    )
    bad_frame = M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, M.MAV_FRAME_GLOBAL, 0b110111111000, 1.0, 0, -2, 0, 0, 0, 0, 0, 0, 0, 0
    )
    for m in (nan_sp, far, bad_frame):
        gcs.send(m)
    texts = []
    end = time.monotonic() + 2.0
    while time.monotonic() < end and len(texts) < 3:
        texts += [m.text for m in gcs.pump(0.05) if m.get_type() == "STATUSTEXT"]
    assert any("not finite" in t for t in texts) and any("geofence" in t for t in texts)
    assert any("frame" in t for t in texts)
    assert vehicle.stats.setpoints_rejected == 3
    # and Offboard stays refused: no valid setpoint was ever accepted
    assert gcs.command(M.MAV_CMD_DO_SET_MODE, 1, 6, 0) == M.MAV_RESULT_DENIED


def test_set_message_interval_and_legacy_request_data_stream_change_rates(sim):
    vehicle, backend, gcs = sim()
    assert gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 20_000) == M.MAV_RESULT_ACCEPTED  # ATTITUDE 50 Hz
    assert gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 32, -1) == M.MAV_RESULT_ACCEPTED  # LOCAL_POSITION off
    gcs.pump(0.3)
    msgs = gcs.pump(2.0)
    n_att = sum(m.get_type() == "ATTITUDE" for m in msgs)
    n_lp = sum(m.get_type() == "LOCAL_POSITION_NED" for m in msgs)
    assert n_att >= 60 and n_lp == 0, (n_att, n_lp)  # 100 expected; loose bound for a loaded machine
    gcs.send(M.MAVLink_request_data_stream_message(1, 1, 6, 2, 1))  # POSITION group at 2 Hz
    gcs.pump(0.6)
    msgs = gcs.pump(2.0)
    n_lp = sum(m.get_type() == "LOCAL_POSITION_NED" for m in msgs)
    assert 2 <= n_lp <= 6, n_lp
    assert gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 99999, 1000) == M.MAV_RESULT_UNSUPPORTED


def test_unknown_commands_get_exactly_one_unsupported_ack_and_others_are_ignored(sim):
    vehicle, backend, gcs = sim()
    assert gcs.command(31010, 1) == M.MAV_RESULT_UNSUPPORTED
    gcs.send(M.MAVLink_command_long_message(1, 100, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    gcs.send(M.MAVLink_command_long_message(7, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    time.sleep(0.5)
    acks = [m for m in gcs.pump(0.2) if m.get_type() == "COMMAND_ACK"]
    assert acks == [] and not vehicle.manager.armed  # other component / other system: not ours
    for _ in range(3):  # a retried command gets one ack per copy
        gcs.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 242, 0, 0, 0, 0, 0, 0))
    gcs.pump(0.5)
    acks = [m for _, m in gcs.log if m.get_type() == "COMMAND_ACK" and m.command == M.MAV_CMD_REQUEST_MESSAGE]
    assert len(acks) == 3


def test_signing_required_drops_unsigned_and_wrong_key_and_accepts_the_right_key(sim):
    key = bytes(range(32))
    vehicle, backend, gcs = sim(key=key, required=True, gcs_key=key)
    assert gcs.command(M.MAV_CMD_REQUEST_MESSAGE, 148) == M.MAV_RESULT_ACCEPTED
    hb = gcs.wait("HEARTBEAT")
    assert hb._signed  # the vehicle signs what it sends
    plain = M.MAVLink(None, 255, 190)
    wrong = M.MAVLink(None, 255, 190)
    wrong.signing.secret_key = bytes(32)
    wrong.signing.sign_outgoing = True
    wrong.signing.timestamp = int((time.time() - 1420070400) * 1e5)
    arm = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    gcs.send_raw(arm.pack(plain))
    gcs.send_raw(arm.pack(wrong))
    time.sleep(0.5)
    assert vehicle.signature_rejected == 2 and not vehicle.manager.armed
    assert not [m for m in gcs.pump(0.2) if m.get_type() == "COMMAND_ACK" and m.command == 400]


def test_given_signing_required_when_unsigned_and_wrong_key_peers_talk_then_they_get_nothing_while_gcs_flies(
    sim,
):
    key = bytes(range(32))
    vehicle, backend, gcs = sim(key=key, required=True, gcs_key=key)
    gcs_heartbeat = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
    with pytest.raises(AssertionError):  # before it has signed anything the GCS hears only the heartbeat beacon
        gcs.wait("GLOBAL_POSITION_INT", timeout=1.0)
    gcs.send(gcs_heartbeat)
    home_amsl = gcs.wait("GLOBAL_POSITION_INT").alt / 1000.0
    intruders = []
    for secret in (None, bytes(32)):  # no signature; a signature with the wrong key
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        sock.setblocking(False)
        mav = M.MAVLink(None, 254, 190)
        if secret is not None:
            mav.signing.secret_key = secret
            mav.signing.sign_outgoing = True
            mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        intruders.append((sock, mav))
    asks = [
        M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3),
        M.MAVLink_param_request_list_message(1, 1),
        M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0),
        M.MAVLink_request_data_stream_message(1, 1, 0, 10, 1),
    ]
    try:
        for sock, mav in intruders:
            for m in asks:
                sock.sendto(m.pack(mav), gcs.peer)
        # the signed GCS arms and takes off meanwhile, and keeps getting its telemetry
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        takeoff = (M.MAV_CMD_NAV_TAKEOFF, -1, 0, 0, math.nan, math.nan, math.nan, home_amsl + 2.0)
        assert gcs.command(*takeoff, timeout=30.0) == 0  # first flight in this process: kernels load
        for _ in range(10):
            for sock, mav in intruders:
                sock.sendto(asks[0].pack(mav), gcs.peer)
            gcs.pump(0.2)
        assert backend.plant.x[2] > 0.5  # flying
        received = []
        for sock, _ in intruders:
            while True:
                try:
                    received.append(sock.recv(65535))
                except BlockingIOError:
                    break
        assert received == []
        assert vehicle.unauthenticated_peers == 2  # each address counted once, however often it tried
        assert vehicle.signature_rejected >= 2 * len(asks) + 20
    finally:
        for sock, _ in intruders:
            sock.close()


def test_tlog_records_every_message_in_and_out_readably(sim, tmp_path):
    from pymavlink import mavutil

    vehicle, backend, gcs = sim(tlog=str(tmp_path / "flight.tlog"))
    gcs.command(M.MAV_CMD_REQUEST_MESSAGE, 148)
    gcs.pump(1.0)
    vehicle.close()  # flushes
    path = vehicle.tlog.path
    assert path.parent == tmp_path and path.name.startswith("flight-") and path.suffix == ".tlog"
    log = mavutil.mavlink_connection(str(path))
    types = []
    while True:
        m = log.recv_match()
        if m is None:
            break
        types.append(m.get_type())
    assert "COMMAND_LONG" in types and "COMMAND_ACK" in types and "AUTOPILOT_VERSION" in types
    assert types.count("HEARTBEAT") >= 1 and vehicle.tlog.count == len(types)


def test_given_tlog_of_an_earlier_session_when_a_new_session_starts_then_it_records_into_a_fresh_file(
    tmp_path,
):
    from gateway.mavlink.transport import TlogWriter, session_tlog_path

    base = tmp_path / "out" / "mavlink.tlog"
    first = TlogWriter(base)
    first.write(b"\xfd" + bytes(11))
    first.close()
    second = TlogWriter(base)  # same second: the name takes a counter
    second.write(b"\xfd" + bytes(11))
    second.close()
    assert first.path != second.path and second.path.name.endswith("-2.tlog")
    assert first.path.stat().st_size == second.path.stat().st_size == 8 + 12  # nothing appended
    t = 1797400752.0  # 2026-12-16 05:59:12 UTC
    assert session_tlog_path(tmp_path / "x.tlog", t).name == "x-20261216-055912.tlog"


def test_mission_upload_download_and_flight_in_auto_mission(sim):
    vehicle, backend, gcs = sim()
    geo = vehicle.geo
    home = geo.global_from_enu([0, 0, 0])
    wp = geo.global_from_enu([3.0, 2.0, 0.0])
    items = [
        (M.MAV_CMD_NAV_TAKEOFF, 0, 0, 2.0),
        (M.MAV_CMD_NAV_WAYPOINT, int(wp[0] * 1e7), int(wp[1] * 1e7), 2.0),
        (M.MAV_CMD_NAV_LAND, 0, 0, 0.0),
    ]
    gcs.send(M.MAVLink_mission_count_message(1, 1, len(items), 0))
    for seq, (cmd, x, y, z) in enumerate(items):
        req = gcs.wait("MISSION_REQUEST_INT", lambda m, s=seq: m.seq == s)
        assert req.mission_type == 0
        gcs.send(
            M.MAVLink_mission_item_int_message(
                1, 1, seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, cmd, 0, 1, 0, 0, 0, math.nan, x, y, z, 0
            )
        )
    assert gcs.wait("MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
    gcs.send(M.MAVLink_mission_request_list_message(1, 1, 0))
    assert gcs.wait("MISSION_COUNT").count == 3
    gcs.send(M.MAVLink_mission_request_int_message(1, 1, 1, 0))
    back = gcs.wait("MISSION_ITEM_INT", lambda m: m.seq == 1)
    assert (back.x, back.y, back.command) == (items[1][1], items[1][2], items[1][0])
    mission = custom_mode(Identity.PX4, Mode.MISSION)
    gcs.send(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mission))
    gcs.wait("HEARTBEAT", lambda m: m.custom_mode == mission)
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    gcs.wait("MISSION_ITEM_REACHED", lambda m: m.seq == 1, timeout=25.0)
    gcs.wait("HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, timeout=25.0)
    assert np.allclose(backend.plant.x[0:2], [3.0, 2.0], atol=0.3), backend.plant.x[0:3]
    assert home[2] == pytest.approx(vehicle.cfg.home_alt_m)


def test_shipped_configs_load_and_bad_ones_name_the_key():
    for name in ("px4", "ardupilot"):
        cfg = load_config(REPO / "qdelay_sitl" / "configs" / "mavlink" / f"{name}.toml")
        assert cfg.identity == Identity(name) and cfg.links
    with pytest.raises(ConfigError, match="links"):
        config_from_dict({"links": ["serial:/dev/ttyS0"]})
    with pytest.raises(ConfigError, match="rates_hz.ATTITUDEX"):
        config_from_dict({"rates_hz": {"ATTITUDEX": 5}})
    with pytest.raises(ConfigError, match="signing.key_hex"):
        config_from_dict({"signing": {"key_hex": "abcd"}})
    with pytest.raises(ConfigError, match="typo"):
        config_from_dict({"typo": 1})
