"""Split "outer" over real processes: a ground station's attitude retune reaches the plant's onboard
attitude loop, and the MAVLink telemetry shows what that loop really does.

``qdelay-sitl up`` starts plant and gateway (the ``sitl`` scenario: split "outer", realtime, Zenoh peers
on free loopback ports); a QGroundControl-style pymavlink client on real UDP downloads the parameters,
sets ``QD_A_K1_X`` (PARAM_SET), arms, takes off, flies a "go to" and lands. Checked:

* the plant logs the new onboard parameter (``k1_q[0] old -> new``) and its final report counts it;
* NAMED_VALUE_FLOAT ``k_hat_q`` is the onboard loop's value (non-zero, equal to the plant's log);
* SERVO_OUTPUT_RAW / ACTUATOR_OUTPUT_STATUS carry the plant's actual rotor speeds (per rotor, not an
  equal-share estimate);
* motors on and off reset the onboard adaptive state (plant log);
* malformed onboard-config samples put on ``qdelay/<vehicle>/onboard/config`` by a third Zenoh peer
  (garbage, another layout, an out-of-range gain) are dropped, counted and logged once, never applied,
  and the flight goes on.

Every wait is bounded; ``Procs`` stops the children in ``finally``.
"""

from __future__ import annotations

import json
import math
import re
import time

import numpy as np
import pytest
import test_mavlink_udp as udp
import zenoh
from _proc_helpers import Procs
from test_mavlink_sitl import CLI, _sitl_config, _stop_up

from gateway.mavlink.modes import Identity, Mode, custom_mode
from gateway.mavlink.transport import mavlink as M
from qdelay_sitl import wire
from qdelay_sitl.control import onboard
from qdelay_sitl.wire import keys
from qdelay_sitl.zenoh_session import session

pytestmark = pytest.mark.timeout(180)
VEHICLE = "onb1"


def _endpoint(cfg_text: str, section: str) -> str:
    block = cfg_text.split(f"[{section}]", 1)[1]
    return re.search(r'listen = \["([^"]+)"\]', block).group(1)


def _bad_configs(good_section: np.ndarray) -> list[bytes]:
    vh = wire.vehicle_hash(VEHICLE)
    short = wire.encode_onboard_config(vh, 71, 0.0, wire.OnboardConfig(good_section[:-1], onboard.LAYOUT_ID))
    negative = good_section.copy()
    negative[onboard.INDICES.tolist().index(onboard.SECTION[3][1])] = -1.0  # k1_q[0]
    out_of_range = wire.encode_onboard_config(vh, 72, 0.0, wire.OnboardConfig(negative, onboard.LAYOUT_ID))
    return [b"garbage", short, out_of_range, short[:-5]]


def _set_param(gcs: udp.Gcs, name: str, value: float) -> float:
    gcs.send(M.MAVLink_param_set_message(1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32))
    echo = gcs.wait("PARAM_VALUE", lambda m: m.param_id == name, timeout=2.0)
    return echo.param_value


def _go_to(gcs: udp.Gcs, home, east_m: float, up_m: float) -> None:
    """QGroundControl's "go to": DO_REPOSITION as COMMAND_INT in GLOBAL_INT (flat earth about home)."""
    lat = home.lat * 1e-7
    lon = home.lon * 1e-7 + math.degrees(east_m / (6378137.0 * math.cos(math.radians(lat))))
    gcs.send(M.MAVLink_command_int_message(1, 1, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_DO_REPOSITION, 0, 0, -1, 1, 0,
                                           math.nan, int(round(lat * 1e7)), int(round(lon * 1e7)),
                                           home.alt / 1000.0 + up_m))
    assert gcs.wait("COMMAND_ACK", lambda m: m.command == M.MAV_CMD_DO_REPOSITION).result == 0


def _telemetry(gcs: udp.Gcs, since: float) -> tuple[list, list, list]:
    """(ACTUATOR_OUTPUT_STATUS rotor speeds, SERVO_OUTPUT_RAW pwm, k_hat_q values) received since."""
    act, pwm, kq = [], [], []
    for t, m in gcs.log:
        if t < since:
            continue
        if m.get_type() == "ACTUATOR_OUTPUT_STATUS":
            act.append(list(m.actuator[:4]))
        elif m.get_type() == "SERVO_OUTPUT_RAW":
            pwm.append([m.servo1_raw, m.servo2_raw, m.servo3_raw, m.servo4_raw])
        elif m.get_type() == "NAMED_VALUE_FLOAT" and m.name == "k_hat_q":
            kq.append(m.value)
    return act, pwm, kq


def test_given_outer_split_when_gcs_retunes_attitude_gain_then_onboard_loop_runs_it_and_telemetry_is_onboard(
        tmp_path):
    gcs = udp.Gcs(command_retries=3)  # over real processes: a GCS's retries (MAVSDK: 3)
    out = tmp_path / "out"
    with Procs(tmp_path) as procs:
        try:
            cfg = _sitl_config(tmp_path, VEHICLE)
            up = procs.start("up", [*CLI, "up", "--config", str(cfg), "--identity", "px4",
                                    "--mavlink-link", f"udpout:127.0.0.1:{gcs.port}", "--out", str(out)])
            gcs.wait("HEARTBEAT", timeout=30.0)
            info = udp.qgc_connect(gcs, Identity.PX4)
            up.wait_for(r"\[plant\s*\] .*onboard attitude config #1 applied at step \d+: unchanged", 10)
            k1 = info["params"]["QD_A_K1_X"].param_value
            new_k1 = k1 * 1.25
            assert _set_param(gcs, "QD_A_K1_X", new_k1) == pytest.approx(new_k1)
            m = up.wait_for(r"\[plant\s*\] .*onboard attitude config #2 applied at step \d+: "
                            r"k1_q\[0\] ([0-9.e+-]+) -> ([0-9.e+-]+)", 5)
            assert float(m.group(1)) == pytest.approx(k1) and float(m.group(2)) == pytest.approx(new_k1)

            # a third peer puts malformed onboard configs: dropped, counted, logged once, never applied
            with session(None, mode="peer", listen=[], connect=[_endpoint(cfg.read_text(), "plant")]) as s:
                time.sleep(0.5)
                for buf in _bad_configs(np.ones(onboard.SECTION_LEN)) * 3:
                    s.put(keys.onboard_config(VEHICLE), buf, congestion_control=zenoh.CongestionControl.BLOCK)
                time.sleep(0.5)

            for mid, hz in ((36, 20.0), (375, 20.0), (251, 10.0)):  # SERVO, ACTUATOR, NAMED_VALUE_FLOAT
                assert gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 1e6 / hz) == M.MAV_RESULT_ACCEPTED
            home_amsl = info["global"].alt / 1000.0
            hold = custom_mode(Identity.PX4, Mode.HOLD)
            gcs.send(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, hold))
            gcs.wait("HEARTBEAT", lambda m: m.custom_mode == hold)
            assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, -1, 0, 0, math.nan, math.nan, math.nan, home_amsl + 2.0) == 0
            assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
            up.wait_for(r"\[plant\s*\] .*onboard attitude config #3 applied at step \d+ with adaptive-state reset", 5)
            gcs.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_IN_AIR, timeout=15.0)
            t_air = time.monotonic()
            gcs.wait("HEARTBEAT", lambda m: m.custom_mode == hold, timeout=15.0)  # takeoff done -> Hold
            gcs.pump(1.0)  # hover
            _go_to(gcs, info["global"], east_m=1.5, up_m=2.0)  # QGC "go to": the rotors differ while it tilts
            gcs.wait("LOCAL_POSITION_NED", lambda m: math.dist((m.y, m.x, -m.z), (1.5, 0.0, 2.0)) < 0.3,
                     timeout=20.0)
            act, pwm, kq = _telemetry(gcs, t_air)
            assert gcs.command(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
            gcs.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_ON_GROUND, timeout=20.0)
            gcs.wait("HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, timeout=6.0)
            up.wait_for(r"\[plant\s*\] .*onboard attitude config #4 applied at step \d+ with adaptive-state reset", 5)
            _stop_up(procs, up)
        finally:
            gcs.close()
    text = up.text
    assert not re.search(r"config #7\d applied", text)  # none of the bad samples reached the loop
    drops = re.findall(r"dropped malformed sample on qdelay/onb1/onboard/config: (.*)", text)
    assert len(drops) == 2, drops  # logged once as undecodable, once as refused; the rest only counted
    assert "sample too short" in drops[0] and "onboard config #71 refused, not applied" in drops[1]
    assert "FAILSAFE" not in text
    assert re.search(r"onboard configs applied 4 \(last #4\), dropped 12", text)

    truth = np.load(out / "plant.npz")
    meta = json.loads(str(truth["meta"]))
    assert meta["onboard_config_rejected"] == 12 and meta["onboard_config_seq"] == 4
    assert meta["onboard_configs_applied"] == 4
    rotor, k_hat_q = truth["rotor_rad_s"], truth["k_hat_q"]

    # k_hat_q over MAVLink is the onboard loop's (the gateway's own attitude state never runs in split
    # "outer": it stays 0): non-zero, and a value the plant logged (it sits near its floor in a hover)
    assert len(kq) >= 20 and all(v != 0.0 for v in kq)
    assert max(kq) > min(kq)  # it adapts while the go-to tilts the vehicle
    near_k = [float(np.min(np.abs(k_hat_q - v))) for v in kq]
    assert np.median(near_k) <= 1e-6 * max(1.0, float(np.max(np.abs(kq)))), near_k

    # ACTUATOR_OUTPUT_STATUS: the plant's actual rotor speeds, rotor by rotor
    act = np.array(act)
    assert len(act) >= 40 and np.all(act > 0)
    assert np.max(np.ptp(act, axis=1)) > 0.05  # not four equal shares of |tau_p|
    dist = np.array([np.min(np.max(np.abs(rotor - a), axis=1)) for a in act])
    print(f"ACTUATOR_OUTPUT_STATUS vs plant log: {len(act)} samples, distance to the nearest logged rotor "
          f"speeds median {np.median(dist):.4f} rad/s, max {dist.max():.4f}; exact (float32) "
          f"{np.mean(dist <= 1e-4 * act.max()):.0%}; k_hat_q {len(kq)} samples in [{min(kq):.4f}, {max(kq):.4f}]")
    assert np.mean(dist <= 1e-4 * act.max()) >= 0.25  # a quarter or more exactly equal to logged rows
    assert np.median(dist) < 0.5
    # SERVO_OUTPUT_RAW: the same speeds as PWM (1000 + 1000 w / w_max), within its 1 us resolution
    pwm = np.array(pwm, dtype=float)
    w_max = float(act.max() / ((pwm.max() - 1000.0) / 1000.0))
    implied = (pwm - 1000.0) / 1000.0 * w_max
    dist_pwm = np.array([np.min(np.max(np.abs(rotor - w), axis=1)) for w in implied])
    assert np.median(dist_pwm) <= 2.0 * w_max / 1000.0
