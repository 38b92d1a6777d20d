"""What one plant vehicle publishes, as two objects its node (``plant.node.PlantNode``) owns: the state
sample once per control step through the optional state delay line (``StatePublisher``), and the link
statistics at ``plant.link_rate_hz`` with, split "outer", the onboard loop's status at
``ONBOARD_STATUS_RATE_HZ`` (``Telemetry``, wall clock). Each is handed its values; neither reads the node."""

from __future__ import annotations

import math

import numpy as np
import zenoh

from qdelay_sitl import wire
from qdelay_sitl.delay import DelayLine
from qdelay_sitl.wire import keys

ONBOARD_STATUS_RATE_HZ = 50.0  # onboard status publication rate (wall clock), split "outer"
BLOCK = zenoh.CongestionControl.BLOCK


class StatePublisher:
    """The state samples of one vehicle: ``line`` (the scenario's ``delay_state_share`` of [delay], or
    ``plant.delay_path`` "state" / "both": a ``DelayLine`` of the state, its delay echo and its time; None:
    published as computed) and the Zenoh publisher they leave on.

    Wire semantics of a delayed state: the sample sent at control step k carries the state values of the
    newest sample the line delivered by then, with *that sample's* measurement time ``t_s`` (as a sensor's
    time stamp or MAVLink's ``time_boot_ms`` would) and the delay echo it was measured with; its ``seq``
    stays k, the plant's request number, which the command answering it carries back (command ages, the
    watchdog and lockstep's wait count from it, and the command path delays it from t_k). Before the line
    delivered anything, nothing goes out (``publish`` returns False): the gateway has nothing to answer."""

    def __init__(self, vehicle_hash: int, line: DelayLine | None) -> None:
        self.vh = vehicle_hash
        self.line = line
        self.pub = None
        self.local = None  # lockstep over the local link (qdelay_sitl.local_link.LocalLink): states go there
        self._pushed = -1  # the newest control step pushed into the line (a re-send pushes nothing)

    def declare(self, session, vehicle_id: str) -> None:
        self.pub = session.declare_publisher(keys.state(vehicle_id), congestion_control=BLOCK, express=True)

    def publish(self, k: int, t_s: float, x: np.ndarray, echo_s: float, t_line_s: float,
                direct: bool = False) -> bool:
        """State ``x`` of control step ``k`` at sim time ``t_s`` with the delay echo ``echo_s`` [s] (the age of
        the command in force when it took effect; not finite or negative: none), entering the state line
        at ``t_line_s`` (its clock: wall time of the flight in realtime, sim time in lockstep); what goes out
        is the line's newest delivered sample (class docstring). ``direct``: past the line (the realtime
        start handshake, before the flight's clock). False: nothing was sent (the line delivered none yet)."""
        echo = echo_s if math.isfinite(echo_s) and echo_s >= 0.0 else wire.NO_ECHO
        if self.line is not None and not direct:
            if k > self._pushed:
                self.line.push(k, t_s, np.append(x, (echo, t_s)), t_line_s)
                self._pushed = k
            delayed = self.line.pop_applied(t_line_s)
            if delayed is None:
                return False
            x, echo, t_s = delayed[:13], float(delayed[13]), float(delayed[14])
        buf = wire.encode_state(self.vh, k, t_s, x, delay_echo_s=echo)
        local = self.local
        if local is not None:
            try:
                local.send(buf)
                return True
            except OSError:  # the gateway went: back to Zenoh, where a restarted one finds us
                self.local = None
        self.pub.put(buf)
        return True


class Telemetry:
    """The link statistics (``link_rate_hz``) and, split "outer", the onboard status
    (``ONBOARD_STATUS_RATE_HZ``) of one vehicle: when each is due (wall clock) and its publisher."""

    def __init__(self, vehicle_hash: int, link_rate_hz: float) -> None:
        self.vh = vehicle_hash
        self.link_rate_hz = link_rate_hz
        self.link_pub = None
        self.status_pub = None
        self._last_link = 0.0
        self._link_seq = 0
        self._last_status = 0.0

    def declare(self, session, vehicle_id: str, onboard_status: bool) -> None:
        cc = BLOCK
        self.link_pub = session.declare_publisher(keys.link(vehicle_id), congestion_control=cc)
        if onboard_status:
            self.status_pub = session.declare_publisher(keys.onboard_status(vehicle_id), congestion_control=cc)

    def link_due(self, now_wall: float, force: bool = False) -> bool:
        """True (and the period restarts) when the next link statistics are due at ``now_wall``."""
        if force or now_wall - self._last_link >= 1.0 / self.link_rate_hz:
            self._last_link = now_wall
            return True
        return False

    def put_link(self, t_s: float, stats: wire.LinkStats) -> None:
        self.link_pub.put(wire.encode_link(self.vh, self._link_seq, t_s, stats))
        self._link_seq += 1

    def status_due(self, now_wall: float) -> bool:
        """True (and the period restarts) when split "outer"'s onboard status is due at ``now_wall``."""
        if self.status_pub is None or now_wall - self._last_status < 1.0 / ONBOARD_STATUS_RATE_HZ:
            return False
        self._last_status = now_wall
        return True

    def put_status(self, k: int, t_s: float, status) -> None:
        try:
            self.status_pub.put(wire.encode_onboard_status(self.vh, k, t_s, status))
        except ValueError:  # a diverged run: nothing finite to report (the divergence test stops it)
            pass

