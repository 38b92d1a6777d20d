"""MAVLink pieces of the robustness suite: a live plant + gateway pair serving MAVLink (the ``sitl``
scenario in real time, PX4 identity, one ``udpout`` link to the test's GCS port, .tlog and ground truth in
tmp_path), a ground station whose receive thread keeps listening while the test floods, a setpoint
streamer, the flight steps every test needs, and the gateway's MAVLink totals read from its log."""

from __future__ import annotations

import math
import re
import signal
import socket
import threading
import time
from contextlib import contextmanager
from pathlib import Path

from _proc_helpers import REPO, Procs, loopback_config

from gateway.mavlink.modes import Identity, Mode, custom_mode
from gateway.mavlink.transport import mavlink as M

from ._rob import Monitor

SITL_SCENARIO = REPO / "qdelay_sitl" / "configs" / "scenarios" / "sitl.toml"
HOLD = custom_mode(Identity.PX4, Mode.HOLD)
OFFBOARD = custom_mode(Identity.PX4, Mode.OFFBOARD)
RTL = custom_mode(Identity.PX4, Mode.RTL)
YAW_NED = math.pi / 2  # the initial heading (ENU yaw 0 = east)
POSITION_ONLY = 2552  # type_mask: position + yaw (MAVSDK's offboard mask)
_TOTALS = re.compile(r"MAVLink stopped: (\d+) messages received, (\d+) sent, (\d+) malformed, (\d+) signature "
                     r"rejected, (\d+) unknown ids, \d+ unauthenticated peers; tlog (\d+|no) records")


class LiveGcs:
    """A ground station on its own UDP socket whose thread receives and logs everything (monotonic time,
    message), so the vehicle's heartbeats are seen while the test thread is busy sending."""

    def __init__(self, sysid: int = 255, compid: int = 190, key: bytes | None = None, link_id: int = 3) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # a big receive buffer: this process runs under the normal scheduler beside a SCHED_FIFO gateway, and
        # on a loaded machine the default (~208 kB) overflowed while it was off the CPU, so an ACK the gateway
        # had sent (its .tlog has it) was dropped by the kernel here (issue 26: "379 acks for 380 commands")
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.mav = M.MAVLink(None, sysid, compid)
        self.mav.robust_parsing = True
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = link_id
            self.mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        self.peer = None
        self.log: list = []
        self.sent = 0
        self._send_lock = threading.Lock()
        self._stop = threading.Event()
        self._rx = M.MAVLink(None, 0, 0)  # the receive thread's own parser
        self._rx.robust_parsing = True
        self._thread = threading.Thread(target=self._run, name="gcs-rx", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65535)
            except (TimeoutError, OSError):
                continue
            self.peer = addr
            t = time.monotonic()
            for m in self._rx.parse_buffer(data) or []:
                if not isinstance(m, M.MAVLink_bad_data):
                    self.log.append((t, m))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()

    def messages(self, type_: str, since: int = 0, cond=lambda m: True) -> list:
        return [(t, m) for t, m in self.log[since:] if m.get_type() == type_ and cond(m)]

    def wait(self, type_: str, cond=lambda m: True, timeout: float = 5.0, since: int | None = None):
        i = len(self.log) if since is None else since
        end = time.monotonic() + timeout
        while True:
            while i < len(self.log):
                _, m = self.log[i]
                i += 1
                if m.get_type() == type_ and cond(m):
                    return m
            if time.monotonic() >= end:
                raise AssertionError(f"no {type_} matching within {timeout} s")
            time.sleep(0.01)

    def pack(self, msg) -> bytes:
        with self._send_lock:
            return msg.pack(self.mav)

    def send(self, msg) -> None:
        self.send_raw(self.pack(msg))

    def send_raw(self, data: bytes) -> None:
        assert self.peer is not None, "no packet from the vehicle yet"
        self.sock.sendto(data, self.peer)
        self.sent += 1

    def command(self, cmd: int, *params: float, timeout: float = 1.0) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        i = len(self.log)
        self.send(M.MAVLink_command_long_message(1, 1, cmd, 0, *p))
        return self.wait("COMMAND_ACK", lambda m: m.command == cmd, timeout, since=i).result

    def set_param(self, name: str, value: float, ptype: int = M.MAV_PARAM_TYPE_REAL32) -> float:
        """PARAM_SET, then the echoed PARAM_VALUE (PX4 bytewise: INT32 values travel as their bytes)."""
        i = len(self.log)
        self.send(M.MAVLink_param_set_message(1, 1, name.encode(), value, ptype))
        pv = self.wait("PARAM_VALUE", lambda m: m.param_id == name, 2.0, since=i)
        return pv.param_value

    def params(self, timeout: float = 8.0) -> dict[str, float]:
        """The full parameter list (PARAM_REQUEST_LIST), name -> value as sent."""
        i = len(self.log)
        self.send(M.MAVLink_param_request_list_message(1, 1))
        first = self.wait("PARAM_VALUE", timeout=3.0, since=i)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            got = {m.param_index: m for _, m in self.messages("PARAM_VALUE", i)}
            if len(got) >= first.param_count:
                return {m.param_id: m.param_value for m in got.values()}
            time.sleep(0.05)
        raise AssertionError(f"parameter list incomplete: {len(got)} of {first.param_count}")

    def heartbeats(self, t0: float = 0.0, t1: float = math.inf) -> list[float]:
        return [t for t, m in self.log if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1
                and t0 <= t <= t1]


def local_setpoint(p_enu, mask: int = POSITION_ONLY, target=(1, 1)):
    """SET_POSITION_TARGET_LOCAL_NED holding ENU position ``p_enu`` [m] at the initial heading."""
    return M.MAVLink_set_position_target_local_ned_message(
        0, target[0], target[1], M.MAV_FRAME_LOCAL_NED, mask, p_enu[1], p_enu[0], -p_enu[2],
        0.0, 0.0, 0.0, 0.0, 0.0, 0.0, YAW_NED, 0.0)  # fmt: skip


class Streamer:
    """Streams a position setpoint at ``rate_hz`` from its own MAVLink packer on the GCS's socket (an
    offboard API's 20 Hz stream); ``target`` can be moved, ``stop()`` ends it and returns the time of the
    last setpoint sent (monotonic)."""

    def __init__(self, gcs: LiveGcs, target_enu, rate_hz: float = 20.0) -> None:
        self.gcs, self.target, self.period = gcs, list(target_enu), 1.0 / rate_hz
        self.mav = M.MAVLink(None, gcs.mav.srcSystem, gcs.mav.srcComponent)
        self.mav.signing = gcs.mav.signing
        self.last_t = math.nan
        self.count = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="setpoints", daemon=True)

    def start(self) -> Streamer:
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            self.gcs.sock.sendto(local_setpoint(self.target).pack(self.mav), self.gcs.peer)
            self.last_t = time.monotonic()
            self.count += 1
            self._stop.wait(self.period)

    def stop(self) -> float:
        self._stop.set()
        self._thread.join(2.0)
        return self.last_t


def sitl_config(tmp: Path, vehicle: str, gcs_port: int, mavlink_config: Path | None = None) -> Path:
    """The GCS session's SITL config (configs/sitl/gcs.toml's settings) on free loopback ports, MAVLink to
    ``gcs_port`` only, .tlog and ground truth in ``tmp``."""
    gw = {"mavlink": "px4", "mavlink_links": [f"udpout:127.0.0.1:{gcs_port}"], "mavlink_tlog": tmp / "mavlink.tlog"}
    if mavlink_config is not None:
        gw["mavlink_config"] = mavlink_config
    return loopback_config(tmp, vehicle, {"sim": {"control_dt_s": 0.004}}, gateway=gw,
                           scenario=str(SITL_SCENARIO), mode="realtime")


@contextmanager
def live_vehicle(tmp: Path, vehicle: str, gcs: LiveGcs, mavlink_config: Path | None = None):
    """(procs, gateway, plant, monitor): gateway and plant started, the GCS has the first heartbeat, a
    passive Zenoh peer watches the command key. Everything is stopped on exit, pass or fail."""
    cfg = sitl_config(tmp, vehicle, gcs.port, mavlink_config)
    with Monitor(cfg, vehicle, split="outer") as mon, Procs(tmp) as procs:
        gw = procs.gateway(cfg)
        plant = procs.plant(cfg)
        plant.wait_for(r"gateway alive", 30)
        gcs.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1, timeout=20.0)
        yield procs, gw, plant, mon


def takeoff(gcs: LiveGcs, height_m: float = 2.0) -> float:
    """PX4 / QGC takeoff (SET_MODE Hold, NAV_TAKEOFF at AMSL, arm) until Hold at ``height_m``; returns the
    home altitude AMSL [m]."""
    gp = gcs.wait("GLOBAL_POSITION_INT", timeout=5.0)
    home_amsl = gp.alt / 1000.0
    gcs.send(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, HOLD))
    gcs.wait("HEARTBEAT", lambda m: m.custom_mode == HOLD, timeout=4.0)
    assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, -1, 0, 0, math.nan, math.nan, math.nan,
                       home_amsl + height_m) == M.MAV_RESULT_ACCEPTED
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    gcs.wait("STATUSTEXT", lambda m: m.text == "Takeoff complete", timeout=20.0)
    gcs.wait("HEARTBEAT", lambda m: m.custom_mode == HOLD and m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 4.0)
    return home_amsl


def enter_offboard(gcs: LiveGcs, streamer: Streamer) -> None:
    if not streamer._thread.is_alive():
        streamer.start()
    time.sleep(0.3)
    assert gcs.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0) == M.MAV_RESULT_ACCEPTED
    gcs.wait("HEARTBEAT", lambda m: m.custom_mode == OFFBOARD, timeout=3.0)


def land(gcs: LiveGcs, timeout_s: float = 25.0) -> None:
    assert gcs.command(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    gcs.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_ON_GROUND, timeout=timeout_s)
    gcs.wait("HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, timeout=8.0)


def stop_pair(gw, plant, timeout_s: float = 10.0) -> tuple[int, int]:
    """SIGTERM both; their exit codes."""
    gw.signal(signal.SIGTERM)
    plant.signal(signal.SIGTERM)
    return gw.wait_exit(timeout_s), plant.wait_exit(timeout_s)


def mavlink_totals(gateway_text: str) -> dict:
    """The totals the gateway logs when its MAVLink side closes."""
    m = _TOTALS.search(gateway_text)
    assert m, f"no MAVLink totals in the gateway log:\n{gateway_text[-3000:]}"
    names = ("received", "sent", "malformed", "signature_rejected", "unknown_ids")
    out = {k: int(v) for k, v in zip(names, m.groups()[:5], strict=True)}
    out["tlog_records"] = None if m.group(6) == "no" else int(m.group(6))
    return out


def rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError(f"no VmRSS for {pid}")


def max_gap(times: list[float], t0: float, t1: float) -> float:
    """Largest interval without a time in ``times`` over [t0, t1] (the window's ends count)."""
    pts = [t0] + sorted(t for t in times if t0 <= t <= t1) + [t1]
    return max(b - a for a, b in zip(pts, pts[1:], strict=False))
