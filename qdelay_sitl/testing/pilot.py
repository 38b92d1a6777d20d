"""A ground station for tests: flies the gateway's MAVLink vehicle with a pymavlink connection the way
QGroundControl / MAVSDK / MAVProxy do, under either identity.

* PX4: arm (COMPONENT_ARM_DISARM), take off (NAV_TAKEOFF, altitude AMSL), then Offboard: setpoints are
  streamed first (PX4 refuses Offboard without a stream) and the mode switched with DO_SET_MODE (main
  mode 6); when the stream stops the vehicle falls back to Hold after COM_OF_LOSS_T; land with NAV_LAND.
* ArduPilot: GUIDED, arm, NAV_TAKEOFF (altitude above home), SET_POSITION_TARGET_LOCAL_NED in GUIDED
  (it holds the last target), land with NAV_LAND.

Setpoints are given in ENU (x east, y north, z up, yaw from +x counter-clockwise) like everything in this
package; the conversion to NED (x north, y east, z down, yaw from north clockwise) happens only here, at
the MAVLink boundary. What is sent is recorded in *sim time* (the newest ground-truth sample's time at
sending) into a ``CommandedPath``, so tracking is scored against what was commanded, in the plant's clock.

The connection is not read in the background: helpers read it while they wait, and ``pump()`` drains it.
``mav.messages`` (pymavlink) keeps the newest message of each type.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence

import numpy as np

from qdelay_sitl.testing.tracking import CommandedPath, constant

# PX4 custom_mode = main << 16 | sub << 24 (px4_custom_mode.hpp); ArduPilot Copter: the mode number
_PX4_MODES = {(3, 0): "Position", (4, 3): "Hold", (4, 2): "Takeoff", (4, 4): "Mission", (4, 5): "RTL",
              (4, 6): "Land", (6, 0): "Offboard"}
_ARDUPILOT_MODES = {3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL", 9: "LAND"}
_PX4_BY_NAME = {v.lower(): k for k, v in _PX4_MODES.items()}
_ARDUPILOT_BY_NAME = {v.lower(): k for k, v in _ARDUPILOT_MODES.items()}

# SET_POSITION_TARGET_LOCAL_NED type_mask bits: ignore vx vy vz (3-5), ax ay az (6-8), yaw rate (11)
MASK_POSITION_YAW = 0b1001_1111_1000
MASK_POSITION_VELOCITY_YAW = 0b1001_1100_0000


def mode_name(identity: str, custom_mode: int) -> str:
    """The mode shown by a HEARTBEAT's ``custom_mode`` (``"Hold"``, ``"Offboard"``, ``"GUIDED"``, ...)."""
    custom_mode = int(custom_mode)
    if identity == "px4":
        main, sub = custom_mode >> 16 & 0xFF, custom_mode >> 24 & 0xFF
        if main == 4 and sub == 0:
            sub = 3
        return _PX4_MODES.get((main, sub if main == 4 else 0), f"px4:{main}/{sub}")
    return _ARDUPILOT_MODES.get(custom_mode, f"ardupilot:{custom_mode}")


def ned_from_enu(p_enu) -> tuple[float, float, float]:
    x, y, z = (float(v) for v in p_enu)
    return y, x, -z


def yaw_ned_from_enu(yaw_enu_rad: float) -> float:
    return math.remainder(math.pi / 2 - float(yaw_enu_rad), 2 * math.pi)


class PilotError(AssertionError):
    """The vehicle did not do what the pilot asked (message says what and what it last saw)."""


class MavlinkPilot:
    """Fly one vehicle over ``conn`` (a ``pymavlink.mavutil`` connection that has seen a HEARTBEAT).

    Args:
        conn: the connection.
        identity: ``"px4"`` | ``"ardupilot"``.
        truth: ``() -> Truth | None``: the newest ground-truth sample (sim time and true position).
        commanded: where sent setpoints are recorded.
        check: called while waiting; raises if a process died (the handle's check).
    """

    def __init__(self, conn, identity: str, truth: Callable, commanded: CommandedPath,
                 check: Callable[[], None] = lambda: None) -> None:
        from pymavlink import mavutil

        self.conn, self.identity, self._truth, self.commanded, self._check = conn, identity, truth, commanded, check
        self.M = mavutil.mavlink  # the dialect module the connection speaks (MAVLink 2, ardupilotmega)
        self.target_system = conn.target_system or 1
        self.target_component = 1
        self.statustexts: list[str] = []
        self._last_hb_sent = -math.inf
        self._boot = time.monotonic()

    # ------------------------------------------------------------------ low level
    @property
    def mav(self):
        return self.conn.mav

    def _heartbeat(self, now: float) -> None:
        if now - self._last_hb_sent >= 1.0:
            self._last_hb_sent = now
            m = self.M
            self.mav.heartbeat_send(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, m.MAV_STATE_ACTIVE)

    def pump(self, duration_s: float = 0.0) -> list:
        """Read everything available for ``duration_s`` [s] (at least once); returns the messages."""
        out = []
        end = time.monotonic() + duration_s
        while True:
            now = time.monotonic()
            self._heartbeat(now)
            m = self.conn.recv_match(blocking=True, timeout=max(0.0, min(0.05, end - now)) or 0.001)
            while m is not None:
                if m.get_type() == "STATUSTEXT":
                    self.statustexts.append(m.text)
                if m.get_type() != "BAD_DATA":
                    out.append(m)
                m = self.conn.recv_match(blocking=False)
            if time.monotonic() >= end:
                return out

    def latest(self, type_: str):
        return self.conn.messages.get(type_)

    def wait_message(self, type_: str, cond=lambda m: True, timeout_s: float = 5.0, what: str | None = None):
        """The first ``type_`` message (from now) for which ``cond`` holds; ``PilotError`` after ``timeout_s``."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for m in self.pump(0.05):
                if m.get_type() == type_ and cond(m):
                    return m
            self._check()
        raise PilotError(f"no {what or type_} within {timeout_s} s (last {type_}: {self.latest(type_)}; "
                         f"status texts: {self.statustexts[-5:]})")

    def command(self, cmd: int, *params: float, timeout_s: float = 3.0) -> int:
        """COMMAND_LONG; returns the COMMAND_ACK result (re-sent once a second until acknowledged)."""
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.mav.command_long_send(self.target_system, self.target_component, cmd, 0, *p)
            try:
                ack = self.wait_message("COMMAND_ACK", lambda m: m.command == cmd, min(1.0, end - time.monotonic()))
                return int(ack.result)
            except PilotError:
                continue
        raise PilotError(f"no COMMAND_ACK for command {cmd} within {timeout_s} s (status: {self.statustexts[-5:]})")

    def require(self, cmd: int, *params: float, what: str, timeout_s: float = 3.0) -> None:
        r = self.command(cmd, *params, timeout_s=timeout_s)
        if r != self.M.MAV_RESULT_ACCEPTED:
            raise PilotError(f"{what} refused (MAV_RESULT {r}); vehicle said: {self.statustexts[-3:]}")

    # ------------------------------------------------------------------ state
    def heartbeat(self, timeout_s: float = 3.0):
        return self.wait_message("HEARTBEAT", lambda m: m.get_srcComponent() == 1, timeout_s)

    @property
    def mode(self) -> str:
        hb = self.heartbeat()
        return mode_name(self.identity, hb.custom_mode)

    @property
    def armed(self) -> bool:
        return bool(self.heartbeat().base_mode & self.M.MAV_MODE_FLAG_SAFETY_ARMED)

    def wait_mode(self, name: str, timeout_s: float = 10.0) -> None:
        """Wait for a HEARTBEAT in mode ``name`` (case-insensitive, e.g. ``"Hold"``, ``"GUIDED"``)."""
        want = name.lower()
        self.wait_message("HEARTBEAT", lambda m: m.get_srcComponent() == 1
                          and mode_name(self.identity, m.custom_mode).lower() == want, timeout_s, f"mode {name}")

    def wait_armed(self, armed: bool = True, timeout_s: float = 5.0) -> None:
        flag = self.M.MAV_MODE_FLAG_SAFETY_ARMED
        self.wait_message("HEARTBEAT", lambda m: m.get_srcComponent() == 1 and bool(m.base_mode & flag) == armed,
                          timeout_s, "armed" if armed else "disarmed")

    def wait_landed(self, timeout_s: float = 30.0, disarmed: bool = True) -> None:
        """Wait for EXTENDED_SYS_STATE landed_state ON_GROUND (and, by default, the auto-disarm)."""
        on_ground = self.M.MAV_LANDED_STATE_ON_GROUND
        end = time.monotonic() + timeout_s
        self.wait_message("EXTENDED_SYS_STATE", lambda m: m.landed_state == on_ground, timeout_s, "landed")
        if disarmed:
            self.wait_armed(False, max(0.5, end - time.monotonic()))

    def set_mode(self, name: str, timeout_s: float = 5.0) -> None:
        """DO_SET_MODE to ``name`` and wait until the HEARTBEAT shows it."""
        key = name.lower()
        if self.identity == "px4":
            if key not in _PX4_BY_NAME:
                raise ValueError(f"PX4 modes: {sorted(_PX4_MODES.values())}, got {name!r}")
            main, sub = _PX4_BY_NAME[key]
            self.require(self.M.MAV_CMD_DO_SET_MODE, 1, main, sub, what=f"mode {name}")
        else:
            if key not in _ARDUPILOT_BY_NAME:
                raise ValueError(f"ArduPilot modes: {sorted(_ARDUPILOT_MODES.values())}, got {name!r}")
            self.require(self.M.MAV_CMD_DO_SET_MODE, 1, _ARDUPILOT_BY_NAME[key], what=f"mode {name}")
        self.wait_mode(name, timeout_s)

    # ------------------------------------------------------------------ flying
    def arm(self, timeout_s: float = 10.0) -> None:
        """Arm (ArduPilot: in GUIDED, where it takes off and follows position targets)."""
        end = time.monotonic() + timeout_s
        if self.identity == "ardupilot" and self.mode != "GUIDED":
            self.set_mode("GUIDED")
        # pre-arm checks need a fresh state: retry until the vehicle accepts or time runs out
        m = self.M
        while True:
            r = self.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout_s=max(1.0, end - time.monotonic()))
            if r == m.MAV_RESULT_ACCEPTED:
                break
            if time.monotonic() >= end:
                raise PilotError(f"arming refused (MAV_RESULT {r}); vehicle said: {self.statustexts[-3:]}")
            self.pump(0.3)
        self.wait_armed(True, max(1.0, end - time.monotonic()))

    def home_amsl_m(self, timeout_s: float = 5.0) -> float:
        g = self.wait_message("GLOBAL_POSITION_INT", timeout_s=timeout_s)
        return (g.alt - g.relative_alt) / 1000.0

    def takeoff(self, alt_m: float, timeout_s: float = 30.0, tolerance_m: float = 0.25) -> None:
        """Take off to ``alt_m`` above home [m] and wait until the true height is within ``tolerance_m``
        (PX4: and the vehicle is back in Hold, as PX4 does when a takeoff completes)."""
        if not (math.isfinite(alt_m) and alt_m > 0):
            raise ValueError(f"takeoff altitude must be a positive number of metres, got {alt_m!r}")
        m = self.M
        end = time.monotonic() + timeout_s
        if self.identity == "px4":
            nan = math.nan
            self.require(m.MAV_CMD_NAV_TAKEOFF, -1, 0, 0, nan, nan, nan, self.home_amsl_m() + alt_m, what="takeoff")
        else:
            self.require(m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m, what="takeoff")
        self._wait_truth(lambda tr: abs(tr.p_enu_m[2] - alt_m) < tolerance_m, end, f"height {alt_m} m")
        if self.identity == "px4":
            self.wait_mode("Hold", max(1.0, end - time.monotonic()))

    def land(self) -> None:
        """NAV_LAND (returns once accepted; ``wait_landed`` waits for the touchdown)."""
        self.require(self.M.MAV_CMD_NAV_LAND, what="land")

    def _wait_truth(self, pred, end: float, what: str) -> None:
        while True:
            tr = self._truth()
            if tr is not None and pred(tr):
                return
            if time.monotonic() >= end:
                raise PilotError(f"no {what} by ground truth (last: {None if tr is None else tr.p_enu_m})")
            self.pump(0.05)
            self._check()

    def _sim_time(self) -> float:
        tr = self._truth()
        return math.nan if tr is None else tr.t_s

    def send_setpoint(self, p_enu, yaw_enu_rad: float, v_enu=None) -> None:
        """One SET_POSITION_TARGET_LOCAL_NED (position + yaw, and velocity feed-forward when given)."""
        m = self.M
        x, y, z = ned_from_enu(p_enu)
        vx, vy, vz = ned_from_enu(v_enu) if v_enu is not None else (0.0, 0.0, 0.0)
        mask = MASK_POSITION_YAW if v_enu is None else MASK_POSITION_VELOCITY_YAW
        t_ms = int((time.monotonic() - self._boot) * 1000) & 0xFFFFFFFF
        self.mav.set_position_target_local_ned_send(t_ms, self.target_system, self.target_component,
                                                    m.MAV_FRAME_LOCAL_NED, mask, x, y, z, vx, vy, vz,
                                                    0.0, 0.0, 0.0, yaw_ned_from_enu(yaw_enu_rad), 0.0)

    def _enter_setpoint_mode(self, first, rate_hz: float) -> None:
        """PX4: stream ``first`` for 0.5 s, then Offboard. ArduPilot: GUIDED (targets are taken at once)."""
        if self.identity == "px4":
            if self.mode != "Offboard":
                for _ in range(max(3, int(0.5 * rate_hz))):
                    self.send_setpoint(*first)
                    self.pump(1.0 / rate_hz)
                self.set_mode("Offboard")
        elif self.mode != "GUIDED":
            self.set_mode("GUIDED")

    def fly_setpoints(self, setpoints: Sequence[Sequence[float]], hold_last_s: float = 5.0,
                      rate_hz: float = 20.0) -> None:
        """Fly ``[(t, x, y, z, yaw), ...]`` (ENU [m], yaw [rad]): setpoint i from ``t_i`` [s after the
        start] until ``t_{i+1}``, the last one for ``hold_last_s``; streamed at ``rate_hz``."""
        sps = [tuple(float(v) for v in sp) for sp in setpoints]
        if not sps or any(len(sp) != 5 for sp in sps):
            raise ValueError("setpoints must be a non-empty list of (t, x, y, z, yaw)")
        if any(not all(math.isfinite(v) for v in sp) for sp in sps):
            raise ValueError(f"setpoints must be finite, got {setpoints!r}")
        ts = [sp[0] for sp in sps]
        if ts[0] != 0.0 or any(b <= a for a, b in zip(ts, ts[1:], strict=False)):
            raise ValueError(f"setpoint times must start at 0 and increase, got {ts}")
        ends = ts[1:] + [ts[-1] + hold_last_s]
        self._enter_setpoint_mode((sps[0][1:4], sps[0][4]), rate_hz)
        t0 = time.monotonic()
        for (t_i, x, y, z, yaw), t_end in zip(sps, ends, strict=True):
            sim0 = self._sim_time()
            self._stream(lambda _t, p=(x, y, z), yaw=yaw: (p, yaw, None), t0 + t_i, t0 + t_end, rate_hz)
            sim1 = self._sim_time()
            self.commanded.add(sim0, sim1, constant((x, y, z)), label=f"setpoint ({x}, {y}, {z})")
        self.commanded.source = "setpoints"

    def fly_trajectory(self, fn: Callable[[float], Sequence[float]], duration_s: float, rate_hz: float = 20.0,
                       feedforward: bool = True) -> None:
        """Fly ``fn(t) -> (x, y, z, yaw)`` (ENU [m], [rad]; ``t`` [s] from the start) for ``duration_s``,
        streamed at ``rate_hz``, with velocity feed-forward from central differences of ``fn``."""
        def ref(t: float):
            x, y, z, yaw = (float(v) for v in fn(t))
            v = None
            if feedforward:
                h = 1e-3
                a, b = np.asarray(fn(t + h)[:3], float), np.asarray(fn(max(0.0, t - h))[:3], float)
                v = (a - b) / (t + h - max(0.0, t - h))
            return (x, y, z), yaw, v

        p0, yaw0, v0 = ref(0.0)
        self._enter_setpoint_mode((p0, yaw0, v0), rate_hz)
        t_sim, p_sent = [], []
        t0 = time.monotonic()
        self._stream(ref, t0, t0 + duration_s, rate_hz, record=(t_sim, p_sent))
        if len(t_sim) >= 2:
            ts, ps = np.asarray(t_sim), np.asarray(p_sent)

            def interp(t: np.ndarray, ts=ts, ps=ps) -> np.ndarray:
                return np.stack([np.interp(t, ts, ps[:, i]) for i in range(3)], axis=-1)

            self.commanded.add(float(ts[0]), float(ts[-1]), interp, label="trajectory")
        self.commanded.source = "trajectory"

    def _stream(self, ref, start: float, end: float, rate_hz: float, record=None) -> None:
        period = 1.0 / rate_hz
        nxt = max(start, time.monotonic())
        while True:
            now = time.monotonic()
            if now >= end:
                return
            p, yaw, v = ref(now - start)
            self.send_setpoint(p, yaw, v)
            if record is not None:
                t_sim = self._sim_time()
                if math.isfinite(t_sim):
                    record[0].append(t_sim)
                    record[1].append(p)
            nxt += period
            self.pump(max(0.0, min(nxt, end) - time.monotonic()))
            self._check()
