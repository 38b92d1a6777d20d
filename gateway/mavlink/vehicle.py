"""The MAVLink vehicle (thin shell): endpoints, protocols and telemetry around the pure flight manager.

Drive it from the gateway loop with ``vehicle.poll(now_s)`` (non-blocking: drains every link, handles
the messages, gives the backend this tick's ``Reference`` through ``apply_reference``, sends due
telemetry) or let it run its own thread (``start()`` / ``stop()``). ``close()`` flushes the .tlog and
closes the sockets.

Protocol rules implemented (from the clients' sources, ``mavlink-clients.md``):

- HEARTBEAT from component 1 (MAV_TYPE_QUADROTOR, PX4 or ArduPilot autopilot, CUSTOM_MODE_ENABLED,
  armed bit, custom_mode of the mode the vehicle is actually in) at its stream rate (1 Hz default).
- Exactly one COMMAND_ACK for every COMMAND_LONG / COMMAND_INT addressed to us (target system ours or
  0, target component 1 or 0), sent on the link it came from, whatever happens in the handler.
- Parameters: PARAM_REQUEST_LIST streams every PARAM_VALUE (paced per poll), PARAM_REQUEST_READ by
  name or index, PARAM_SET validated and echoed (the current value when refused, with a STATUSTEXT).
- Missions: MISSION_REQUEST_LIST / MISSION_COUNT / MISSION_REQUEST(_INT) / MISSION_ITEM(_INT) /
  MISSION_ACK / MISSION_CLEAR_ALL for mission, fence and rally; a mission of takeoff, waypoint,
  land and RTL items is flown in AUTO.MISSION (PX4) / AUTO (ArduPilot; item 0 is home there).
- Setpoints: SET_POSITION_TARGET_LOCAL_NED (LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED)
  and SET_POSITION_TARGET_GLOBAL_INT, type_mask honoured; converted to ENU in ``frames.py``.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from gateway.mavlink import frames
from gateway.mavlink.backend import BackendSnapshot, VehicleBackend
from gateway.mavlink.config import MavlinkConfig
from gateway.mavlink.extra_messages import MAVLink_protocol_version_message
from gateway.mavlink.flight import (
    ACCEPTED,
    DENIED,
    FAILED,
    SEV_INFO,
    SEV_WARNING,
    UNSUPPORTED,
    FlightManager,
    Health,
    MissionItem,
    Outcome,
    Setpoint,
)
from gateway.mavlink.modes import Identity, Mode, custom_mode, mode_from_ardupilot, mode_from_custom, mode_from_px4
from gateway.mavlink.params import (
    MAV_PARAM_TYPE_INT32,
    ParamError,
    ParamStore,
    bind_controller,
    bind_flight_settings,
    decode_value,
    encode_value,
)
from gateway.mavlink.telemetry import DATA_STREAM_GROUPS, STREAMS, Telemetry
from gateway.mavlink.transport import Link, TlogWriter
from gateway.mavlink.transport import mavlink as M
from qdelay_sitl.config import ConfigError
from qdelay_sitl.model.rotations import yaw_enu_of_state

log = logging.getLogger(__name__)

FORCE_MAGIC = 21196  # param2 of ARM_DISARM that forces arming / disarming
PARAMS_PER_POLL = 40
MISSION_RETRY_S = 0.5
MISSION_RETRIES = 6
REJECT_TEXT_PERIOD_S = 2.0
GLOBAL_FRAMES_AMSL = (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT)
GLOBAL_FRAMES_REL = (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
LOCAL_FRAMES = (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED)


@dataclass
class _Upload:
    link: Link
    peer: object
    sysid: int
    compid: int
    mission_type: int
    items: list
    next_seq: int = 0
    last_t: float = 0.0
    retries: int = 0


@dataclass
class VehicleStats:
    """Counters for tests, benchmarks and logs."""

    commands: int = 0
    acks: int = 0
    setpoints: int = 0
    setpoints_rejected: int = 0
    params_sent: int = 0
    polls: int = 0
    by_command: dict[int, int] = field(default_factory=dict)


class MavlinkVehicle:
    """One simulated vehicle on MAVLink. See the module docstring for the protocol rules.

    Args:
        cfg: MAVLink configuration (identity, sysid, links, home, signing, tlog, rates, params).
        backend: the rest of the gateway (``VehicleBackend``).
        clock: gateway clock [s] (monotonic) used when ``poll`` is called without a time.
    """

    def __init__(self, cfg: MavlinkConfig, backend: VehicleBackend, clock=time.monotonic) -> None:
        self.cfg = cfg
        self.backend = backend
        self.clock = clock
        self.identity = Identity(cfg.identity)
        self.sysid = cfg.sysid
        self.manager = FlightManager(self.identity)
        self.geo = frames.GeoReference(cfg.home_lat_deg, cfg.home_lon_deg, cfg.home_alt_m, cfg.geo_method)
        self.params = ParamStore()
        bind_flight_settings(self.params, self.manager)
        if backend.controller_config() is not None:
            bind_controller(self.params, backend.controller_config, backend.set_controller_config)
        for name, value in cfg.params.items():
            try:
                self.params.set(name, value)
            except ParamError as exc:
                raise ConfigError(cfg.source, f"params.{name}", str(exc)) from None
        self.bytewise = self.identity == Identity.PX4
        self.stats = VehicleStats()
        self.tlog = TlogWriter(cfg.tlog_path) if cfg.tlog_path else None
        self.links: list[Link] = []
        try:
            for i, url in enumerate(cfg.links):
                self.links.append(
                    Link(url, self.sysid, 1, cfg.signing_key, cfg.signing_required, link_id=i, tlog=self.tlog)
                )
        except OSError:
            self.close()
            raise
        self._default_interval = {
            STREAMS[name]: (1.0 / hz if hz > 0 else math.inf) for name, hz in cfg.rates_hz.items()
        }
        self._sched: dict[int, dict[int, list[float]]] = {}
        self._param_queue: dict[int, deque] = {id(link): deque() for link in self.links}
        self._missions: dict[int, list] = {0: [], 1: [], 2: []}
        self._uploads: dict[int, _Upload] = {}
        self._reject_texts: dict[str, float] = {}
        self._reached_sent = 0
        self._boot_s = clock()
        self._last_snap: BackendSnapshot | None = None
        self._health = Health(False, False)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        for link in self.links:
            self._sched[id(link)] = {mid: [iv, self._boot_s] for mid, iv in self._default_interval.items()}

    # ================================================================== driving
    def poll(self, now_s: float | None = None):
        """One non-blocking step at gateway time ``now_s`` [s] on the backend's ``snapshot``; the
        reference goes to ``backend.apply_reference`` and is returned (None: motors off)."""
        now = self.clock() if now_s is None else now_s
        with self._lock:
            return self._tick(now, self.backend.snapshot(now), self.backend.apply_reference)

    def tick(self, now_s: float, snap: BackendSnapshot | None):
        """One non-blocking step at gateway time ``now_s`` [s] on the state sample just arrived
        (``snap``): MAVLink in/out and this tick's reference, returned to the caller (None: motors off,
        i.e. disarmed or landed waiting to disarm). The backend is not asked for a snapshot, nor told
        the reference."""
        with self._lock:
            return self._tick(now_s, snap)

    def _tick(self, now: float, snap: BackendSnapshot | None, apply=None):
        """``poll`` / ``tick`` under the lock: health, MAVLink in, the flight manager's reference (to
        ``apply(now, ref)`` if given, before anything is sent), MAVLink out."""
        self.stats.polls += 1
        self._last_snap = snap
        if snap is None:
            self._health = Health(False, False)
        else:
            self._health = Health(bool(snap.plant_alive), snap.state_age_s <= self.cfg.state_timeout_s)
        for link in self.links:
            for peer, msg in link.receive():
                self._handle(link, peer, msg, now)
        x = None if snap is None else snap.x
        ref = None
        if x is not None and np.all(np.isfinite(x)):
            ref = self.manager.reference(now, x, self._health)
        elif self.manager.armed:
            ref = self.manager.reference(now, self.manager._last_x, Health(self._health.plant_alive, False))
        if apply is not None:
            apply(now, ref)
        self._after_tick(now)
        return ref

    def start(self, rate_hz: float = 200.0) -> None:
        """Run ``poll`` in a background thread at ``rate_hz`` (waits on the sockets in between)."""
        import select

        if self._thread is not None:
            return
        self._stop.clear()
        period = 1.0 / rate_hz

        def run() -> None:
            while not self._stop.is_set():
                t0 = self.clock()
                try:
                    self.poll(t0)
                except Exception:  # the vehicle must keep running; log with traceback once per kind
                    log.exception("MAVLink poll failed")
                wait = period - (self.clock() - t0)
                if wait > 0:
                    try:
                        select.select(self.links, [], [], wait)
                    except (OSError, ValueError):
                        time.sleep(wait)

        self._thread = threading.Thread(target=run, name="mavlink-vehicle", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        if self._thread is not None:
            self._stop.set()
            self._thread.join(timeout=2.0)
            self._thread = None

    def close(self) -> None:
        """Stop the thread, close the sockets, flush the .tlog."""
        self.stop()
        if self.links:  # once: the totals a GCS session's tlog and robustness checks compare against
            st = [link.stats for link in self.links]
            log.info("MAVLink stopped: %d messages received, %d sent, %d malformed, %d signature rejected, "
                     "%d unknown ids, %d unauthenticated peers; tlog %s records", sum(s.rx_messages for s in st),
                     sum(s.tx_messages for s in st), sum(s.malformed for s in st),
                     sum(s.signature_rejected for s in st), sum(s.unknown_ids for s in st),
                     sum(s.unauthenticated_peers for s in st),
                     "no" if self.tlog is None else self.tlog.count)
        for link in self.links:
            link.close()
        self.links = []
        if self.tlog is not None:
            self.tlog.close()

    def __enter__(self) -> MavlinkVehicle:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def malformed(self) -> int:
        return sum(link.stats.malformed for link in self.links)

    @property
    def signature_rejected(self) -> int:
        return sum(link.stats.signature_rejected for link in self.links)

    @property
    def unauthenticated_peers(self) -> int:
        """Addresses that sent only unsigned or wrong-key MAVLink while signing is required."""
        return sum(link.stats.unauthenticated_peers for link in self.links)

    # ================================================================== outgoing helpers
    def _send_all(self, msg) -> None:
        for link in self.links:
            link.send(msg)

    def statustext(self, severity: int, text: str) -> None:
        """STATUSTEXT to every link (text cut to 50 characters)."""
        self._send_all(M.MAVLink_statustext_message(severity, text[:50].encode(), 0, 0))

    def _reject_text(self, now: float, text: str) -> None:
        """A rejection reason as STATUSTEXT and log, at most once per ``REJECT_TEXT_PERIOD_S`` per text."""
        last = self._reject_texts.get(text)
        if last is not None and now - last < REJECT_TEXT_PERIOD_S:
            return
        if last is None:
            log.warning("MAVLink: %s", text)
        self._reject_texts[text] = now
        self.statustext(SEV_WARNING, text)

    def _telemetry(self, now: float) -> Telemetry:
        return Telemetry(
            self._last_snap,
            self.manager,
            self.geo,
            self.identity,
            self._boot_s,
            now,
            self._health.ok,
            custom_mode(self.identity, self.manager.mode),
        )

    def _after_tick(self, now: float) -> None:
        for sev, text in self.manager.drain_events():
            self.statustext(sev, text)
        fm = self.manager
        while self._reached_sent < len(fm.mission_reached):
            seq = fm.mission_reached[self._reached_sent] + self._mission_offset()
            self._send_all(M.MAVLink_mission_item_reached_message(seq))
            self._reached_sent += 1
        for link in self.links:
            q = self._param_queue[id(link)]
            for _ in range(min(PARAMS_PER_POLL, len(q))):
                self._send_param(link, q.popleft())
        for key, up in list(self._uploads.items()):
            if now - up.last_t > MISSION_RETRY_S:
                if up.retries >= MISSION_RETRIES:
                    del self._uploads[key]
                    self._mission_ack(up.link, up.peer, up.sysid, up.compid, up.mission_type, 15)  # CANCELLED
                else:
                    up.retries += 1
                    self._request_item(up, now)
        tele = None
        for link in self.links:
            sched = self._sched[id(link)]
            for mid, slot in sched.items():
                if slot[0] == math.inf or now < slot[1]:
                    continue
                slot[1] = max(slot[1] + slot[0], now)
                if tele is None:
                    tele = self._telemetry(now)
                for msg in tele.build(mid):
                    link.send(msg)

    # ================================================================== dispatch
    def _for_us(self, target_system: int, target_component: int | None = None) -> bool:
        if target_system not in (0, self.sysid):
            return False
        return target_component is None or target_component in (0, 1)

    def _handle(self, link: Link, peer, msg, now: float) -> None:
        t = msg.get_type()
        try:
            handler = _HANDLERS.get(t)
            if handler is not None:
                handler(self, link, peer, msg, now)
        except Exception:
            log.exception("MAVLink: handling %s failed", t)  # a command's ack was sent by _on_command's finally

    # ------------------------------------------------------------------ commands
    def _on_command(self, link: Link, peer, msg, now: float) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        is_int = msg.get_type() == "COMMAND_INT"
        self.stats.commands += 1
        self.stats.by_command[msg.command] = self.stats.by_command.get(msg.command, 0) + 1
        outcome = Outcome(FAILED, "")
        after: list = []
        try:
            outcome = self._command(link, msg, is_int, now, after)
        except Exception as exc:
            log.exception("MAVLink: command %d failed", msg.command)
            outcome = Outcome(FAILED, f"Command {msg.command} failed: {exc}")
        finally:
            src = msg.get_srcSystem(), msg.get_srcComponent()
            link.send(M.MAVLink_command_ack_message(msg.command, outcome.result, 0, 0, src[0], src[1]), peer)
            self.stats.acks += 1
        if outcome.text:
            self.statustext(SEV_INFO if outcome.accepted else SEV_WARNING, outcome.text)
        for m in after:
            link.send(m, peer)

    def _cmd_params(self, msg, is_int: bool) -> tuple[float, ...]:
        """(p1..p7) with p5/p6 as degrees for global COMMAND_INT frames."""
        if not is_int:
            return (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        if msg.frame in GLOBAL_FRAMES_AMSL + GLOBAL_FRAMES_REL:
            return (msg.param1, msg.param2, msg.param3, msg.param4, msg.x / 1e7, msg.y / 1e7, msg.z)
        return (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)

    def _x(self) -> np.ndarray | None:
        s = self._last_snap
        if s is None or not np.all(np.isfinite(s.x)):
            return None
        return s.x

    def _home_amsl(self) -> float:
        return self.geo.global_from_enu(self.manager.home_enu)[2]

    def _command(self, link: Link, msg, is_int: bool, now: float, after: list) -> Outcome:
        c = msg.command
        p = self._cmd_params(msg, is_int)
        fm = self.manager
        x = self._x()
        if c == M.MAV_CMD_COMPONENT_ARM_DISARM:
            force = _int(p[1]) == FORCE_MAGIC
            if p[0] >= 0.5:
                if x is None:
                    return Outcome(DENIED, "Arming denied: no vehicle state")
                return fm.arm(now, x, self._health, force)
            return fm.disarm(now, force)
        if c == M.MAV_CMD_NAV_TAKEOFF:
            if x is None:
                return Outcome(DENIED, "Takeoff denied: no vehicle state")
            return fm.takeoff(now, x, self._health, self._takeoff_height(msg, p, is_int))
        if c == M.MAV_CMD_NAV_LAND:
            return fm.land(now, x)
        if c == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return fm.rtl(now, x)
        if c == M.MAV_CMD_DO_SET_MODE:
            return fm.set_mode(now, x, self._mode_from_command(p))
        if c == M.MAV_CMD_DO_REPOSITION:
            return self._reposition(msg, p, is_int, now, x)
        if c == M.MAV_CMD_MISSION_START:
            return fm.set_mode(now, x, Mode.MISSION)
        if c in (M.MAV_CMD_NAV_LOITER_UNLIM,) or (c == M.MAV_CMD_DO_PAUSE_CONTINUE and p[0] < 0.5):
            return fm.set_mode(now, x, Mode.HOLD if self.identity == Identity.PX4 else Mode.LOITER)
        if c == M.MAV_CMD_DO_CHANGE_SPEED:
            if not (math.isfinite(p[1]) and p[1] > 0):
                return Outcome(ACCEPTED)  # -1: no change
            try:
                self.params.set("MPC_XY_VEL_MAX", float(p[1]))
            except ParamError as exc:
                return Outcome(DENIED, str(exc)[:50])
            return Outcome(ACCEPTED)
        if c == M.MAV_CMD_DO_SET_HOME:
            return self._set_home(p, x)
        if c == M.MAV_CMD_REQUEST_MESSAGE:
            return self._request_message(_int(p[0], -1), now, after)
        if c == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return self._request_message(148, now, after)
        if c == M.MAV_CMD_REQUEST_PROTOCOL_VERSION:
            return self._request_message(300, now, after)
        if c == M.MAV_CMD_GET_HOME_POSITION:
            return self._request_message(242, now, after)
        if c == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(link, _int(p[0], -1), p[1], now)
        if c == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = _int(p[0], -1)
            slot = self._sched[id(link)].get(mid)
            iv = -1 if slot is None or slot[0] == math.inf else int(slot[0] * 1e6)
            after.append(M.MAVLink_message_interval_message(mid, iv if Telemetry.supports(mid) else 0))
            return Outcome(ACCEPTED)
        if c == M.MAV_CMD_RUN_PREARM_CHECKS:
            return Outcome(ACCEPTED)
        return Outcome(UNSUPPORTED)

    def _takeoff_height(self, msg, p, is_int: bool) -> float | None:
        """Height above home [m] for NAV_TAKEOFF, by identity and frame (None: MIS_TAKEOFF_ALT)."""
        alt = p[6]
        if not math.isfinite(alt):
            return None  # MAVSDK (PX4) sends NaN: use MIS_TAKEOFF_ALT
        if self.identity == Identity.ARDUPILOT:
            return float(alt)  # ArduPilot / MAVProxy: height above home
        if is_int and msg.frame in GLOBAL_FRAMES_REL:
            return float(alt)
        return float(alt) - self._home_amsl()  # PX4 / QGC: AMSL

    def _mode_from_command(self, p) -> Mode | None:
        if self.identity == Identity.ARDUPILOT:
            return mode_from_ardupilot(_int(p[1], -1))
        if not _int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return None
        return mode_from_px4(_int(p[1], -1), _int(p[2]))

    def _reposition(self, msg, p, is_int: bool, now: float, x) -> Outcome:
        if x is None:
            return Outcome(DENIED, "Reposition denied: no vehicle state")
        lat, lon, alt = p[4], p[5], p[6]
        cur_lat, cur_lon, cur_alt = self.geo.global_from_enu(x[0:3])
        if is_int and msg.frame in GLOBAL_FRAMES_REL and math.isfinite(alt):
            alt = alt + self._home_amsl()
        if is_int and (msg.x == 0 and msg.y == 0):
            lat = lon = math.nan
        lat = lat if math.isfinite(lat) else cur_lat
        lon = lon if math.isfinite(lon) else cur_lon
        alt = alt if math.isfinite(alt) else cur_alt
        target = self.geo.enu_from_global(lat, lon, alt)
        yaw = None if not math.isfinite(p[3]) else frames.yaw_enu_from_ned(math.radians(p[3]))
        change_mode = bool(_int(p[1]) & 1)
        return self.manager.reposition(now, x, target, yaw, change_mode or self.identity == Identity.PX4)

    def _set_home(self, p, x) -> Outcome:
        if p[0] >= 0.5:
            if x is None:
                return Outcome(DENIED, "Set home denied: no vehicle state")
            self.manager.home_enu = np.array(x[0:3], dtype=float)
        else:
            lat, lon, alt = p[4], p[5], p[6]
            # finite is not enough: a place on Earth (alt as the config's [home] range), else home jumps
            if not (abs(lat) <= 90.0 and abs(lon) <= 180.0 and -500.0 <= alt <= 9000.0):
                return Outcome(DENIED, "Set home denied: bad position")
            self.manager.home_enu = self.geo.enu_from_global(p[4], p[5], p[6])
        self.manager.home_set = True
        return Outcome(ACCEPTED)

    def _request_message(self, mid: int, now: float, after: list) -> Outcome:
        if mid == 148:
            after.append(self._autopilot_version())
        elif mid == 300:
            after.append(MAVLink_protocol_version_message(200, 100, 200, [0] * 8, [0] * 8))
        elif Telemetry.supports(mid):
            msgs = self._telemetry(now).build(mid)
            if not msgs:
                return Outcome(FAILED)  # e.g. no vehicle state yet
            after.extend(msgs)
        else:
            return Outcome(UNSUPPORTED)
        return Outcome(ACCEPTED)

    def _set_interval(self, link: Link, mid: int, interval_us: float, now: float) -> Outcome:
        if not Telemetry.supports(mid) or not math.isfinite(interval_us):
            return Outcome(UNSUPPORTED)
        sched = self._sched[id(link)]
        if interval_us < 0:
            iv = math.inf
        elif interval_us == 0:
            iv = self._default_interval.get(mid, math.inf)
        else:
            iv = max(interval_us * 1e-6, 0.002)
        sched[mid] = [iv, now]
        return Outcome(ACCEPTED)

    def _autopilot_version(self):
        caps = (
            M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
            | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
            | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
            | M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
            | (
                M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                if self.bytewise
                else M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
            )
        )
        major, minor = (1, 15) if self.identity == Identity.PX4 else (4, 5)
        version = (major << 24) | (minor << 16) | (0 << 8) | 255  # FIRMWARE_VERSION_TYPE_OFFICIAL
        uid = 0x5144_0000 + self.sysid
        return M.MAVLink_autopilot_version_message(
            caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, uid, [0] * 18
        )

    # ------------------------------------------------------------------ modes (SET_MODE message)
    def _on_set_mode(self, link, peer, msg, now) -> None:
        if not self._for_us(msg.target_system):
            return
        if not msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self._reject_text(now, "SET_MODE without CUSTOM_MODE_ENABLED ignored")
            return
        out = self.manager.set_mode(now, self._x(), mode_from_custom(self.identity, msg.custom_mode))
        if out.text:
            self.statustext(SEV_INFO if out.accepted else SEV_WARNING, out.text)

    # ------------------------------------------------------------------ setpoints
    def _on_local_setpoint(self, link, peer, msg, now) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        self.stats.setpoints += 1
        x = self._x()
        sp, err = self._local_setpoint(msg, x)
        self._submit_setpoint(now, x, sp, err)

    def _on_global_setpoint(self, link, peer, msg, now) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        self.stats.setpoints += 1
        x = self._x()
        sp, err = self._global_setpoint(msg, x)
        self._submit_setpoint(now, x, sp, err)

    def _submit_setpoint(self, now: float, x, sp: Setpoint | None, err: str) -> None:
        if sp is None:
            self.stats.setpoints_rejected += 1
            self.manager.rejected_setpoints += 1
            self._reject_text(now, err)
            return
        out = self.manager.setpoint(now, x, sp)
        if not out.accepted:
            self.stats.setpoints_rejected += 1
            if out.text:
                self._reject_text(now, out.text)

    @staticmethod
    def _mask_parts(mask: int) -> tuple[bool, bool, bool, bool, bool, str]:
        """(use_pos, use_vel, use_acc, use_yaw, use_yaw_rate, error) of a POSITION_TARGET_TYPEMASK."""
        if mask & M.POSITION_TARGET_TYPEMASK_FORCE_SET:
            return False, False, False, False, False, "Setpoint rejected: force setpoints unsupported"
        groups = [(mask >> s) & 0b111 for s in (0, 3, 6)]
        if any(g not in (0, 0b111) for g in groups):
            return False, False, False, False, False, "Setpoint rejected: partial axis type_mask"
        use = [g == 0 for g in groups]
        return use[0], use[1], use[2], not mask & 1024, not mask & 2048, ""

    def _local_setpoint(self, msg, x) -> tuple[Setpoint | None, str]:
        frame = msg.coordinate_frame
        if frame not in LOCAL_FRAMES:
            return None, f"Setpoint rejected: frame {frame} unsupported"
        use_p, use_v, use_a, use_yaw, use_rate, err = self._mask_parts(msg.type_mask)
        if err:
            return None, err
        body = frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED)
        offset = frame != M.MAV_FRAME_LOCAL_NED
        if (body or offset) and x is None:
            return None, "Setpoint rejected: no vehicle state for a relative frame"
        yaw_now = 0.0 if x is None else yaw_enu_of_state(x)

        def vec(v_ned):
            if body:  # heading-aligned: forward, right, down
                return frames.rotate_yaw_enu(frames.flu_from_frd(v_ned), yaw_now)
            return frames.enu_from_ned(v_ned)

        p = v = a = None
        if use_p:
            p = vec([msg.x, msg.y, msg.z])
            if offset:
                p = p + x[0:3]
        if use_v:
            v = vec([msg.vx, msg.vy, msg.vz])
        if use_a:
            a = vec([msg.afx, msg.afy, msg.afz])
        yaw = rate = None
        if use_yaw:
            if frame == M.MAV_FRAME_BODY_OFFSET_NED:
                yaw = frames.wrap_pi(yaw_now - msg.yaw)
            else:
                yaw = frames.yaw_enu_from_ned(msg.yaw)
        if use_rate:
            rate = frames.yaw_rate_enu_from_ned(msg.yaw_rate)
        return Setpoint(p, v, a, yaw, rate), ""

    def _global_setpoint(self, msg, x) -> tuple[Setpoint | None, str]:
        frame = msg.coordinate_frame
        if frame not in GLOBAL_FRAMES_AMSL + GLOBAL_FRAMES_REL:
            return None, f"Setpoint rejected: frame {frame} unsupported"
        use_p, use_v, use_a, use_yaw, use_rate, err = self._mask_parts(msg.type_mask)
        if err:
            return None, err
        p = v = a = None
        if use_p:
            alt = msg.alt + (self._home_amsl() if frame in GLOBAL_FRAMES_REL else 0.0)
            p = self.geo.enu_from_global(msg.lat_int / 1e7, msg.lon_int / 1e7, alt)
        if use_v:
            v = frames.enu_from_ned([msg.vx, msg.vy, msg.vz])
        if use_a:
            a = frames.enu_from_ned([msg.afx, msg.afy, msg.afz])
        yaw = frames.yaw_enu_from_ned(msg.yaw) if use_yaw else None
        rate = frames.yaw_rate_enu_from_ned(msg.yaw_rate) if use_rate else None
        return Setpoint(p, v, a, yaw, rate), ""

    # ------------------------------------------------------------------ legacy streams
    def _on_request_data_stream(self, link, peer, msg, now) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        groups = list(DATA_STREAM_GROUPS) if msg.req_stream_id == 0 else [msg.req_stream_id]
        sched = self._sched[id(link)]
        for g in groups:
            for mid in DATA_STREAM_GROUPS.get(g, ()):
                if msg.start_stop and msg.req_message_rate > 0:
                    sched[mid] = [1.0 / msg.req_message_rate, now]
                elif not msg.start_stop:
                    sched[mid] = [math.inf, now]

    # ------------------------------------------------------------------ parameters
    def _param_value(self, name: str, value: float, index: int):
        spec = self.params.spec(name)
        return M.MAVLink_param_value_message(
            name.encode(), encode_value(value, spec.kind, self.bytewise), spec.kind, len(self.params), index
        )

    def _send_param(self, link: Link, index: int, everywhere: bool = False) -> None:
        name, value = self.params.by_index(index)
        msg = self._param_value(name, value, index)
        self.stats.params_sent += 1
        if everywhere:
            self._send_all(msg)
        else:
            link.send(msg)

    def _on_param_request_list(self, link, peer, msg, now) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        q = self._param_queue[id(link)]
        q.clear()
        q.extend(range(len(self.params)))

    def _on_param_request_read(self, link, peer, msg, now) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        try:
            if msg.param_index >= 0:
                index = msg.param_index
                self.params.by_index(index)
            else:
                name = _param_name(msg.param_id)
                index = self.params.index(name)
        except (ParamError, ValueError):
            return  # unknown: no answer, as PX4 and ArduPilot do
        self._send_param(link, index)

    def _on_param_set(self, link, peer, msg, now) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        name = _param_name(msg.param_id)
        try:
            spec = self.params.spec(name)
        except ParamError:
            self._reject_text(now, f"Param {name[:16]} unknown")
            return
        kind = MAV_PARAM_TYPE_INT32 if msg.param_type == MAV_PARAM_TYPE_INT32 else spec.kind
        value = decode_value(msg.param_value, kind, self.bytewise)
        try:
            self.params.set(name, value)
        except ParamError as exc:
            self._reject_text(now, str(exc))
        self._send_param(link, self.params.index(name), everywhere=True)

    # ------------------------------------------------------------------ missions
    def _mission_offset(self) -> int:
        return 1 if self.identity == Identity.ARDUPILOT else 0

    def _mission_ack(self, link, peer, sysid, compid, mission_type, result) -> None:
        link.send(M.MAVLink_mission_ack_message(sysid, compid, result, mission_type), peer)

    def _on_mission_request_list(self, link, peer, msg, now) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        mt = msg.mission_type
        if mt not in self._missions:
            self._mission_ack(link, peer, msg.get_srcSystem(), msg.get_srcComponent(), mt, 3)
            return
        count = len(self._missions[mt])
        link.send(M.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(), count, mt), peer)

    def _on_mission_request(self, link, peer, msg, now) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        mt = msg.mission_type
        items = self._missions.get(mt, [])
        src = msg.get_srcSystem(), msg.get_srcComponent()
        if not 0 <= msg.seq < len(items):
            self._mission_ack(link, peer, *src, mt, 13)  # INVALID_SEQUENCE
            return
        it = items[msg.seq]
        if msg.get_type() == "MISSION_REQUEST":
            x, y = (it.x / 1e7, it.y / 1e7) if it.frame in GLOBAL_FRAMES_AMSL + GLOBAL_FRAMES_REL else (it.x, it.y)
            out = M.MAVLink_mission_item_message(
                *src, msg.seq, _float_frame(it.frame), it.command, 0, it.autocontinue,
                it.param1, it.param2, it.param3, it.param4, x, y, it.z, mt,
            )  # fmt: skip
        else:
            out = M.MAVLink_mission_item_int_message(
                *src, msg.seq, it.frame, it.command, 0, it.autocontinue,
                it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z, mt,
            )  # fmt: skip
        link.send(out, peer)

    def _on_mission_count(self, link, peer, msg, now) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        mt = msg.mission_type
        src = msg.get_srcSystem(), msg.get_srcComponent()
        if mt not in self._missions:
            self._mission_ack(link, peer, *src, mt, 3)
            return
        if msg.count == 0:
            result = self._store_mission(mt, [])
            self._mission_ack(link, peer, *src, mt, result)
            return
        if msg.count > 500:
            self._mission_ack(link, peer, *src, mt, 4)  # NO_SPACE
            return
        up = _Upload(link, peer, src[0], src[1], mt, [None] * msg.count)
        self._uploads[mt] = up
        self._request_item(up, now)

    def _request_item(self, up: _Upload, now: float) -> None:
        up.last_t = now
        up.link.send(M.MAVLink_mission_request_int_message(up.sysid, up.compid, up.next_seq, up.mission_type), up.peer)

    def _on_mission_item(self, link, peer, msg, now) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        up = self._uploads.get(msg.mission_type)
        if up is None:
            return
        if msg.seq != up.next_seq:
            self._request_item(up, now)
            return
        if msg.get_type() == "MISSION_ITEM":  # float lat/lon -> the INT representation
            frame = _int_frame(msg.frame)
            glob = frame in GLOBAL_FRAMES_AMSL + GLOBAL_FRAMES_REL
            xi = int(round(msg.x * 1e7)) if glob else int(round(msg.x))
            yi = int(round(msg.y * 1e7)) if glob else int(round(msg.y))
            msg = M.MAVLink_mission_item_int_message(
                msg.target_system, msg.target_component, msg.seq, frame, msg.command, msg.current,
                msg.autocontinue, msg.param1, msg.param2, msg.param3, msg.param4, xi, yi, msg.z, msg.mission_type,
            )  # fmt: skip
        up.items[msg.seq] = msg
        up.next_seq += 1
        up.retries = 0
        if up.next_seq < len(up.items):
            self._request_item(up, now)
            return
        del self._uploads[msg.mission_type]
        result = self._store_mission(up.mission_type, up.items)
        self._mission_ack(link, peer, up.sysid, up.compid, up.mission_type, result)
        if result != 0:
            self.statustext(SEV_WARNING, "Mission upload rejected")

    def _store_mission(self, mission_type: int, items: list) -> int:
        """Store an uploaded list; the flight mission is converted and handed to the manager."""
        if mission_type == 0:
            conv, result = self._convert_mission(items)
            if result != 0:
                return result
            out = self.manager.set_mission(conv)
            if not out.accepted:
                if out.text:
                    self.statustext(SEV_WARNING, out.text)
                return 14  # DENIED
            self._reached_sent = len(self.manager.mission_reached)
        self._missions[mission_type] = list(items)
        return 0

    def _convert_mission(self, items: list) -> tuple[list[MissionItem], int]:
        out: list[MissionItem] = []
        home_amsl = self._home_amsl()
        start = self._mission_offset()  # ArduPilot: item 0 is home
        for it in items[start:]:
            frame = it.frame
            if it.command not in (
                M.MAV_CMD_NAV_WAYPOINT,
                M.MAV_CMD_NAV_TAKEOFF,
                M.MAV_CMD_NAV_LAND,
                M.MAV_CMD_NAV_RETURN_TO_LAUNCH,
            ):
                return [], 3  # MAV_MISSION_UNSUPPORTED
            if it.command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
                out.append(MissionItem("rtl"))
                continue
            if frame not in GLOBAL_FRAMES_AMSL + GLOBAL_FRAMES_REL:
                return [], 2  # UNSUPPORTED_FRAME
            alt = it.z + (home_amsl if frame in GLOBAL_FRAMES_REL else 0.0)
            if not (math.isfinite(alt) and math.isfinite(it.param1)):  # yaw (param4) NaN = keep
                return [], 5  # INVALID
            here = it.x == 0 and it.y == 0
            if here:
                lat, lon, _ = self.geo.global_from_enu(self.manager.home_enu)
            else:
                lat, lon = it.x / 1e7, it.y / 1e7
            p = self.geo.enu_from_global(lat, lon, alt)
            yaw = None if not math.isfinite(it.param4) else frames.yaw_enu_from_ned(math.radians(it.param4))
            if it.command == M.MAV_CMD_NAV_TAKEOFF:
                out.append(MissionItem("takeoff", p, 0.0, yaw))
            elif it.command == M.MAV_CMD_NAV_WAYPOINT:
                out.append(MissionItem("waypoint", p, max(0.0, float(it.param1)), yaw))
            else:
                out.append(MissionItem("land", None if here else p, 0.0, yaw))
        return out, 0

    def _on_mission_clear_all(self, link, peer, msg, now) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        result = self._store_mission(msg.mission_type, []) if msg.mission_type in self._missions else 3
        self._mission_ack(link, peer, msg.get_srcSystem(), msg.get_srcComponent(), msg.mission_type, result)

    def _on_mission_set_current(self, link, peer, msg, now) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        seq = msg.seq - self._mission_offset()
        if 0 <= seq < len(self.manager.mission):
            self.manager.mission_seq = seq
        link.send(self._telemetry(now).build(42)[0], peer)

    # ------------------------------------------------------------------ misc
    def _on_timesync(self, link, peer, msg, now) -> None:
        if msg.tc1 == 0:
            link.send(M.MAVLink_timesync_message(int(now * 1e9), msg.ts1), peer)


def _int(v: float, default: int = 0) -> int:
    """A command parameter as an integer; NaN / Inf (MAVSDK sends NaN for unused ones) -> ``default``."""
    return int(round(v)) if math.isfinite(v) and abs(v) < 2**31 else default


def _param_name(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\x00")[0]


_TO_INT_FRAME = {
    M.MAV_FRAME_GLOBAL: M.MAV_FRAME_GLOBAL_INT,
    M.MAV_FRAME_GLOBAL_RELATIVE_ALT: M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
}
_TO_FLOAT_FRAME = {v: k for k, v in _TO_INT_FRAME.items()}


def _int_frame(frame: int) -> int:
    return _TO_INT_FRAME.get(frame, frame)


def _float_frame(frame: int) -> int:
    return _TO_FLOAT_FRAME.get(frame, frame)


_HANDLERS = {
    "COMMAND_LONG": MavlinkVehicle._on_command,
    "COMMAND_INT": MavlinkVehicle._on_command,
    "SET_MODE": MavlinkVehicle._on_set_mode,
    "SET_POSITION_TARGET_LOCAL_NED": MavlinkVehicle._on_local_setpoint,
    "SET_POSITION_TARGET_GLOBAL_INT": MavlinkVehicle._on_global_setpoint,
    "REQUEST_DATA_STREAM": MavlinkVehicle._on_request_data_stream,
    "PARAM_REQUEST_LIST": MavlinkVehicle._on_param_request_list,
    "PARAM_REQUEST_READ": MavlinkVehicle._on_param_request_read,
    "PARAM_SET": MavlinkVehicle._on_param_set,
    "MISSION_REQUEST_LIST": MavlinkVehicle._on_mission_request_list,
    "MISSION_REQUEST_INT": MavlinkVehicle._on_mission_request,
    "MISSION_REQUEST": MavlinkVehicle._on_mission_request,
    "MISSION_COUNT": MavlinkVehicle._on_mission_count,
    "MISSION_ITEM_INT": MavlinkVehicle._on_mission_item,
    "MISSION_ITEM": MavlinkVehicle._on_mission_item,
    "MISSION_CLEAR_ALL": MavlinkVehicle._on_mission_clear_all,
    "MISSION_SET_CURRENT": MavlinkVehicle._on_mission_set_current,
    "TIMESYNC": MavlinkVehicle._on_timesync,
}
