"""The gateway process's MAVLink side (issue 4), the one adapter between the Zenoh gateway and the
MAVLink vehicle: ``[gateway] mavlink = "px4" | "ardupilot"`` in the SITL config turns the Zenoh gateway
into a vehicle that ground stations fly.

Data is passed, not parked: per state sample ``MavlinkSide.command`` hands the status to the vehicle
(``ref = vehicle.tick(now, status)``: MAVLink in/out and this tick's reference) and the reference
straight to ``GatewayCore.on_state(seq, t, x, ref)``, all under the node's lock (``GatewayNode.lock``,
the only lock: the vehicle's own thread takes it too), or, when
the flight manager gives no reference (disarmed, or landed waiting to disarm), answers with a
motors-off command:

* split ``"full"``: zero rotor speeds;
* split ``"outer"``: tau_p = 0 and psi_d = the current yaw (the onboard attitude loop's eq (18) then keeps
  the last z_B and its thrust u1 is zero, so the rotors sit at their floor).

Motors off also resets the gateway controller's adaptive state (gains back to their initial values,
gains and live retunes kept), as the in-process backend does, so k_hat does not wind up on the ground
between flights. In split ``"outer"`` it also asks the plant to reset the onboard attitude loop's
adaptive state (``gateway/onboard_sync.py``: an ONBOARD_CONFIG with the reset flag), and again when the
motors come back on: the onboard loop keeps running on the ground (tau_p = 0), so without the second
reset k_hat_q would start a flight with whatever it gathered while landed. The plant must still get an
answer to every state: in realtime its start handshake and its command watchdog wait for one.

``GatewayStatus`` is what the process knows of its vehicle (plant alive, link delay, the last state
and rotor command), turned into the vehicle's status with the controller's gains and the onboard
loop's status of that moment; a liveliness change ticks the vehicle with the new status. Between
state samples the vehicle's own 50 Hz thread (heartbeats and GCS traffic) ticks on the last status,
aged. Live tuning (the QD_* parameters) is the ``LiveTuning`` the node hands to both the vehicle and
the core's controller factory; the core knows nothing of MAVLink.

``link_delay_s`` (NAMED_VALUE_FLOAT ``QD_DELAY``) is the loop delay the controller lives with, from the
plant's LINK statistics: measured state -> command age of the last command plus the injected delay of
the command applied now.

Telemetry in split ``"outer"``: the plant reports the onboard loop's k_hat_q and the actual rotor
speeds (ONBOARD_STATUS, ~50 Hz); NAMED_VALUE_FLOAT ``k_hat_q``, SERVO_OUTPUT_RAW and
ACTUATOR_OUTPUT_STATUS show them while that status is fresh. Only a plant that sends no status (an
older build) leaves the gateway with its estimate: each rotor's equal share of |tau_p|
(omega = sqrt(|tau_p| / (4 k_f)), saturated) and its own (unused) k_hat_q.
"""

from __future__ import annotations

import math
import time

import numpy as np

from gateway.core import Command, GatewayCore
from gateway.mavlink.backend import BackendSnapshot, LiveTuning
from gateway.mavlink.config import config_from_dict
from gateway.mavlink.transport import parse_url
from gateway.mavlink.vehicle import MavlinkVehicle
from gateway.onboard_sync import OnboardSync
from qdelay_sitl import wire
from qdelay_sitl.config.paths import config_file
from qdelay_sitl.model.airframe import VehicleParams
from qdelay_sitl.model.rotations import yaw_enu_of_state
from qdelay_sitl.strict import ConfigError, load_toml

POLL_RATE_HZ = 50.0  # the vehicle's own thread: heartbeats and GCS traffic while no state arrives


def mavlink_config(cfg):
    """The ``MavlinkConfig`` of SITL config ``cfg``: the MAVLink file (``gateway.mavlink_config`` or
    ``configs/mavlink/<identity>.toml``) with identity, links and .tlog path from the SITL config.

    Raises:
        ConfigError: naming the SITL config key (links) or the MAVLink file and key (everything else).
    """
    g = cfg.gateway
    path = g.mavlink_config or config_file(f"mavlink/{g.mavlink}.toml")
    data = load_toml(path)
    data["identity"] = g.mavlink
    if g.mavlink_sysid is not None:  # a fleet's vehicle (qdelay_sitl.config.fleet)
        data["sysid"] = g.mavlink_sysid
    if g.mavlink_links is not None:
        for i, url in enumerate(g.mavlink_links):
            try:
                parse_url(url)
            except ValueError as exc:
                raise ConfigError(cfg.source, f"gateway.mavlink_links[{i}]", str(exc)) from None
        data["links"] = list(g.mavlink_links)
    if g.mavlink_tlog is not None:
        data["tlog"] = {**data.get("tlog", {}), "path": str(g.mavlink_tlog)}
    return config_from_dict(data, path)


class GatewayStatus:
    """What the Zenoh gateway knows of its vehicle, as data (see the module docstring).

    Args:
        rotor_max_rad_s: rotor speed at full output [rad/s] (SERVO_OUTPUT_RAW scaling).
    """

    def __init__(self, rotor_max_rad_s: float = 1100.0) -> None:
        self.rotor_max_rad_s = float(rotor_max_rad_s)
        self.plant_alive = False
        self.link_delay_s = math.nan
        self._state: tuple[float, np.ndarray, float] | None = None  # (t_s, x, arrived), one assignment
        self._rotor = np.zeros(4)

    def on_state(self, t_s: float, x: np.ndarray, now_mono_s: float) -> None:
        """A decoded (finite) state sample at sim time ``t_s`` arrived at gateway time ``now_mono_s``."""
        self._state = (float(t_s), np.array(x, dtype=float), float(now_mono_s))

    def on_command(self, rotor_rad_s) -> None:
        """The rotor command just published (for SERVO_OUTPUT_RAW / ACTUATOR_OUTPUT_STATUS; zeros
        while the motors are off)."""
        self._rotor = np.array(rotor_rad_s, dtype=float)

    def at(self, now_s: float, k_hat: tuple[float, float] = (0.0, 0.0), onboard=None) -> BackendSnapshot | None:
        """The vehicle's status at gateway time ``now_s`` [s] (None before the first state), with the
        controller's gains ``k_hat`` and, split "outer", the onboard loop's fresh status (``onboard``:
        an ``OnboardSync.status``, None when there is none)."""
        st = self._state
        if st is None:
            return None
        t_s, x, arrived = st
        gains, rotor = k_hat, self._rotor
        if onboard is not None:  # split "outer": what the onboard loop really does
            gains = (gains[0], onboard.k_hat_q)
            rotor = onboard.rotor_rad_s
        return BackendSnapshot(
            t_s=t_s, x=x, state_age_s=max(0.0, now_s - arrived), plant_alive=self.plant_alive,
            rotor_rad_s=rotor, rotor_max_rad_s=self.rotor_max_rad_s, k_hat=gains,
            link_delay_s=self.link_delay_s,
        )


class MavlinkSide:
    """Status + MAVLink vehicle of one gateway node (see the module docstring). Every method but
    ``start`` / ``close`` runs under ``lock``.

    Args:
        cfg: the SITL config (``cfg.gateway.mavlink`` != "off").
        core: the node's ``GatewayCore`` (references are handed to its ``on_state``).
        tuning: the ``LiveTuning`` the core's controllers are built from (the vehicle's QD_* parameters).
        vehicle_nominal: the controller's airframe (rotor limits and thrust coefficient for telemetry).
        lock: the node's lock (``GatewayNode.lock``), which the vehicle's thread takes for its ticks.
        onboard: split "outer": the node's ``OnboardSync`` (motors off/on ask it for a reset; its
            status feeds telemetry).
    """

    def __init__(self, cfg, core: GatewayCore, tuning: LiveTuning, vehicle_nominal: VehicleParams,
                 log, lock, onboard: OnboardSync | None = None) -> None:
        self.cfg, self.core, self.log = cfg, core, log
        self.onboard = onboard
        self.status = GatewayStatus(vehicle_nominal.rotor_speed_max_rad_s)
        self.split = core.split
        self.kind = wire.Kind.ROTOR if self.split == "full" else wire.Kind.OUTER
        self.k_f = float(vehicle_nominal.thrust_coeff)
        self.w_min = float(vehicle_nominal.rotor_speed_min_rad_s)
        self.w_max = float(vehicle_nominal.rotor_speed_max_rad_s)
        self.motors_were_off = True
        self.off_commands = 0
        mc = mavlink_config(cfg)
        try:
            self.vehicle = MavlinkVehicle(mc, tuning, lock)  # binds the QD_* parameters to the tuning
        except OSError as exc:
            raise ConfigError(cfg.source, "gateway.mavlink_links", f"cannot open a MAVLink link: {exc}") from None
        self.describe = (f"MAVLink {mc.identity.value} sysid {mc.sysid} on {', '.join(mc.links)}"
                         f"{'; tlog ' + str(self.vehicle.tlog.path) if self.vehicle.tlog else ''}")

    def start(self) -> None:
        self.vehicle.start(rate_hz=POLL_RATE_HZ)

    def close(self) -> None:
        """Stop the vehicle's thread, close the sockets, flush the .tlog."""
        self.vehicle.close()

    def _status(self, now: float) -> BackendSnapshot | None:
        onboard = self.onboard.status(now) if self.onboard is not None else None
        return self.status.at(now, self.core.controller.gains, onboard)

    def set_plant_alive(self, alive: bool) -> None:
        """The plant's liveliness changed: the vehicle is ticked with the new status (its thread then
        ages that one)."""
        self.status.plant_alive = alive
        now = time.monotonic()
        self.vehicle.tick(now, self._status(now))

    def on_link(self, msg: wire.Message) -> None:
        """A decoded LINK sample: the loop delay for telemetry."""
        st = msg.link
        injected = st.applied_delay_s if math.isfinite(st.applied_delay_s) else 0.0
        self.status.link_delay_s = st.age_last_s + injected if math.isfinite(st.age_last_s) else math.nan

    def command(self, msg: wire.Message) -> Command | None:
        """The command answering state sample ``msg`` (None: the controller gave nothing usable)."""
        b = self.status
        now = time.monotonic()
        b.on_state(msg.t_s, msg.values, now)
        ref = self.vehicle.tick(now, self._status(now))
        if ref is None:  # motors off
            if not self.motors_were_off:
                self.core.controller.reset()  # fresh adaptive state for the next flight, tuning kept
                self.motors_were_off = True
                if self.onboard is not None:
                    self.onboard.request("motors off", reset=True)
            if self.kind == wire.Kind.ROTOR:
                vals = np.zeros(4)
            else:
                vals = np.array([0.0, 0.0, 0.0, yaw_enu_of_state(msg.values)])
            b.on_command(np.zeros(4))
            self.off_commands += 1
            return Command(self.kind, msg.seq, msg.t_s, vals)
        if self.motors_were_off and self.onboard is not None:
            self.onboard.request("motors on", reset=True)
        self.motors_were_off = False
        cmd = self.core.on_state(msg.seq, msg.t_s, msg.values, ref, msg.delay_echo_s)
        if cmd is not None:
            b.on_command(cmd.values if self.kind == wire.Kind.ROTOR else self._rotor_estimate(cmd.values))
        return cmd

    def _rotor_estimate(self, outer: np.ndarray) -> np.ndarray:
        """Equal share of |tau_p| per rotor [rad/s] (telemetry only: the onboard loop mixes the torques)."""
        t = math.sqrt(float(outer[0] ** 2 + outer[1] ** 2 + outer[2] ** 2))
        w = math.sqrt(max(t, 0.0) / (4.0 * self.k_f)) if self.k_f > 0 else 0.0
        return np.full(4, min(max(w, self.w_min), self.w_max))
