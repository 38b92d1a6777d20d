"""MAVSDK-Python (classic gRPC API, bundled mavsdk_server as a real subprocess) flies the vehicle in
PX4 identity: connects, sees health OK, arms, takes off (NaN altitude -> MIS_TAKEOFF_ALT), flies
offboard, lands and disarms."""

from __future__ import annotations

import asyncio
import contextlib
import math
import socket

import numpy as np
import pytest
from _async_helpers import first_matching

mavsdk = pytest.importorskip("mavsdk", reason="MAVSDK-Python is in the test extra: pip install -e '.[test]'")
from mavsdk import System  # noqa: E402
from mavsdk.offboard import PositionNedYaw  # noqa: E402

from gateway.mavlink.config import MavlinkConfig  # noqa: E402
from gateway.mavlink.modes import Identity, Mode  # noqa: E402
from gateway.mavlink.vehicle import MavlinkVehicle  # noqa: E402
from qdelay_sitl.testing.mavlink_backend import InProcessBackend, SimLoop  # noqa: E402

pytestmark = pytest.mark.timeout(180)


def _free_port(kind=socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def _mission(drone: System, vehicle: MavlinkVehicle, backend: InProcessBackend, log: list) -> None:
    await first_matching(drone.core.connection_state(), lambda s: s.is_connected, 20.0)
    health = await first_matching(
        drone.telemetry.health(),
        lambda h: h.is_global_position_ok and h.is_home_position_ok and h.is_armable and h.is_local_position_ok,
        20.0,
    )
    log.append(("health", health))
    await drone.action.set_takeoff_altitude(3.0)  # PARAM_SET MIS_TAKEOFF_ALT
    assert vehicle.manager.settings.takeoff_alt_m == pytest.approx(3.0)
    await drone.action.arm()
    await first_matching(drone.telemetry.armed(), lambda a: a, 5.0)
    await drone.action.takeoff()  # NAV_TAKEOFF with NaN altitude
    await first_matching(drone.telemetry.position(), lambda p: p.relative_altitude_m > 2.6, 25.0)
    await first_matching(drone.telemetry.in_air(), lambda a: a, 5.0)
    # offboard: a setpoint first (MAVSDK requires it), then start; 20 Hz stream from MAVSDK itself
    await drone.offboard.set_position_ned(PositionNedYaw(0.0, 0.0, -3.0, 90.0))
    await drone.offboard.start()
    await first_matching(drone.telemetry.flight_mode(), lambda m: m.name == "OFFBOARD", 5.0)
    assert vehicle.manager.mode == Mode.OFFBOARD
    target_ned = (2.0, 1.0, -3.0)
    await drone.offboard.set_position_ned(PositionNedYaw(*target_ned, 90.0))
    await asyncio.sleep(9.0)
    errs = []

    async def sample():
        async for pv in drone.telemetry.position_velocity_ned():
            p = pv.position
            errs.append(math.dist((p.north_m, p.east_m, p.down_m), target_ned))

    with contextlib.suppress(asyncio.TimeoutError):
        await asyncio.wait_for(sample(), 4.0)
    log.append(("offboard_error_m median/max", float(np.median(errs)), max(errs)))
    assert errs and float(np.median(errs)) < 0.4, errs
    await drone.offboard.stop()
    await drone.action.land()
    await first_matching(drone.telemetry.landed_state(), lambda s: s.name == "ON_GROUND", 25.0)
    await first_matching(drone.telemetry.armed(), lambda a: not a, 10.0)
    assert np.allclose(backend.plant.x[0:2], [1.0, 2.0], atol=0.4)  # ENU (east, north)


def test_mavsdk_connects_arms_takes_off_flies_offboard_and_lands():
    port = _free_port()
    grpc_port = _free_port(socket.SOCK_STREAM)
    cfg = MavlinkConfig(identity=Identity.PX4, links=(f"udpout:127.0.0.1:{port}",))
    backend = InProcessBackend()
    vehicle = MavlinkVehicle(cfg, backend.tuning)
    loop = SimLoop(vehicle, backend).start()
    drone = System(port=grpc_port)
    log: list = []

    async def main():
        await drone.connect(system_address=f"udpin://127.0.0.1:{port}")
        await _mission(drone, vehicle, backend, log)

    try:
        asyncio.run(asyncio.wait_for(main(), 150.0))
    except BaseException:
        fm = vehicle.manager
        print("STATE", fm.mode, fm.landed_state, fm.armed, backend.plant.x[0:6].round(2), log, fm.events)
        print("TEXTS", [m for m in vehicle.stats.by_command.items()])
        raise
    finally:
        drone._stop_mavsdk_server()
        loop.stop()
        vehicle.close()
    print(log)
    assert vehicle.stats.acks == vehicle.stats.commands
