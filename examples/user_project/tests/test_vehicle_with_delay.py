"""Latency-injection test for your CI (a copy of this folder is a project of your own: ``pip install
qdelay-sitl pytest``, then ``pytest``). With qdelay-sitl installed, its pytest plugin provides the
``sitl`` fixture and the ``sitl`` marker; nothing to import or configure.

The ``sitl`` fixture starts the plant and the gateway as two real processes talking Zenoh over loopback,
injects the delay you ask for on the command path, and connects a MAVLink ground station to the gateway.
The test then flies like QGroundControl would: arm, take off, a few position setpoints (PX4 Offboard),
land. ``assert_tracks`` scores the plant's true position against what was commanded and fails with the
per-axis RMSE if the vehicle does not follow. Everything is stopped after the test, pass or fail.

Every call on the handle is bounded in time by its own ``timeout_s`` (start-up 45 s, ``arm`` 10 s,
``takeoff`` 30 s, ``wait_landed`` 30 s, ...), so the test needs no timeout plugin.

Scenarios are the shipped ones by name (``sitl``, ``table2/0.2``, ...) or a TOML file of your own, which
can build on a shipped one with ``include = "sitl"`` (see qdelay-sitl's README, "Use it in your own tests").
"""

import pytest

# 0.2 s constant delay on the command path; try {"kind": "paper_variable"} (0-0.8 s) or add
# "jitter": {"kind": "uniform", "width_s": 0.05, "seed": 1}, "loss": {"probability": 0.1, "seed": 2}
DELAY = {"kind": "constant", "delay_s": 0.2}


@pytest.mark.sitl(scenario="sitl", identity="px4", delay=DELAY)
def test_vehicle_tracks_setpoints_with_200ms_delay(sitl):
    sitl.arm()
    sitl.takeoff(2.0)                   # returns once the true height is 2 m (and PX4 is back in Hold)
    # (t [s from start], x east, y north, z up [m], yaw [rad]) in ENU; each held until the next
    sitl.fly_setpoints([
        (0.0, 0.0, 0.0, 2.0, 0.0),
        (5.0, 1.5, 0.0, 2.0, 0.0),
        (10.0, 1.5, 1.5, 2.5, 0.0),
    ], hold_last_s=5.0)
    # ignore the first 3 s after each setpoint step (the vehicle is still on its way there)
    sitl.assert_tracks(rmse_below=0.25, settle_s=3.0)
    assert sitl.link_stats().applied_delay_s == pytest.approx(0.2)
    sitl.land()
    sitl.wait_landed(timeout_s=30.0)    # touchdown and automatic disarm
    assert abs(sitl.truth().p_enu_m[2]) < 0.1
