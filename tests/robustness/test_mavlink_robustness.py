"""MAVLink robustness against a live gateway process (real plant and gateway over Zenoh in real time, the
``sitl`` scenario, PX4 identity, real UDP on loopback):

* fuzz while flying: random bytes, truncated and bad-CRC MAVLink 2 frames, unknown message ids, frames for
  another system or component, NaN / +-Inf / +-1e38 in every float field of SET_POSITION_TARGET_LOCAL_NED,
  SET_POSITION_TARGET_GLOBAL_INT, COMMAND_LONG, COMMAND_INT and PARAM_SET, then a ~10k msg/s flood: the
  gateway stays up, heartbeats keep coming at ~1 Hz, no NaN/Inf command reaches the plant (checked on the
  Zenoh wire by a passive peer), RSS stays bounded, parameters and home are unchanged, and the gateway's
  own totals count what was sent;
* GCS loss in Offboard -> Hold after COM_OF_LOSS_T (0.5 s, set by PARAM_SET); geofence breach -> RTL;
* signing required: unsigned and wrong-key traffic all rejected and counted, a signed pymavlink GCS flies;
* SIGTERM mid-flight: .tlog and ground truth flushed, tlog messages = received + sent as the gateway counts.

Each test owns its processes and sockets and stops them in ``finally``; every wait is bounded.
"""

from __future__ import annotations

import math
import random
import re
import struct
import time

import numpy as np
import pytest

from gateway.mavlink.transport import mavlink as M

from ._mav import (
    HOLD,
    OFFBOARD,
    RTL,
    LiveGcs,
    Streamer,
    enter_offboard,
    land,
    live_vehicle,
    local_setpoint,
    mavlink_totals,
    max_gap,
    rss_kb,
    stop_pair,
    takeoff,
)
from ._rob import load_flight_log

# A hang guard, not a speed limit: the fuzz-and-flood test takes 20-29 s at load 1-15 on the 2-core machine; at
# load 15-19 (three realtime loops, a helper's benchmarks) its flood alone outlasted the old 60 s guard.
pytestmark = pytest.mark.timeout(180)
BAD = (math.nan, math.inf, -math.inf, 1e38, -1e38)
HOVER = (0.0, 0.0, 2.0)  # ENU [m]
FLOOD_N = 30_000
FLOOD_RATE = 10_000.0  # msg/s
RSS_BOUND_KB = 50 * 1024


def _with(cls, base: dict, field: str, value: float):
    kw = dict(base, **{field: value})
    return cls(*(kw[f] for f in cls.fieldnames))


def _float_fields(cls) -> list[str]:
    return [f for f, t in zip(cls.fieldnames, cls.fieldtypes, strict=True) if t == "float"]


def _unknown_frame(msgid: int, payload: bytes, seq: int) -> bytes:
    """A MAVLink 2 frame with a message id the dialect does not know (CRC over the header and payload)."""
    from pymavlink.generator.mavcrc import x25crc

    hdr = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq & 0xFF, 255, 190, msgid & 0xFFFF, msgid >> 16)
    crc = x25crc(hdr[1:] + payload)
    crc.accumulate(bytes([0]))
    return hdr + payload + struct.pack("<H", crc.crc)


def _fuzz_frames(gcs: LiveGcs, rng: random.Random, home: tuple[int, int, float], home_amsl: float,
                 params: dict[str, float]) -> tuple[dict[str, list[bytes]], int]:
    """Every fuzz case as packed datagrams, by category; and the number of commands among them addressed
    to the vehicle (each must get exactly one COMMAND_ACK)."""
    lat_i, lon_i, _ = home
    valid = [gcs.pack(local_setpoint(HOVER)), gcs.pack(M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)),
             gcs.pack(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 242, 0, 0, 0, 0, 0, 0)),
             gcs.pack(M.MAVLink_param_request_read_message(1, 1, b"COM_OF_LOSS_T", -1))]
    out: dict[str, list[bytes]] = {}
    out["random_bytes"] = [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))) for _ in range(300)]
    out["random_after_magic"] = [b"\xfd" + bytes(rng.randrange(256) for _ in range(rng.randrange(1, 80)))
                                 for _ in range(200)]
    out["truncated"] = [f[: rng.randrange(1, len(f))] for f in (rng.choice(valid) for _ in range(300))]
    bad_crc = []
    for _ in range(300):
        f = bytearray(rng.choice(valid))
        f[-1 - rng.randrange(2)] ^= 1 + rng.randrange(255)
        bad_crc.append(bytes(f))
    out["bad_crc"] = bad_crc
    out["unknown_id"] = [_unknown_frame(rng.choice((999, 4242, 60000, 0xFFFFFF)),
                                        bytes(rng.randrange(256) for _ in range(rng.randrange(1, 40))), i)
                         for i in range(200)]
    wrong = []
    for ts, tc in ((42, 1), (1, 99), (0, 99), (200, 0)):
        wrong += [gcs.pack(M.MAVLink_command_long_message(ts, tc, M.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)),
                  gcs.pack(M.MAVLink_command_long_message(ts, tc, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 0, 0, 0, 0,
                                                          0, 0, 0)),
                  gcs.pack(M.MAVLink_command_long_message(ts, tc, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0,
                                                          0, 0, 0, 0)),
                  gcs.pack(M.MAVLink_command_int_message(ts, tc, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                                         M.MAV_CMD_DO_REPOSITION, 0, 0, -1, 1, 0, math.nan,
                                                         lat_i + 500, lon_i + 500, 2.0)),
                  gcs.pack(M.MAVLink_param_set_message(ts, tc, b"COM_OF_LOSS_T", 7.0, M.MAV_PARAM_TYPE_REAL32)),
                  gcs.pack(local_setpoint((5.0, 5.0, 4.0), target=(ts, tc)))]
    out["wrong_target"] = wrong * 10
    # NaN / Inf / extreme values, one float field at a time, in otherwise valid messages
    sp_local = M.MAVLink_set_position_target_local_ned_message
    floats = []
    for mask in (0, 2552):  # every field used; MAVSDK's position + yaw mask (others ignored)
        base = dict(time_boot_ms=0, target_system=1, target_component=1, coordinate_frame=M.MAV_FRAME_LOCAL_NED,
                    type_mask=mask, x=HOVER[1], y=HOVER[0], z=-HOVER[2], vx=0.0, vy=0.0, vz=0.0, afx=0.0,
                    afy=0.0, afz=0.0, yaw=math.pi / 2, yaw_rate=0.0)
        floats += [gcs.pack(_with(sp_local, base, f, v)) for f in _float_fields(sp_local) for v in BAD]
    sp_global = M.MAVLink_set_position_target_global_int_message
    for mask in (0, 2552):
        base = dict(time_boot_ms=0, target_system=1, target_component=1,
                    coordinate_frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, type_mask=mask, lat_int=lat_i,
                    lon_int=lon_i, alt=HOVER[2], vx=0.0, vy=0.0, vz=0.0, afx=0.0, afy=0.0, afz=0.0,
                    yaw=math.pi / 2, yaw_rate=0.0)
        floats += [gcs.pack(_with(sp_global, base, f, v)) for f in _float_fields(sp_global) for v in BAD]
    cl = M.MAVLink_command_long_message
    commands = 0
    lat, lon, alt = home[0] / 1e7, home[1] / 1e7, home[2]
    for cmd, p in ((M.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0, 0, 0, 0, 0, 0)),
                   (M.MAV_CMD_DO_SET_MODE, (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0, 0, 0, 0, 0)),
                   (M.MAV_CMD_DO_CHANGE_SPEED, (1, -1, -1, 0, 0, 0, 0)),
                   (M.MAV_CMD_DO_SET_HOME, (0, 0, 0, 0, lat, lon, alt)),
                   (M.MAV_CMD_DO_REPOSITION, (-1, 1, 0, math.nan, lat, lon, home_amsl + HOVER[2])),
                   (M.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, math.nan, math.nan, math.nan, home_amsl + HOVER[2])),
                   (M.MAV_CMD_SET_MESSAGE_INTERVAL, (M.MAVLINK_MSG_ID_ATTITUDE, 100000, 0, 0, 0, 0, 0)),
                   (M.MAV_CMD_REQUEST_MESSAGE, (M.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0))):
        base = dict(target_system=1, target_component=1, command=cmd, confirmation=0,
                    **{f"param{i + 1}": float(v) for i, v in enumerate(p)})
        floats += [gcs.pack(_with(cl, base, f, v)) for f in _float_fields(cl) for v in BAD]
        commands += len(_float_fields(cl)) * len(BAD)
    ci = M.MAVLink_command_int_message
    for cmd, frame, p, xyz in ((M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, (-1, 1, 0, math.nan),
                                (lat_i, lon_i, HOVER[2])),
                               (M.MAV_CMD_DO_SET_HOME, M.MAV_FRAME_GLOBAL_INT, (0, 0, 0, 0), (lat_i, lon_i, alt)),
                               (M.MAV_CMD_NAV_TAKEOFF, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                (0, 0, 0, math.nan), (0, 0, HOVER[2])),
                               (M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_FRAME_GLOBAL_INT, (1, 0, 0, 0), (0, 0, 0.0))):
        base = dict(target_system=1, target_component=1, frame=frame, command=cmd, current=0, autocontinue=0,
                    param1=float(p[0]), param2=float(p[1]), param3=float(p[2]), param4=float(p[3]),
                    x=xyz[0], y=xyz[1], z=float(xyz[2]))
        floats += [gcs.pack(_with(ci, base, f, v)) for f in _float_fields(ci) for v in BAD]
        commands += len(_float_fields(ci)) * len(BAD)
    for name in params:
        for ptype in (M.MAV_PARAM_TYPE_REAL32, M.MAV_PARAM_TYPE_INT32):
            floats += [gcs.pack(M.MAVLink_param_set_message(1, 1, name.encode(), v, ptype)) for v in BAD]
    out["nonfinite_extreme_fields"] = floats
    return out, commands


def test_given_flying_vehicle_when_mavlink_fuzzed_and_flooded_then_gateway_survives_counts_and_motors_stay_finite(
        tmp_path, record):
    rng = random.Random(20240605)
    gcs = LiveGcs()
    streamer = None
    try:
        with live_vehicle(tmp_path, "rob_mav_fuzz", gcs) as (_procs, gw, plant, mon):
            params0 = gcs.params()
            hp = gcs.wait("HOME_POSITION", timeout=5.0)
            home = (hp.latitude, hp.longitude, hp.altitude / 1000.0)
            home_amsl = takeoff(gcs, HOVER[2])
            streamer = Streamer(gcs, HOVER)
            enter_offboard(gcs, streamer)
            cases, n_commands = _fuzz_frames(gcs, rng, home, home_amsl, params0)
            t_fuzz = time.monotonic()
            i_fuzz = len(gcs.log)
            for frames in cases.values():
                for k, f in enumerate(frames):
                    gcs.send_raw(f)
                    if k % 10 == 9:
                        time.sleep(0.004)  # < 2.5k frames/s: each case is read (the flood comes later)
            time.sleep(1.5)  # the last acks and echoes
            t_fuzz_end = time.monotonic()
            acks = gcs.messages("COMMAND_ACK", i_fuzz)
            wrong_acks = [m for _, m in acks if m.command in (M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_RETURN_TO_LAUNCH)]
            assert not wrong_acks  # nothing addressed to another system / component was acted on
            fuzzed_acks = len(acks)
            texts = sorted({m.text for _, m in gcs.messages("STATUSTEXT", i_fuzz)} - {""})
            print("STATUSTEXT during the fuzz (parameter refusals left out):",
                  [t for t in texts if not re.match(r"[A-Z0-9_]+: ", t)])
            # bad input changed nothing a user set: parameters and home as before
            assert gcs.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0) == \
                M.MAV_RESULT_ACCEPTED  # back to Offboard (valid fuzz baselines may switch mode: REPOSITION)
            params1 = gcs.params()
            changed = {k: (params0[k], params1.get(k)) for k in params0 if params1.get(k) != params0[k]}
            assert not changed, changed
            assert gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION) == M.MAV_RESULT_ACCEPTED
            hp1 = gcs.wait("HOME_POSITION", timeout=3.0)
            assert (hp1.latitude, hp1.longitude, hp1.altitude) == (hp.latitude, hp.longitude, hp.altitude)

            # the flood: valid setpoints (the hover target), GCS heartbeats and bad-CRC frames, ~10k msg/s
            flood = []
            for k in range(FLOOD_N):
                r = k % 4
                if r < 2:
                    flood.append(gcs.pack(local_setpoint(HOVER)))
                elif r == 2:
                    flood.append(gcs.pack(M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)))
                else:
                    f = bytearray(gcs.pack(M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)))
                    f[-1] ^= 0x55
                    flood.append(bytes(f))
            rss0 = rss_kb(gw.p.pid)
            t_flood = time.monotonic()
            for k, f in enumerate(flood):
                gcs.send_raw(f)
                if k % 50 == 49:
                    lag = t_flood + (k + 1) / FLOOD_RATE - time.monotonic()
                    if lag > 0:
                        time.sleep(lag)
            t_flood_end = time.monotonic()
            rss_peak = rss_kb(gw.p.pid)
            time.sleep(3.0)
            t_after = time.monotonic()
            rss1 = rss_kb(gw.p.pid)
            assert gw.p.poll() is None and plant.p.poll() is None, gw.text[-3000:]
            hb_all = gcs.heartbeats(t_fuzz, t_after)
            gap = max_gap(hb_all, t_fuzz, t_after)
            hb_flood = gcs.heartbeats(t_flood, t_flood_end)
            hb_after = gcs.heartbeats(t_flood_end, t_after)
            lp = gcs.wait("LOCAL_POSITION_NED", timeout=2.0)
            hb = gcs.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1, timeout=2.0)
            streamer.stop()
            commands_seen, nonfinite = mon.c.commands, mon.c.commands_nonfinite
            codes = stop_pair(gw, plant)
        totals = mavlink_totals(gw.text)
    finally:
        if streamer is not None:
            streamer.stop()
        gcs.close()
    n = {k: len(v) for k, v in cases.items()}
    fuzzed = sum(n.values())
    flood_s = t_flood_end - t_flood
    print(f"fuzz: {n} = {fuzzed} frames in {t_fuzz_end - t_fuzz:.1f} s, {fuzzed_acks} acks for {n_commands} "
          f"commands; flood {FLOOD_N} msgs in {flood_s:.2f} s ({FLOOD_N / flood_s:.0f}/s); heartbeats "
          f"{len(hb_flood)} during / {len(hb_after)} in 3 s after, largest gap {gap:.2f} s; RSS {rss0} -> "
          f"{rss_peak} -> {rss1} kB; commands on the wire {commands_seen}, non-finite {nonfinite}; gateway "
          f"totals {totals}; exit codes {codes}; mode {hb.custom_mode}, z {-lp.z:.2f} m")
    assert codes == (0, 0)
    assert commands_seen > 1000 and nonfinite == 0  # the plant was commanded all along, never NaN/Inf
    assert gap < 2.5 and len(hb_flood) >= int(flood_s) - 1 and len(hb_after) >= 2  # ~1 Hz throughout
    assert rss1 - rss0 < RSS_BOUND_KB and rss_peak - rss0 < RSS_BOUND_KB
    assert fuzzed_acks == n_commands  # exactly one ack per command addressed to us, none for the others
    assert hb.custom_mode == OFFBOARD and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert abs(-lp.z - HOVER[2]) < 0.5 and math.hypot(lp.x, lp.y) < 0.5  # still holding the hover point
    # the gateway counted what it was sent: every bad-CRC and truncated frame, every unknown id (random
    # bytes after a 0xFD can also read as a frame of an unknown id: no CRC extra to check it against)
    assert n["unknown_id"] <= totals["unknown_ids"] <= n["unknown_id"] + n["random_after_magic"] + n["random_bytes"]
    lower = n["random_bytes"] + n["random_after_magic"] + n["truncated"] + n["bad_crc"]
    assert totals["malformed"] >= lower
    assert totals["malformed"] <= lower + sum(len(f) for f in cases["random_bytes"] + cases["random_after_magic"]) \
        + FLOOD_N // 4
    assert totals["received"] > n["wrong_target"] + n["nonfinite_extreme_fields"]
    record("mavlink_fuzz", frames_fuzzed=fuzzed, by_category=n, flood_sent=FLOOD_N, flood_s=flood_s,
           crashes=int(codes != (0, 0)), nonfinite_commands=nonfinite, commands_checked=commands_seen,
           acks=fuzzed_acks, heartbeat_max_gap_s=gap, heartbeats_during_flood=len(hb_flood),
           rss_kb=[rss0, rss_peak, rss1], gateway=totals)


def test_given_offboard_flight_when_gcs_goes_silent_then_hold_after_com_of_loss_t_and_fence_breach_rtl(
        tmp_path, record):
    gcs = LiveGcs()
    streamer = None
    try:
        with live_vehicle(tmp_path, "rob_mav_failsafe", gcs) as (_procs, gw, plant, mon):
            assert gcs.set_param("COM_OF_LOSS_T", 0.5) == pytest.approx(0.5)
            assert gcs.set_param("RTL_RETURN_ALT", 2.0) == pytest.approx(2.0)  # return at flight height
            takeoff(gcs, HOVER[2])
            streamer = Streamer(gcs, HOVER)
            enter_offboard(gcs, streamer)
            time.sleep(1.0)
            i = len(gcs.log)
            t_last = streamer.stop()  # the GCS goes silent
            gcs.wait("STATUSTEXT", lambda m: m.text == "Offboard lost: holding", timeout=3.0, since=i)
            t_lost = next(t for t, m in gcs.log[i:] if m.get_type() == "STATUSTEXT"
                          and m.text == "Offboard lost: holding")
            gcs.wait("HEARTBEAT", lambda m: m.custom_mode == HOLD, timeout=3.0, since=i)
            loss_s = t_lost - t_last

            # geofence: 3 m radius, RTL. A setpoint beyond it is refused; a vehicle beyond it returns
            assert gcs.set_param("GF_MAX_HOR_DIST", 3.0) == pytest.approx(3.0)
            assert struct.unpack("<i", struct.pack("<f", gcs.set_param(
                "GF_ACTION", struct.unpack("<f", struct.pack("<i", 3))[0], M.MAV_PARAM_TYPE_INT32)))[0] == 3
            streamer = Streamer(gcs, (6.0, 0.0, HOVER[2]))
            i = len(gcs.log)
            streamer.start()
            gcs.wait("STATUSTEXT", lambda m: m.text == "Setpoint rejected: outside geofence", 3.0, since=i)
            streamer.target = list(HOVER)
            enter_offboard(gcs, streamer)
            streamer.target = [2.5, 0.0, HOVER[2]]
            gcs.wait("LOCAL_POSITION_NED", lambda m: m.y > 2.3, timeout=10.0)  # NED y = east
            i = len(gcs.log)
            t_shrink = time.monotonic()
            assert gcs.set_param("GF_MAX_HOR_DIST", 1.5) == pytest.approx(1.5)  # now 1 m outside
            gcs.wait("STATUSTEXT", lambda m: m.text == "Geofence breached", timeout=3.0, since=i)
            t_breach = next(t for t, m in gcs.log[i:] if m.get_type() == "STATUSTEXT"
                            and m.text == "Geofence breached")
            gcs.wait("HEARTBEAT", lambda m: m.custom_mode == RTL, timeout=3.0, since=i)
            streamer.stop()
            gcs.wait("LOCAL_POSITION_NED", lambda m: math.hypot(m.x, m.y) < 0.3, timeout=15.0, since=i)
            gcs.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_ON_GROUND,
                     timeout=15.0, since=i)
            gcs.wait("HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, timeout=8.0)
            t_home = time.monotonic()
            nonfinite = mon.c.commands_nonfinite
            codes = stop_pair(gw, plant)
    finally:
        if streamer is not None:
            streamer.stop()
        gcs.close()
    print(f"offboard loss -> Hold {1e3 * loss_s:.0f} ms after the last setpoint (COM_OF_LOSS_T 0.5 s); fence "
          f"breach detected {1e3 * (t_breach - t_shrink):.0f} ms after the fence shrank, RTL, landed and "
          f"disarmed at home {t_home - t_breach:.1f} s later; exit codes {codes}")
    assert 0.45 <= loss_s < 1.0  # the 0.5 s set by PARAM_SET, not the 1.0 s default
    assert codes == (0, 0) and nonfinite == 0
    record("mavlink_failsafe", offboard_loss_s=loss_s, com_of_loss_t_s=0.5, fence_detect_s=t_breach - t_shrink,
           fence_action="RTL", rtl_to_disarmed_s=t_home - t_breach, nonfinite_commands=nonfinite)


def _signing_config(tmp_path, key: bytes):
    from _proc_helpers import REPO

    text = (REPO / "qdelay_sitl" / "configs" / "mavlink" / "px4.toml").read_text()
    new = text.replace('key_hex = ""', f'key_hex = "{key.hex()}"').replace("required = false", "required = true")
    assert new != text and key.hex() in new and "required = true" in new
    path = tmp_path / "mavlink_signed.toml"
    path.write_text(new)
    return path


class _MavutilGcs:
    """A pymavlink ``mavutil`` UDP connection (a real client's API) behind LiveGcs's wait / command."""

    def __init__(self, conn) -> None:
        self.conn = conn

    def wait(self, type_, cond=lambda m: True, timeout=5.0, since=None):
        end = time.monotonic() + timeout
        while (left := end - time.monotonic()) > 0:
            m = self.conn.recv_match(type=type_, blocking=True, timeout=min(left, 0.2))
            if m is not None and cond(m):
                return m
        raise AssertionError(f"no {type_} matching within {timeout} s")

    def send(self, msg) -> None:
        self.conn.mav.send(msg)

    def command(self, cmd, *params, timeout=1.0):
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(1, 1, cmd, 0, *p)
        return self.wait("COMMAND_ACK", lambda m: m.command == cmd, timeout).result


def test_given_signing_required_when_unsigned_and_wrong_key_traffic_then_all_rejected_and_signed_gcs_flies(
        tmp_path, record):
    from pymavlink import mavutil

    key = bytes(range(32))
    cfg = _signing_config(tmp_path, key)
    port = LiveGcs()  # just a free port for the signed client; closed at once
    gcs_port = port.port
    port.close()
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}", source_system=255, source_component=190,
                                      dialect="ardupilotmega")
    conn.setup_signing(key, sign_outgoing=True, link_id=1)
    signed = _MavutilGcs(conn)
    unsigned, wrong = LiveGcs(sysid=250), LiveGcs(sysid=251, key=bytes(31) + b"\x01", link_id=2)
    n_each = 150

    class _Port:  # live_vehicle needs the GCS port and a first heartbeat
        def __init__(self):
            self.port = gcs_port

        def wait(self, *a, **k):
            return signed.wait(*a, **k)

    try:
        with live_vehicle(tmp_path, "rob_mav_signing", _Port(), mavlink_config=cfg) as (_procs, gw, plant, mon):
            hb = signed.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1, timeout=5.0)
            assert hb.get_signed() and conn.mav.signing.goodsig_count > 0  # the vehicle signs with our key
            (vehicle_addr,) = conn.clients  # where the vehicle sends from (udpin learns it)
            for g in (unsigned, wrong):
                g.peer = vehicle_addr
            attack = lambda g: [  # noqa: E731 - what an intruder would send: arm, retune, command setpoints
                M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 21196, 0, 0, 0, 0, 0),
                M.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 9.0, M.MAV_PARAM_TYPE_REAL32),
                M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0),
                local_setpoint((3.0, 0.0, 2.0)),
                M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, OFFBOARD),
            ]
            for k in range(n_each):
                for g in (unsigned, wrong):
                    msgs = attack(g)
                    g.send(msgs[k % len(msgs)])
                time.sleep(0.002)
            time.sleep(1.0)
            replies = {g.mav.srcSystem: [m.get_type() for _, m in g.log
                                         if m.get_type() in ("COMMAND_ACK", "AUTOPILOT_VERSION")]
                       for g in (unsigned, wrong)}
            echoes = [m for g in (unsigned, wrong) for _, m in g.messages("PARAM_VALUE")
                      if m.param_id == "COM_OF_LOSS_T"]
            hb = signed.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1, timeout=3.0)
            assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED  # the forced arm did nothing
            conn.mav.param_request_read_send(1, 1, b"COM_OF_LOSS_T", -1)
            pv = signed.wait("PARAM_VALUE", lambda m: m.param_id == "COM_OF_LOSS_T", timeout=2.0)
            assert not echoes and not any(replies.values()), (echoes, replies)
            assert pv.param_value == pytest.approx(1.0)  # unchanged

            # the signed GCS flies: arm, take off, land
            gp = signed.wait("GLOBAL_POSITION_INT", timeout=3.0)
            signed.send(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, HOLD))
            signed.wait("HEARTBEAT", lambda m: m.custom_mode == HOLD, timeout=4.0)
            assert signed.command(M.MAV_CMD_NAV_TAKEOFF, -1, 0, 0, math.nan, math.nan, math.nan,
                                  gp.alt / 1000.0 + 2.0) == M.MAV_RESULT_ACCEPTED
            assert signed.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
            signed.wait("STATUSTEXT", lambda m: m.text == "Takeoff complete", timeout=20.0)
            # "Takeoff complete" comes within NAV_ACC_RAD (0.5 m) of the target, as PX4's; the vehicle
            # (m_hat = 1 kg nominal against 1.2 kg, its mass estimate converging) is then still climbing
            top = signed.wait("GLOBAL_POSITION_INT", lambda m: m.relative_alt > 1700, timeout=5.0)
            land(signed)
            # through the whole flight the intruders got nothing at all: no telemetry, no values, no acks
            intruders_received = len(unsigned.log) + len(wrong.log)
            nonfinite = mon.c.commands_nonfinite
            codes = stop_pair(gw, plant)
        totals = mavlink_totals(gw.text)
    finally:
        conn.close()
        unsigned.close()
        wrong.close()
    sent = unsigned.sent + wrong.sent
    print(f"signing: {unsigned.sent} unsigned + {wrong.sent} wrong-key messages, gateway rejected "
          f"{totals['signature_rejected']}, intruders received {intruders_received}; "
          f"signed GCS flew to {top.relative_alt / 1000:.2f} m and landed; "
          f"totals {totals}; exit codes {codes}")
    assert totals["signature_rejected"] == sent  # 100 % rejected, each counted once
    assert intruders_received == 0
    assert top.relative_alt > 1700 and codes == (0, 0) and nonfinite == 0
    truth = load_flight_log(tmp_path / "plant.npz").arrays["p_enu_m"]
    assert truth[:, 2].max() > 1.7 and abs(truth[-1, 2]) < 0.05  # the plant flew and is back on the ground
    record("mavlink_signing", unsigned_sent=unsigned.sent, wrong_key_sent=wrong.sent,
           rejected=totals["signature_rejected"], intruders_received=intruders_received,
           signed_flight_alt_m=top.relative_alt / 1000.0,
           nonfinite_commands=nonfinite)


def _tlog_records(path) -> tuple[int, float]:
    """(number of records, last timestamp [s, UNIX]) of a .tlog read by its own framing: 8-byte big-endian
    microseconds, then one MAVLink 2 packet (10-byte header + payload + CRC + 13-byte signature if signed)."""
    data = path.read_bytes()
    i = n = 0
    last = math.nan
    while i < len(data):
        (us,) = struct.unpack_from(">Q", data, i)
        assert data[i + 8] == 0xFD, f"record {n} at byte {i} is not MAVLink 2"
        length, incompat = data[i + 9], data[i + 10]
        i += 8 + 10 + length + 2 + (13 if incompat & 1 else 0)
        n += 1
        last = us / 1e6
    assert i == len(data), "the last record is cut"
    return n, last


def test_given_flight_when_gateway_and_plant_sigtermed_then_tlog_and_truth_flushed_and_tlog_matches_counts(
        tmp_path, record):
    from pymavlink import mavutil

    gcs = LiveGcs()
    try:
        with live_vehicle(tmp_path, "rob_mav_term", gcs) as (_procs, gw, plant, mon):
            gcs.params()
            takeoff(gcs, HOVER[2])
            gcs.wait("LOCAL_POSITION_NED", lambda m: -m.z > 1.7, timeout=5.0)
            t_term = time.time()
            t0 = time.monotonic()
            codes = stop_pair(gw, plant)
            exit_s = time.monotonic() - t0
        totals = mavlink_totals(gw.text)
    finally:
        gcs.close()
    (tlog,) = tmp_path.glob("mavlink-*.tlog")  # the session's own file
    n_framed, last = _tlog_records(tlog)
    conn = mavutil.mavlink_connection(str(tlog), dialect="ardupilotmega")
    try:
        parsed = []
        while (m := conn.recv_match()) is not None:
            parsed.append(m)
    finally:
        conn.close()
    bad = [m for m in parsed if m.get_type() == "BAD_DATA"]
    log = load_flight_log(tmp_path / "plant.npz")
    print(f"SIGTERM in flight: exit codes {codes} after {1e3 * exit_s:.0f} ms; tlog {n_framed} records "
          f"({len(parsed)} read by pymavlink), gateway received {totals['received']} + sent {totals['sent']}; "
          f"last record {t_term - last:+.3f} s before SIGTERM; plant log {log.meta['steps']} steps, top "
          f"{log.arrays['p_enu_m'][:, 2].max():.2f} m")
    assert codes == (0, 0)
    assert "flight log written" in plant.text and "gateway log written" in gw.text
    assert n_framed == len(parsed) == totals["received"] + totals["sent"] == totals["tlog_records"]
    assert not bad and totals["received"] >= 4 and totals["sent"] > 100  # the GCS sent 4: list, mode, takeoff, arm
    assert t_term - last < 1.0  # flushed up to the end, not just a buffer's worth
    z = log.arrays["p_enu_m"][:, 2]
    assert np.all(np.isfinite(log.arrays["p_enu_m"])) and z.max() > 1.7 and z[-1] > 1.0  # stopped in the air
    assert mon.c.commands_nonfinite == 0
    record("mavlink_sigterm", exit_codes=list(codes), exit_s=exit_s, tlog_records=n_framed,
           gateway_received=totals["received"], gateway_sent=totals["sent"], plant_steps=int(log.meta["steps"]))
