"""The full split flown by a ground station (issue 22): ``qdelay-sitl up --split full --delay 0.2`` starts plant
and gateway as real processes (Zenoh peers on free loopback ports, realtime, the ``sitl`` scenario), the gateway
sends rotor speeds across the link with 0.2 s injected on it (the motor path: eq (2) as written, both loops
delayed) and, with no ``--controller-config``, flies the full split's default controller (``measured_full``,
told the plant's echo of the motor command's age); the same without ``--delay`` (the default must fly).
MAVSDK-Python (bundled mavsdk_server, real UDP MAVLink) arms, takes off to 2.5 m, holds, flies an offboard
square (each corner reached and held) and lands; every step must pass, and MAVSDK's altitude must stay within
0.15 m of 2.5 m from 10 s after the take-off command for 5 s. The plant's ground truth shows the square, no
climb above 2.65 m and the landing at the origin."""

from __future__ import annotations

import asyncio
import contextlib
import math
import time

import numpy as np
import pytest
from _async_helpers import first_matching
from _mavsdk_helpers import fly_up_with_mavsdk, takeoff_and_hold
from _proc_helpers import Procs
from test_mavlink_sitl import _sitl_config

pytestmark = pytest.mark.timeout(240)
ALT_M = 2.5
HOLD_TOL_M = 0.15
SQUARE_NED = ((2.0, 0.0), (2.0, 2.0), (0.0, 2.0), (0.0, 0.0))  # north, east [m] at 2.5 m up
CORNER_TOL_M = 0.3  # a corner is reached within this distance
CORNER_HOLD_M = 0.2  # and held within this from 1 s after it was reached, for HELD_S
HELD_S = 3.0


async def _errors(drone, target_ned, seconds: float) -> list[float]:
    """MAVSDK's distance [m] to ``target_ned`` sampled for ``seconds``."""
    out: list[float] = []

    async def sample():
        async for pv in drone.telemetry.position_velocity_ned():
            p = pv.position
            out.append(math.dist((p.north_m, p.east_m, p.down_m), target_ned))

    with contextlib.suppress(asyncio.TimeoutError):
        await asyncio.wait_for(sample(), seconds)
    return out


async def _square(drone, log: dict) -> None:
    """Offboard: each corner of the square reached within ``CORNER_TOL_M`` (a bounded wait each) and, from
    1 s later, held within ``CORNER_HOLD_M`` for ``HELD_S`` (an oscillating vehicle passes a corner without staying)."""
    from mavsdk.offboard import PositionNedYaw

    await drone.offboard.set_position_ned(PositionNedYaw(0.0, 0.0, -ALT_M, 0.0))
    await drone.offboard.start()
    await first_matching(drone.telemetry.flight_mode(), lambda m: m.name == "OFFBOARD", 5.0)
    log["corners_s"] = []
    for n, e in SQUARE_NED:
        t0 = time.monotonic()
        await drone.offboard.set_position_ned(PositionNedYaw(n, e, -ALT_M, 0.0))
        await first_matching(drone.telemetry.position_velocity_ned(), lambda pv, n=n, e=e: math.dist(
            (pv.position.north_m, pv.position.east_m, pv.position.down_m), (n, e, -ALT_M)) < CORNER_TOL_M, 30.0)
        reached_s = time.monotonic() - t0
        await asyncio.sleep(1.0)
        errs = await _errors(drone, (n, e, -ALT_M), HELD_S)
        log["corners_s"].append((round(reached_s, 1), round(max(errs), 3) if errs else None))
        assert errs and max(errs) < CORNER_HOLD_M, (n, e, errs)
    await drone.offboard.stop()


async def _session(drone, log: dict) -> None:
    await takeoff_and_hold(drone, log, ALT_M, HOLD_TOL_M)
    await _square(drone, log)
    await drone.action.land()
    await first_matching(drone.telemetry.landed_state(), lambda s: s.name == "ON_GROUND", 40.0)
    await first_matching(drone.telemetry.armed(), lambda a: not a, 10.0)


@pytest.mark.parametrize("delay", [["--delay", "0.2"], []], ids=["0.2s-on-the-motor-path", "default-no-delay"])
def test_given_up_split_full_when_mavsdk_flies_then_every_step_passes_and_it_holds_25m(tmp_path, delay):
    out = tmp_path / "out"
    log: dict = {}
    with Procs(tmp_path) as procs:
        up = fly_up_with_mavsdk(procs, ["--config", str(_sitl_config(tmp_path, "gcs_full")), "--split", "full",
                                        *delay, "--out", str(out)], _session, log, 180.0, "full-split MAVSDK session",
                                ready_s=60)
    assert "[gateway] " in up.text and "controller adaptive, split full" in up.text, up.text[-3000:]
    truth = np.load(out / "plant.npz")
    p = truth["p_enu_m"]
    assert np.allclose(p[-1], [0.0, 0.0, 0.0], atol=0.3), p[-1]  # back at the origin, on the ground
    assert p[:, 0].max() > 1.7 and p[:, 1].max() > 1.7  # the square was flown (ENU east, north)
    assert 2.4 < p[:, 2].max() <= ALT_M + HOLD_TOL_M  # the ground truth never left the band above 2.5 m either
