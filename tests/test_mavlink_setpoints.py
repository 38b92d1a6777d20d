"""SET_POSITION_TARGET_* frames and type_mask -> absolute ENU setpoints, and takeoff altitude rules
per identity (the vehicle's message decoding, without sockets in the loop)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gateway.mavlink.commands import cmd_params, takeoff_height
from gateway.mavlink.common import home_amsl_m
from gateway.mavlink.config import MavlinkConfig
from gateway.mavlink.modes import Identity
from gateway.mavlink.setpoints import local_setpoint
from gateway.mavlink.transport import mavlink as M
from gateway.mavlink.vehicle import MavlinkVehicle
from qdelay_sitl.testing.mavlink_backend import InProcessBackend

POS_ONLY = 0b0000_1101_1111_1000  # 3576: position only (MAVProxy "position")
POS_YAW = 0b0000_1001_1111_1000  # 2552: position + yaw (MAVSDK set_position_ned)
VEL_YAW = 0b0000_1001_1100_0111  # velocity + yaw (MAVSDK set_velocity_ned)


@pytest.fixture(scope="module")
def vehicle():
    v = MavlinkVehicle(MavlinkConfig(links=("udpin:127.0.0.1:0",)), InProcessBackend().tuning)
    yield v
    v.close()


def state(p_enu, yaw_enu):
    x = np.zeros(13)
    x[0:3] = p_enu
    x[6], x[9] = math.cos(yaw_enu / 2), math.sin(yaw_enu / 2)
    return x


def local(frame, mask, xyz=(0, 0, 0), v=(0, 0, 0), a=(0, 0, 0), yaw=0.0, rate=0.0):
    return M.MAVLink_set_position_target_local_ned_message(0, 1, 1, frame, mask, *xyz, *v, *a, yaw, rate)


def test_local_ned_absolute_position_and_yaw(vehicle):
    msg = local(M.MAV_FRAME_LOCAL_NED, POS_YAW, (3, 4, -5), yaw=0.0)
    sp, err = vehicle.setpoints.local_setpoint(msg, state([9, 9, 9], 1))
    assert not err and np.allclose(sp.p_enu, [4, 3, 5]) and sp.v_enu is None and sp.a_enu is None
    assert math.isclose(sp.yaw_rad, math.pi / 2)  # north in NED = +90 deg from east in ENU


def test_local_offset_ned_adds_to_current_position(vehicle):
    msg = local(M.MAV_FRAME_LOCAL_OFFSET_NED, POS_ONLY, (1, 0, -1))
    sp, _ = vehicle.setpoints.local_setpoint(msg, state([2, 3, 4], 0.7))
    assert np.allclose(sp.p_enu, [2, 4, 5]) and sp.yaw_rad is None


@settings(max_examples=50, deadline=None)
@given(st.floats(-math.pi, math.pi), st.floats(-10, 10), st.floats(-10, 10))
def test_body_frames_turn_with_heading(yaw_enu, fwd, right):
    for frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED):  # conversion only: no sockets needed
        sp, _ = local_setpoint(local(frame, POS_ONLY, (fwd, right, -1.0)), state([1, 2, 3], yaw_enu))
        nose = np.array([math.cos(yaw_enu), math.sin(yaw_enu), 0.0])
        right_enu = np.array([math.sin(yaw_enu), -math.cos(yaw_enu), 0.0])
        assert np.allclose(sp.p_enu, np.array([1, 2, 4.0]) + fwd * nose + right * right_enu, atol=1e-9)


def test_body_velocity_and_relative_yaw(vehicle):
    yaw = math.radians(30)
    sp, _ = vehicle.setpoints.local_setpoint(
        local(M.MAV_FRAME_BODY_OFFSET_NED, VEL_YAW, v=(1.0, 0, 0), yaw=math.radians(10)), state([0, 0, 2], yaw)
    )
    assert sp.p_enu is None and np.allclose(sp.v_enu, [math.cos(yaw), math.sin(yaw), 0])
    assert math.isclose(sp.yaw_rad, yaw - math.radians(10))  # 10 deg clockwise of the current heading


@pytest.mark.parametrize(
    "frame,mask,why",
    [
        (M.MAV_FRAME_GLOBAL, POS_ONLY, "frame"),
        (M.MAV_FRAME_LOCAL_NED, 0b1101_1111_1011, "partial"),  # z position only
        (M.MAV_FRAME_LOCAL_NED, POS_ONLY | M.POSITION_TARGET_TYPEMASK_FORCE_SET, "force"),
    ],
)
def test_unsupported_frames_and_masks_are_rejected_with_a_reason(vehicle, frame, mask, why):
    sp, err = vehicle.setpoints.local_setpoint(local(frame, mask, (1, 1, -1)), state([0, 0, 0], 0))
    assert sp is None and why in err


def test_global_int_relative_and_amsl_altitudes(vehicle):
    lat, lon, _ = vehicle.geo.global_from_enu([10.0, 20.0, 0.0])
    home_amsl = vehicle.cfg.home_alt_m
    for frame, alt in ((M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 5.0), (M.MAV_FRAME_GLOBAL_INT, home_amsl + 5.0)):
        msg = M.MAVLink_set_position_target_global_int_message(
            0, 1, 1, frame, POS_ONLY, int(round(lat * 1e7)), int(round(lon * 1e7)), alt, 0, 0, 0, 0, 0, 0, 0, 0
        )
        sp, err = vehicle.setpoints.global_setpoint(msg, state([0, 0, 0], 0))
        assert not err and np.allclose(sp.p_enu, [10.0, 20.0, 5.0], atol=0.02)


@pytest.mark.parametrize(
    "identity,alt,is_int_rel,expect",
    [
        (Identity.PX4, math.nan, False, None),  # MAVSDK: NaN -> MIS_TAKEOFF_ALT
        (Identity.PX4, 488.0 + 4.0, False, 4.0),  # QGC PX4: AMSL
        (Identity.ARDUPILOT, 4.0, False, 4.0),  # MAVProxy / ArduPilot: above home
        (Identity.PX4, 4.0, True, 4.0),  # COMMAND_INT in GLOBAL_RELATIVE_ALT
    ],
)
def test_takeoff_altitude_semantics_per_identity(identity, alt, is_int_rel, expect):
    manager = type("FM", (), {"home_enu": np.zeros(3)})()
    from gateway.mavlink.frames import GeoReference

    geo = GeoReference(47.397742, 8.545594, 488.0)
    if is_int_rel:
        msg = M.MAVLink_command_int_message(1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 22, 0, 0, 0, 0, 0, 0, 0, 0, alt)
        params = cmd_params(msg, True)
    else:
        msg = M.MAVLink_command_long_message(1, 1, 22, 0, 0, 0, 0, math.nan, math.nan, math.nan, alt)
        params = cmd_params(msg, False)
    got = takeoff_height(msg, params, is_int_rel, identity, home_amsl_m(geo, manager))
    assert (got is None and expect is None) or math.isclose(got, expect, abs_tol=1e-6)
