"""MAVSDK-Python against ``qdelay-sitl up`` as a real subprocess: ``up`` sends MAVLink to a free UDP port,
MAVSDK's System (bundled mavsdk_server on its own free gRPC port) listens there and an async session flies;
``up`` is then stopped with SIGTERM (exit 0, no child left) and mavsdk_server in any case. Also the
take-off-and-hold step those sessions share."""

from __future__ import annotations

import asyncio
import contextlib
import socket
import time

import pytest
from _async_helpers import first_matching
from _proc_helpers import PY
from test_mavlink_sitl import _free_udp_port, _stop_up

CLI = [PY, "-m", "qdelay_sitl.cli"]


def _free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def fly_up_with_mavsdk(procs, up_args: list[str], session, log, timeout: float, what: str, ready_s: float = 30.0):
    """Start ``qdelay-sitl up *up_args`` (MAVLink to a free UDP port), wait for the gateway's MAVLink line,
    run ``await session(drone, log)`` within ``timeout`` s (then print ``what``, the time taken and ``log``),
    stop ``up``; returns its Proc (its ``text`` is the processes' log)."""
    pytest.importorskip("mavsdk", reason="MAVSDK-Python is in the test extra: pip install -e '.[test]'")
    from mavsdk import System

    port, grpc_port = _free_udp_port(), _free_tcp_port()
    drone = None
    try:
        up = procs.start("up", [*CLI, "up", *up_args, "--mavlink-link", f"udpout:127.0.0.1:{port}"])
        up.wait_for(r"\[gateway\] .*MAVLink px4", ready_s)
        drone = System(port=grpc_port)

        async def main():
            await drone.connect(system_address=f"udpin://127.0.0.1:{port}")
            await session(drone, log)

        t0 = time.monotonic()
        try:
            asyncio.run(asyncio.wait_for(main(), timeout))
        finally:
            print(what, f"{time.monotonic() - t0:.1f} s", log)
        _stop_up(procs, up)
        return up
    finally:
        if drone is not None:
            drone._stop_mavsdk_server()


async def altitudes(drone, seconds: float) -> list[float]:
    """MAVSDK's relative altitude [m] sampled for ``seconds``."""
    out: list[float] = []

    async def sample():
        async for p in drone.telemetry.position():
            out.append(p.relative_altitude_m)

    with contextlib.suppress(asyncio.TimeoutError):
        await asyncio.wait_for(sample(), seconds)
    return out


async def takeoff_and_hold(drone, log: dict, alt_m: float, tol_m: float, from_s: float = 10.0,
                           for_s: float = 5.0) -> None:
    """Connected and healthy, arm, take off to ``alt_m``; MAVSDK's relative altitude stays within ``tol_m`` of
    it from ``from_s`` after the take-off command for ``for_s`` (``log``: hold_alt_m = (min, max), n_hold)."""
    await first_matching(drone.core.connection_state(), lambda s: s.is_connected, 30.0)
    await first_matching(drone.telemetry.health(), lambda h: h.is_global_position_ok and h.is_home_position_ok
                         and h.is_armable and h.is_local_position_ok, 20.0)
    await drone.action.set_takeoff_altitude(alt_m)
    await drone.action.arm()
    await first_matching(drone.telemetry.armed(), lambda a: a, 5.0)
    await drone.action.takeoff()
    t_takeoff = time.monotonic()
    log["t_takeoff_wall"] = time.time()
    await first_matching(drone.telemetry.in_air(), lambda a: a, 10.0)
    await asyncio.sleep(max(0.0, from_s - (time.monotonic() - t_takeoff)))
    alts = await altitudes(drone, for_s)
    log["hold_alt_m"] = (round(min(alts), 6), round(max(alts), 6)) if alts else None
    log["n_hold"] = len(alts)
    assert alts and max(abs(a - alt_m) for a in alts) <= tol_m, alts
