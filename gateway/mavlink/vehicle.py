"""The MAVLink vehicle (thin shell): endpoints, protocols and telemetry around the pure flight manager.

Driven one way: ``ref = vehicle.tick(now_s, status)`` (non-blocking: MAVLink in drains every link and
routes each message to its handler (``receiver.py``), the flight tick gives this tick's ``Reference`` (None:
motors off), MAVLink out sends the due telemetry (``streams.py`` -> ``sender.py``)), with ``status``
a ``BackendSnapshot`` its driver built, under the driver's lock (``lock``). Between the driver's
ticks (e.g. no state arrives) the vehicle's own thread (``start()`` / ``stop()``) takes that lock and
ticks on the last status, aged to now. ``close()`` flushes the .tlog and closes the sockets.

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
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from gateway.mavlink import frames
from gateway.mavlink.backend import BackendSnapshot, LiveTuning
from gateway.mavlink.commands import CommandProtocol
from gateway.mavlink.common import REJECT_TEXT_PERIOD_S
from gateway.mavlink.config import MavlinkConfig
from gateway.mavlink.flight import FlightManager, tick
from gateway.mavlink.flight.state import FlightState
from gateway.mavlink.flight.types import SEV_WARNING, Health
from gateway.mavlink.missions import MissionProtocol
from gateway.mavlink.modes import Identity, custom_mode
from gateway.mavlink.param_protocol import ParamProtocol
from gateway.mavlink.param_store import (
    ParamError,
    ParamStore,
    bind_controller,
    bind_flight_settings,
)
from gateway.mavlink.receiver import TO_ANYONE, TO_COMPONENT, TO_SYSTEM, Receiver
from gateway.mavlink.sender import LinkSender
from gateway.mavlink.setpoints import SetpointProtocol
from gateway.mavlink.streams import StreamSchedule
from gateway.mavlink.telemetry import STREAMS, Telemetry
from gateway.mavlink.transport import Link, TlogWriter
from gateway.mavlink.transport import mavlink as M
from qdelay_sitl.strict import ConfigError

log = logging.getLogger(__name__)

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
        tuning: the live controller parameter set the QD_* parameters tune (None: no controller here).
        lock: the driver's lock, held around every ``tick`` (the driver's and the thread's); default: a
            lock of the vehicle's own.
        clock: gateway clock [s] (monotonic) of the vehicle's thread.
    """

    def __init__(self, cfg: MavlinkConfig, tuning: LiveTuning | None = None, lock=None,
                 clock=time.monotonic) -> None:
        self.cfg = cfg
        self.lock = threading.Lock() if lock is None else lock
        self.clock = clock
        self.identity = Identity(cfg.identity)
        self.sysid = cfg.sysid
        # the flight state the commands change (the manager) and the control tick reads (``tick.reference``)
        self.flight = FlightState.initial(self.identity)
        self.manager = FlightManager(state=self.flight)
        self.geo = frames.GeoReference(cfg.home_lat_deg, cfg.home_lon_deg, cfg.home_alt_m, cfg.geo_method)
        self.params = ParamStore()
        bind_flight_settings(self.params, self.manager)
        if tuning is not None:
            bind_controller(self.params, lambda: tuning.config, tuning.set)
        for name, value in cfg.params.items():
            try:
                self.params.set(name, value)
            except ParamError as exc:
                raise ConfigError(cfg.source, f"params.{name}", str(exc)) from None
        self.bytewise = self.identity == Identity.PX4
        self.stats = VehicleStats()
        self.tlog = TlogWriter(cfg.tlog_path) if cfg.tlog_path else None
        self.links: list[Link] = []  # the endpoints (sockets); what goes out goes through their senders
        try:
            for i, url in enumerate(cfg.links):
                self.links.append(
                    Link(url, self.sysid, 1, cfg.signing_key, cfg.signing_required, link_id=i, tlog=self.tlog)
                )
        except OSError:
            self.close()
            raise
        self.senders = [LinkSender(link) for link in self.links]  # MAVLink out (sender.py)
        default_interval = {STREAMS[name]: (1.0 / hz if hz > 0 else math.inf) for name, hz in cfg.rates_hz.items()}
        self._boot_s = clock()
        self.streams = StreamSchedule(default_interval, self._boot_s)
        self.param_protocol = ParamProtocol(self.params, self.bytewise, self._send_all, self._reject_text,
                                            self._count_param_sent)
        self.missions = MissionProtocol(self.manager, self.geo, self.identity, self.statustext,
                                        lambda now: self._telemetry(now).build(M.MAVLINK_MSG_ID_MISSION_CURRENT)[0])
        for sender in self.senders:
            self.streams.add_link(sender)
            self.param_protocol.add_link(sender)
        self.commands = CommandProtocol(
            manager=self.manager, identity=self.identity, sysid=self.sysid, geo=self.geo, params=self.params,
            streams=self.streams, stats=self.stats, statustext=self.statustext, reject_text=self._reject_text,
            state=self._x, health=lambda: self._health, telemetry=self._telemetry)
        self.setpoints = SetpointProtocol(self.manager, self.geo, self.stats, self._x, self._reject_text)
        self.receiver = Receiver(self.sysid, self._dispatch_table())  # MAVLink in (receiver.py)
        for link, sender in zip(self.links, self.senders, strict=True):
            self.receiver.add_link(link, sender)
        self._reject_texts: dict[str, float] = {}
        self._last_snap: BackendSnapshot | None = None
        self._last_tick_s = 0.0  # gateway time of the last tick (ages _last_snap for the thread)
        self._health = Health(False, False)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    def _dispatch_table(self) -> dict[str, tuple[int, Callable]]:
        """Message type -> (how it must be addressed to us, handler(sender, peer, msg, now))."""
        comp, system = TO_COMPONENT, TO_SYSTEM
        commands, setpoints, params, missions = self.commands, self.setpoints, self.param_protocol, self.missions
        return {
            "COMMAND_LONG": (comp, commands.on_command),
            "COMMAND_INT": (comp, commands.on_command),
            "SET_MODE": (system, commands.on_set_mode),
            "SET_POSITION_TARGET_LOCAL_NED": (comp, setpoints.on_local),
            "SET_POSITION_TARGET_GLOBAL_INT": (comp, setpoints.on_global),
            "REQUEST_DATA_STREAM": (comp, self.streams.on_request_data_stream),
            "PARAM_REQUEST_LIST": (comp, params.on_request_list),
            "PARAM_REQUEST_READ": (comp, params.on_request_read),
            "PARAM_SET": (comp, params.on_set),
            "MISSION_REQUEST_LIST": (comp, missions.on_request_list),
            "MISSION_REQUEST_INT": (comp, missions.on_request),
            "MISSION_REQUEST": (comp, missions.on_request),
            "MISSION_COUNT": (comp, missions.on_count),
            "MISSION_ITEM_INT": (comp, missions.on_item),
            "MISSION_ITEM": (comp, missions.on_item),
            "MISSION_CLEAR_ALL": (comp, missions.on_clear_all),
            "MISSION_SET_CURRENT": (comp, missions.on_set_current),
            "TIMESYNC": (TO_ANYONE, self._on_timesync),
        }

    def _count_param_sent(self) -> None:
        self.stats.params_sent += 1

    # ================================================================== driving
    def tick(self, now_s: float, snap: BackendSnapshot | None):
        """One non-blocking step at gateway time ``now_s`` [s] on status ``snap`` (None: nothing known
        yet): health, MAVLink in, the flight tick's reference, MAVLink out; returns the reference
        (None: motors off, i.e. disarmed or landed waiting to disarm). The caller holds ``lock``."""
        self.stats.polls += 1
        self._last_snap, self._last_tick_s = snap, now_s
        if snap is None:
            self._health = Health(False, False)
        else:
            self._health = Health(bool(snap.plant_alive), snap.state_age_s <= self.cfg.state_timeout_s)
        self.receiver.poll(now_s)
        x = None if snap is None else snap.x
        ref = None
        if x is not None and np.all(np.isfinite(x)):
            ref = tick.reference(self.flight, now_s, x, self._health)
        elif self.flight.armed:
            ref = tick.reference(self.flight, now_s, self.flight.last_x, Health(self._health.plant_alive, False))
        self._after_tick(now_s)
        return ref

    def _aged(self, now_s: float) -> BackendSnapshot | None:
        """The last status as it stands at ``now_s`` [s]: its state older by the time since."""
        s = self._last_snap
        if s is None:
            return None
        return replace(s, state_age_s=s.state_age_s + max(0.0, now_s - self._last_tick_s))

    def start(self, rate_hz: float = 200.0) -> None:
        """Tick at ``rate_hz`` in a background thread, under ``lock``, on the last status aged to now
        (waits on the sockets in between)."""
        import select

        if self._thread is not None:
            return
        self._stop.clear()
        period = 1.0 / rate_hz

        def run() -> None:
            while not self._stop.is_set():
                t0 = self.clock()
                try:
                    with self.lock:
                        self.tick(t0, self._aged(t0))
                except Exception:  # the vehicle must keep running; log with traceback once per kind
                    log.exception("MAVLink tick failed")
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
        self.links, self.senders = [], []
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
        for sender in self.senders:
            sender.send(msg)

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
        self.missions.send_reached(self._send_all)
        for sender in self.senders:
            self.param_protocol.pump(sender)
        self.missions.retry_uploads(now)
        self.streams.send_due(self.senders, now, self._telemetry)

    # ================================================================== what the handlers read
    def _x(self) -> np.ndarray | None:
        s = self._last_snap
        if s is None or not np.all(np.isfinite(s.x)):
            return None
        return s.x

    def _on_timesync(self, link, peer, msg, now) -> None:
        if msg.tc1 == 0:
            link.send(M.MAVLink_timesync_message(int(now * 1e9), msg.ts1), peer)


