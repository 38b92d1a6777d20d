"""DO_SET_HOME with a specified location: a latitude, longitude or altitude no place on Earth has is
refused and leaves home where it was (found by the MAVLink fuzz of the robustness suite: lat = 1e38 moved
home to an arbitrary finite point, the hovering vehicle was then outside its geofence and flew RTL)."""

from __future__ import annotations

import numpy as np
import pytest
import test_mavlink_udp as udp

from gateway.mavlink.transport import mavlink as M

pytestmark = pytest.mark.timeout(60)
sim = udp.sim  # the fixture: vehicle + in-process plant/controller + a GCS socket
LAT, LON, ALT = 47.397742, 8.545594, 488.0  # the default home (configs/mavlink/px4.toml)


@pytest.mark.parametrize("where", [(1e38, LON, ALT), (LAT, -1e38, ALT), (LAT, LON, 1e38), (LAT, LON, -1e38),
                                   (91.0, LON, ALT), (LAT, 181.0, ALT), (LAT, LON, 20000.0)])
def test_given_impossible_location_when_do_set_home_then_denied_and_home_unchanged(sim, where):
    vehicle, _backend, gcs = sim()
    gcs.wait("HOME_POSITION", timeout=3.0)
    home = np.array(vehicle.manager.home_enu)
    assert gcs.command(M.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, *where) == M.MAV_RESULT_DENIED
    assert np.array_equal(vehicle.manager.home_enu, home)


def test_given_command_int_beyond_the_poles_when_do_set_home_then_denied(sim):
    vehicle, _backend, gcs = sim()
    gcs.wait("HOME_POSITION", timeout=3.0)
    home = np.array(vehicle.manager.home_enu)
    gcs.send(M.MAVLink_command_int_message(1, 1, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, 0, 0,
                                           2_000_000_000, int(LON * 1e7), ALT))  # 200 deg north
    assert gcs.wait("COMMAND_ACK", lambda m: m.command == M.MAV_CMD_DO_SET_HOME).result == M.MAV_RESULT_DENIED
    assert np.array_equal(vehicle.manager.home_enu, home)


def test_given_a_real_place_nearby_when_do_set_home_then_accepted_there(sim):
    vehicle, _backend, gcs = sim()
    gcs.wait("HOME_POSITION", timeout=3.0)
    gcs.send(M.MAVLink_command_int_message(1, 1, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, 0, 0,
                                           int(round((LAT + 1e-5) * 1e7)), int(round(LON * 1e7)), ALT + 1.0))
    assert gcs.wait("COMMAND_ACK", lambda m: m.command == M.MAV_CMD_DO_SET_HOME).result == M.MAV_RESULT_ACCEPTED
    e, n, u = vehicle.manager.home_enu
    assert n == pytest.approx(1.11, abs=0.02) and e == pytest.approx(0.0, abs=0.02)
    assert u == pytest.approx(1.0, abs=0.01)
