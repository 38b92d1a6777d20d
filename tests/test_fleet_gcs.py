"""A fleet of 4 on one ground station (issue 10, "Done when" 1), over the real processes: the kit starts
``qdelay-sitl up --vehicles 4 --gcs-port P --api-port-base Q`` on free loopback ports (a Python Zenoh router,
ONE plant process simulating the 4 vehicles, ONE gateway process serving them, real UDP MAVLink).

* One pymavlink client on the GCS port sees 4 vehicles: HEARTBEATs from system ids 1-4, component 1, each
  from its own UDP source port (PX4's multi-vehicle convention).
* The kit's pilot arms vehicles 1, 3 and 4 over their own API ports (Q, Q + 2, Q + 3) and takes them off to
  a hover; MAVSDK (its bundled mavsdk_server, a real subprocess) on vehicle 2's API port (Q + 1) arms it,
  takes off, flies an offboard square and lands it.
* No cross-talk: while vehicle 2 flies, the ground truth (each vehicle's own Zenoh state, read by a passive
  observer) of vehicles 1, 3 and 4 moves no more than their own hover error measured just before, and
  vehicle 2's truth goes round its square.

Distances are printed; every wait is bounded."""

from __future__ import annotations

import asyncio
import math
import os
import socket
import time

import numpy as np
import pytest
from _async_helpers import first_matching

mavsdk = pytest.importorskip("mavsdk", reason="MAVSDK-Python is in the test extra: pip install -e '.[test]'")
from mavsdk import System  # noqa: E402
from mavsdk.offboard import PositionNedYaw  # noqa: E402

pytestmark = pytest.mark.timeout(300)

HOVER_M = 2.0
V2_ALT_M = 2.5
SQUARE_NE_M = [(-1.5, 0.0), (-1.5, 1.5), (0.0, 1.5), (0.0, 0.0)]  # offboard corners from its start (N, E)
CORNER_HOLD_S = 5.0
QUIET_S = 3.0  # hover before vehicle 2 moves: the hovering vehicles' own hover error
HOVER_SLACK_M = 0.05  # allowed beyond the quiet window's hover error (noise of one more window)


def _gcs_socket(port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", port))
    s.settimeout(0.2)
    return s


def _heartbeats(sock: socket.socket, seconds: float) -> dict[int, set[int]]:
    """System id -> UDP source ports of the vehicles' HEARTBEATs (component 1) received for ``seconds``."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import common as mavlink2

    parsers: dict = {}  # one parser per source address (a stream each)
    seen: dict[int, set[int]] = {}
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            data, addr = sock.recvfrom(65535)
        except TimeoutError:
            continue
        p = parsers.setdefault(addr, mavlink2.MAVLink(None))
        for m in p.parse_buffer(data) or []:
            if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                seen.setdefault(m.get_srcSystem(), set()).add(addr[1])
    return seen


async def _fly_square(drone: System, port: int, log: dict, sim_time) -> None:
    await drone.connect(system_address=f"udpin://127.0.0.1:{port}")
    await first_matching(drone.core.connection_state(), lambda s: s.is_connected, 30.0)
    await first_matching(drone.telemetry.health(), lambda h: h.is_armable and h.is_local_position_ok, 30.0)
    await drone.action.set_takeoff_altitude(V2_ALT_M)
    await drone.action.arm()
    await first_matching(drone.telemetry.armed(), lambda a: a, 10.0)
    await drone.action.takeoff()
    await first_matching(drone.telemetry.position(), lambda p: p.relative_altitude_m > V2_ALT_M - 0.3, 30.0)
    pv = await first_matching(drone.telemetry.position_velocity_ned(), lambda _: True, 5.0)
    n0, e0 = pv.position.north_m, pv.position.east_m
    await drone.offboard.set_position_ned(PositionNedYaw(n0, e0, -V2_ALT_M, 0.0))
    await drone.offboard.start()
    await first_matching(drone.telemetry.flight_mode(), lambda m: m.name == "OFFBOARD", 10.0)
    log["t_square_start"] = time.monotonic()
    log["sim_t_square_start"] = sim_time()
    errs = []
    for dn, de in SQUARE_NE_M:
        target = (n0 + dn, e0 + de, -V2_ALT_M)
        await drone.offboard.set_position_ned(PositionNedYaw(*target, 0.0))
        await asyncio.sleep(CORNER_HOLD_S)
        pv = await first_matching(drone.telemetry.position_velocity_ned(), lambda _: True, 5.0)
        p = pv.position
        errs.append(math.dist((p.north_m, p.east_m, p.down_m), target))
        log.setdefault("sim_t_corners", []).append(sim_time())  # where the truth was when the GCS looked
    log["corner_errors_m"] = errs
    await drone.offboard.stop()
    await drone.action.land()
    await first_matching(drone.telemetry.landed_state(), lambda s: s.name == "ON_GROUND", 40.0)
    await first_matching(drone.telemetry.armed(), lambda a: not a, 15.0)
    log["t_landed"] = time.monotonic()


def _truth_corner_errors_m(t_s: np.ndarray, x: np.ndarray, log: dict) -> list[float]:
    """For a failure message: the true distance [m] from each corner when the GCS read its error (so a lagging
    telemetry view tells itself apart from a vehicle that did not fly), ENU, from the square's start."""
    def at(ts: float) -> np.ndarray:
        return x[min(int(np.searchsorted(t_s, ts)), len(t_s) - 1), 0:3]
    start = at(log["sim_t_square_start"])
    return [float(np.linalg.norm(at(ts)[0:2] - (start[0:2] + (de, dn))))
            for (dn, de), ts in zip(SQUARE_NE_M, log.get("sim_t_corners", []), strict=False)]


def _deviation_m(v, t0_s: float, t1_s: float, centre) -> float:
    """Largest distance [m] of vehicle ``v``'s true position from ``centre`` over sim time [t0, t1]."""
    t, x = v.truth_history()
    sel = (t >= t0_s) & (t <= t1_s)
    assert sel.sum() > 100, f"{v.vehicle_id}: {sel.sum()} truth samples in [{t0_s:.2f}, {t1_s:.2f}] s"
    return float(np.max(np.linalg.norm(x[sel, 0:3] - centre, axis=1)))


def test_given_four_vehicles_when_mavsdk_flies_vehicle_2_then_gcs_sees_all_and_the_others_hover_unmoved(
        sitl_factory):
    fleet = sitl_factory(vehicles=4, identity="px4")
    v1, v2, v3, v4 = fleet.vehicles
    hovering = [v1, v3, v4]
    gcs = _gcs_socket(fleet.gcs_port)
    try:
        seen = _heartbeats(gcs, 4.0)
    finally:
        gcs.close()
    assert sorted(seen) == [1, 2, 3, 4], f"heartbeat system ids on the GCS port: {seen}"
    ports = [p for s in sorted(seen) for p in seen[s]]
    assert all(len(seen[s]) == 1 for s in seen) and len(set(ports)) == 4, f"source ports per system: {seen}"

    for v in hovering:  # the kit's pilot on each vehicle's own API port
        v.arm()
        v.takeoff(HOVER_M)
    time.sleep(QUIET_S)
    t_quiet1 = min(v.sim_time() for v in hovering)
    centres = {v.vehicle_id: np.mean(v.truth_history()[1][-50:, 0:3], axis=0) for v in hovering}
    hover_err = {v.vehicle_id: _deviation_m(v, t_quiet1 - QUIET_S + 0.5, t_quiet1, centres[v.vehicle_id])
                 for v in hovering}
    start2 = v2.truth().p_enu_m.copy()

    port2 = v2.close_mavlink()
    grpc_port = _free_tcp_port()
    drone = System(port=grpc_port)
    log: dict = {}
    t_fly0 = v2.sim_time()
    try:
        asyncio.run(asyncio.wait_for(_fly_square(drone, port2, log, v2.sim_time), 180.0))
    finally:
        drone._stop_mavsdk_server()
    t_fly1 = min(v.sim_time() for v in fleet.vehicles)

    # vehicle 2 flew: its corners within 0.5 m, and its truth went round the square and landed
    t2, x2 = v2.truth_history()
    assert max(log["corner_errors_m"]) < 0.5, (log, _truth_corner_errors_m(t2, x2, log))
    flown = x2[(t2 >= t_fly0) & (t2 <= t_fly1), 0:3]
    assert flown[:, 2].max() > V2_ALT_M - 0.3
    # ENU: north -1.5 m is y - 1.5, east +1.5 m is x + 1.5 (from the start, whatever local origin MAVSDK used)
    d = flown[:, 0:2] - start2[0:2]
    assert d[:, 1].min() < -1.2 and d[:, 0].max() > 1.2, f"no square: x {d[:, 0].min():.2f}..{d[:, 0].max():.2f}, "\
                                                        f"y {d[:, 1].min():.2f}..{d[:, 1].max():.2f}"
    assert abs(v2.truth().p_enu_m[2]) < 0.1  # landed

    moved = {v.vehicle_id: _deviation_m(v, t_fly0, t_fly1, centres[v.vehicle_id]) for v in hovering}
    heights = {v.vehicle_id: float(v.truth().p_enu_m[2]) for v in hovering}
    print(f"heartbeats {seen}; vehicle 2 corner errors {np.round(log['corner_errors_m'], 3)} m; hover error "
          f"(quiet {QUIET_S} s) {hover_err} m; largest move while vehicle 2 flew {moved} m "
          f"over {t_fly1 - t_fly0:.1f} s")
    fleet.stop()  # the tlogs are complete now: what each vehicle told its ground station, for the messages
    for v in hovering:
        vid = v.vehicle_id
        failsafes = [ln for ln in fleet.up.text.splitlines() if f"{vid}: FAILSAFE" in ln]
        why = (f"its hover error {hover_err[vid]:.3f} m; its status texts: {_statustexts(v)}; its plant's watchdog "
               f"failsafes (a command gap: the gateway process stalled): {failsafes}")
        assert moved[vid] <= hover_err[vid] + HOVER_SLACK_M, \
            f"{vid} moved {moved[vid]:.3f} m while vehicle 2 flew ({why})"
        assert abs(heights[vid] - HOVER_M) < 0.3, f"{vid} at {heights[vid]:.2f} m at the end ({why})"


def _statustexts(v) -> list[str]:
    """The STATUSTEXTs vehicle ``v``'s gateway sent (its .tlog): a failsafe there says why it moved."""
    from pymavlink import mavutil

    out = []
    for path in v.tlogs():
        m = mavutil.mavlink_connection(str(path))
        try:
            while (x := m.recv_match(type="STATUSTEXT")) is not None:
                if not out or out[-1] != x.text:  # every link logs it once
                    out.append(x.text)
        finally:
            m.close()
    return out


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
