"""Real UDP MAVLink 2: a pymavlink client does QGroundControl's connect sequence and flies the simulated
vehicle (the lead's Plant + adaptive Controller stepped in real time in-process) under both identities.

Each test owns its sockets on free ports and closes everything; every wait is bounded.
"""

from __future__ import annotations

import math
import socket
import time

import numpy as np
import pytest

from gateway.mavlink.config import MavlinkConfig
from gateway.mavlink.extra_messages import MAVLink_protocol_version_message  # noqa: F401  (registers #300)
from gateway.mavlink.modes import Identity, Mode, custom_mode
from gateway.mavlink.transport import mavlink as M
from gateway.mavlink.vehicle import MavlinkVehicle
from qdelay_sitl.testing.mavlink_backend import InProcessBackend, SimLoop

pytestmark = pytest.mark.timeout(150)


class Gcs:
    """A minimal ground station on a UDP socket (sysid 255, compid 190, like QGroundControl)."""

    def __init__(self, sysid: int = 255, compid: int = 190, key: bytes | None = None,
                 command_retries: int = 0) -> None:
        """``command_retries``: re-sends of a COMMAND_LONG whose ack does not come within the timeout (0: the
        one ack must come in time; the tests over real processes use MAVSDK's 3, ../shared/reference)."""
        self.command_retries = command_retries
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.mav = M.MAVLink(None, sysid, compid)
        self.mav.robust_parsing = True
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 3
            self.mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        self.peer = None
        self.latest: dict[str, object] = {}
        self.log: list = []

    def close(self) -> None:
        self.sock.close()

    def pump(self, duration: float = 0.0) -> list:
        """Receive for ``duration`` [s] (at least one read); returns the new messages."""
        out = []
        end = time.monotonic() + duration
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
                self.peer = addr
                for m in self.mav.parse_buffer(data) or []:
                    if isinstance(m, M.MAVLink_bad_data):
                        continue
                    self.latest[m.get_type()] = m
                    self.log.append((time.monotonic(), m))
                    out.append(m)
            except TimeoutError:
                pass
            if time.monotonic() >= end:
                return out

    def wait(self, type_: str, cond=lambda m: True, timeout: float = 5.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for m in self.pump(0.0):
                if m.get_type() == type_ and cond(m):
                    return m
        raise AssertionError(f"no {type_} matching within {timeout} s; latest: {self.latest.get(type_)}")

    def send(self, msg) -> None:
        assert self.peer is not None, "no packet from the vehicle yet"
        self.sock.sendto(msg.pack(self.mav), self.peer)

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.peer)

    def command(self, cmd: int, *params: float, timeout: float = 0.5) -> int:
        """COMMAND_LONG; returns the result of the first COMMAND_ACK for it, which must come within ``timeout``
        of a send; sent again up to ``command_retries`` times (MAVSDK's rule: 0.5 s, 3 retries)."""
        p = list(params) + [0.0] * (7 - len(params))
        for attempt in range(self.command_retries + 1):
            self.send(M.MAVLink_command_long_message(1, 1, cmd, 0, *p))
            try:
                return self.wait("COMMAND_ACK", lambda m: m.command == cmd, timeout).result
            except AssertionError:
                if attempt == self.command_retries:
                    raise
        raise AssertionError("unreachable")

    def heartbeat_mode(self, timeout: float = 3.0):
        hb = self.wait("HEARTBEAT", timeout=timeout)
        return hb.custom_mode, bool(hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)


@pytest.fixture
def sim(request):
    """(vehicle, backend, gcs): vehicle on udpout to the GCS port, real-time sim loop running."""
    identity = getattr(request, "param", Identity.PX4)
    made = []

    def make(identity=identity, key: bytes | None = None, required: bool = False, tlog=None, gcs_key=None):
        gcs = Gcs(key=gcs_key)
        cfg = MavlinkConfig(
            identity=Identity(identity),
            links=(f"udpout:127.0.0.1:{gcs.port}",),
            signing_key=key,
            signing_required=required,
            tlog_path=tlog,
        )
        backend = InProcessBackend()
        backend.advance()  # load the compiled kernels (seconds, cold) before the real-time loop starts
        vehicle = MavlinkVehicle(cfg, backend.tuning)
        loop = SimLoop(vehicle, backend).start()
        made.append((loop, vehicle, gcs))
        gcs.wait("HEARTBEAT", timeout=5.0)
        return vehicle, backend, gcs

    yield make
    for loop, vehicle, gcs in made:
        loop.stop()
        vehicle.close()
        gcs.close()


def qgc_connect(gcs: Gcs, identity: Identity) -> dict:
    """QGroundControl's InitialConnectStateMachine order; returns what it learned."""
    hb = gcs.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1)
    assert hb.type == M.MAV_TYPE_QUADROTOR
    want_ap = M.MAV_AUTOPILOT_PX4 if identity == Identity.PX4 else M.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.autopilot == want_ap and hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert gcs.command(M.MAV_CMD_REQUEST_MESSAGE, 148) == M.MAV_RESULT_ACCEPTED
    av = gcs.wait("AUTOPILOT_VERSION")
    for cap in ("MAVLINK2", "MISSION_INT", "COMMAND_INT", "SET_POSITION_TARGET_LOCAL_NED", "MISSION_FENCE"):
        assert av.capabilities & getattr(M, f"MAV_PROTOCOL_CAPABILITY_{cap}"), cap
    assert gcs.command(M.MAV_CMD_REQUEST_MESSAGE, 300) == M.MAV_RESULT_ACCEPTED
    pv = gcs.wait("PROTOCOL_VERSION")
    assert pv.max_version >= 200
    assert gcs.command(M.MAV_CMD_REQUEST_MESSAGE, 435) == M.MAV_RESULT_UNSUPPORTED  # AVAILABLE_MODES
    # full parameter download
    gcs.send(M.MAVLink_param_request_list_message(1, 1))
    first = gcs.wait("PARAM_VALUE", timeout=3.0)
    params = {first.param_index: first}
    end = time.monotonic() + 5.0
    while len(params) < first.param_count and time.monotonic() < end:
        for m in gcs.pump(0.05):
            if m.get_type() == "PARAM_VALUE":
                params[m.param_index] = m
    assert len(params) == first.param_count and first.param_count >= 50
    names = {m.param_id for m in params.values()}
    for n in ("MIS_TAKEOFF_ALT", "COM_OF_LOSS_T", "GF_MAX_HOR_DIST", "QD_P_ALPHA", "QD_A_OMEGA", "QD_M_HAT"):
        assert n in names
    for mt in (0, 1, 2):  # mission, fence, rally
        gcs.send(M.MAVLink_mission_request_list_message(1, 1, mt))
        mc = gcs.wait("MISSION_COUNT", lambda m, mt=mt: m.mission_type == mt)
        assert mc.count == 0
    ss = gcs.wait("SYS_STATUS", lambda m: m.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK)
    assert ss.onboard_control_sensors_present & M.MAV_SYS_STATUS_SENSOR_GPS
    gcs.wait("HOME_POSITION", timeout=3.0)
    gp = gcs.wait("GLOBAL_POSITION_INT")
    return {"params": {m.param_id: m for m in params.values()}, "global": gp}


YAW_NED = math.pi / 2  # keep the initial heading (east): the controller is not what this test is about


def paper_like(t: float, z0: float):
    """The paper's Section 4 horizontal shape (circle of radius 1 m at 0.5 rad/s), at height z0 (ENU)."""
    p = np.array([math.cos(0.5 * t) - 1.0, math.sin(0.5 * t), z0])
    v = np.array([-0.5 * math.sin(0.5 * t), 0.5 * math.cos(0.5 * t), 0.0])
    a = np.array([-0.25 * math.cos(0.5 * t), -0.25 * math.sin(0.5 * t), 0.0])
    return p, v, a


def stream_offboard(gcs: Gcs, seconds: float, z0: float, errors: list, rate_hz: float = 20.0, track=None):
    """Stream full p/v/a LOCAL_NED setpoints (as an offboard API does); record tracking errors."""
    t0 = time.monotonic()
    next_t = t0
    while time.monotonic() - t0 < seconds:
        t = time.monotonic() - t0
        p, v, a = paper_like(t, z0)
        gcs.send(
            M.MAVLink_set_position_target_local_ned_message(
                0,
                1,
                1,
                M.MAV_FRAME_LOCAL_NED,
                0b0000_1100_0000_0000 & ~(1 << 10),
                p[1],
                p[0],
                -p[2],
                v[1],
                v[0],
                -v[2],
                a[1],
                a[0],
                -a[2],
                YAW_NED,
                0.0,
            )  # fmt: skip
        )
        next_t += 1.0 / rate_hz
        for m in gcs.pump(max(0.0, next_t - time.monotonic())):
            if m.get_type() == "LOCAL_POSITION_NED" and track is not None:
                track.append((m.y, m.x, -m.z))
            if m.get_type() == "LOCAL_POSITION_NED" and t > 4.0:
                pe, _, _ = paper_like(time.monotonic() - t0, z0)
                errors.append(math.dist((m.y, m.x, -m.z), pe))


def _fly(gcs: Gcs, vehicle: MavlinkVehicle, identity: Identity, info: dict) -> None:
    fm = vehicle.manager
    home_amsl = info["global"].alt / 1000.0
    if identity == Identity.PX4:
        hold = custom_mode(identity, Mode.HOLD)
        gcs.send(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, hold))  # QGC: SET_MODE
        assert gcs.wait("HEARTBEAT", lambda m: m.custom_mode == hold).custom_mode == hold
        # QGC PX4 takeoff: NAV_TAKEOFF with param7 = AMSL, then arm
        assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, -1, 0, 0, math.nan, math.nan, math.nan, home_amsl + 2.0) == 0
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        gcs.wait("HEARTBEAT", lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        gcs.wait("HEARTBEAT", lambda m: m.custom_mode == hold, timeout=15.0)  # takeoff done -> Hold
    else:
        guided = custom_mode(identity, Mode.GUIDED)
        gcs.send(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, guided))
        gcs.wait("HEARTBEAT", lambda m: m.custom_mode == guided)
        assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0) == M.MAV_RESULT_FAILED  # not armed
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0) == M.MAV_RESULT_ACCEPTED  # above home
    rel = gcs.wait("GLOBAL_POSITION_INT", lambda m: m.relative_alt > 1700, timeout=15.0)
    assert rel.relative_alt < 2600
    gcs.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_IN_AIR, timeout=5.0)

    # offboard / guided trajectory: stream first, then switch (PX4 refuses Offboard without a stream)
    errors: list[float] = []
    if identity == Identity.PX4:
        assert gcs.command(M.MAV_CMD_DO_SET_MODE, 1, 6, 0) == M.MAV_RESULT_DENIED  # no stream yet
        stream_offboard(gcs, 0.5, 2.0, [])
        assert gcs.command(M.MAV_CMD_DO_SET_MODE, 1, 6, 0) == M.MAV_RESULT_ACCEPTED  # MAVSDK: main 6
    track: list = []
    stream_offboard(gcs, 12.6, 2.0, errors, track=track)  # one full circle (4 pi / 1 rad/s)
    print(f"offboard tracking error median {np.median(errors):.3f} m, max {max(errors):.3f} m")
    # the vehicle follows the 2 m circle (accuracy is the controller's business, not the link's)
    assert errors and float(np.median(errors)) < 0.4, (np.median(errors), max(errors))
    track = np.array(track)
    assert np.ptp(track[:, 0]) > 1.7 and np.ptp(track[:, 1]) > 1.7
    if identity == Identity.PX4:
        assert fm.mode == Mode.OFFBOARD
        hold = custom_mode(identity, Mode.HOLD)
        t_stop = time.monotonic()
        gcs.wait("HEARTBEAT", lambda m: m.custom_mode == hold, timeout=4.0)  # COM_OF_LOSS_T -> Hold
        assert time.monotonic() - t_stop >= fm.settings.offboard_loss_timeout_s - 0.2
        assert gcs.command(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    else:
        time.sleep(1.5)  # GUIDED holds the last position target: still in GUIDED
        assert fm.mode == Mode.GUIDED
        assert gcs.command(M.MAV_CMD_DO_SET_MODE, 1, 9) == M.MAV_RESULT_ACCEPTED  # LAND
    gcs.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_ON_GROUND, timeout=20.0)
    gcs.wait("HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, timeout=6.0)
    texts = [m.text for _, m in gcs.log if m.get_type() == "STATUSTEXT"]
    assert "Landing detected" in texts and "Disarmed after landing" in texts


@pytest.mark.parametrize("identity", [Identity.PX4, Identity.ARDUPILOT])
def test_qgc_connect_then_arm_takeoff_offboard_land_disarm(sim, identity):
    vehicle, backend, gcs = sim(identity)
    info = qgc_connect(gcs, identity)
    _fly(gcs, vehicle, identity, info)
    # exactly one ack per command
    acks = [m for _, m in gcs.log if m.get_type() == "COMMAND_ACK"]
    assert len(acks) == vehicle.stats.commands == vehicle.stats.acks
    time.sleep(1.0)  # disarmed on the ground stays there
    assert backend.plant.x[2] == pytest.approx(0.0, abs=0.02)


def test_qgc_go_to_is_do_reposition_as_command_int_and_flies_there_in_hold(sim):
    vehicle, backend, gcs = sim(Identity.PX4)
    home_amsl = gcs.wait("GLOBAL_POSITION_INT").alt / 1000.0
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, -1, 0, 0, math.nan, math.nan, math.nan, home_amsl + 2.0) == 0
    hold = custom_mode(Identity.PX4, Mode.HOLD)
    gcs.wait("HEARTBEAT", lambda m: m.custom_mode == hold, timeout=15.0)  # takeoff complete
    lat, lon, _ = vehicle.geo.global_from_enu([1.0, -1.0, 0.0])
    gcs.send(
        M.MAVLink_command_int_message(
            1,
            1,
            M.MAV_FRAME_GLOBAL_INT,
            M.MAV_CMD_DO_REPOSITION,
            0,
            0,
            -1,
            1,
            0,
            math.nan,
            int(round(lat * 1e7)),
            int(round(lon * 1e7)),
            home_amsl + 2.5,
        )  # fmt: skip
    )
    assert gcs.wait("COMMAND_ACK", lambda m: m.command == M.MAV_CMD_DO_REPOSITION).result == 0
    gcs.wait("LOCAL_POSITION_NED", lambda m: math.dist((m.y, m.x, -m.z), (1.0, -1.0, 2.5)) < 0.3, timeout=20.0)
    assert vehicle.manager.mode == Mode.HOLD
    assert gcs.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH) == M.MAV_RESULT_ACCEPTED
    rtl = custom_mode(Identity.PX4, Mode.RTL)
    gcs.wait("HEARTBEAT", lambda m: m.custom_mode == rtl)
