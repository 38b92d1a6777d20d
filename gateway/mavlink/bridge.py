"""Adapter between the issue-3 gateway process and the MAVLink vehicle (pure bookkeeping, no I/O).

``GatewayBridge`` is both the ``VehicleBackend`` that ``MavlinkVehicle`` reads and the
``ReferenceSource`` (``reference(t_s) -> Reference``) that ``gateway.loop.GatewayCore`` asks each
control step. The process only forwards what it already has::

    bridge = GatewayBridge(rotor_max_rad_s=vehicle_params.rotor_speed_max_rad_s)
    core = GatewayCore(make_controller, bridge, split)          # the bridge is the ReferenceSource
    bridge.attach(core)                                         # gains and live retune: core.controller
    vehicle = MavlinkVehicle(load_config(path), bridge)        # after attach (binds QD_* params); opens sockets

    # per decoded state sample (Zenoh callback):
    bridge.on_state(msg.t_s, msg.values, time.monotonic())
    vehicle.poll(time.monotonic())                              # MAVLink in/out; sets the reference
    if bridge.motors_off:                                       # disarmed / landed: publish zero rotors
        ...                                                     # and do not run the controller
    else:
        cmd = core.on_state(msg.seq, msg.t_s, msg.values, msg.delay_echo_s)
        bridge.on_command(cmd.values)                           # rotor speeds for telemetry

    # plant liveliness callback: bridge.plant_alive = True / False
    # link statistics (wire LINK samples): bridge.link_delay_s = measured command-path delay [s]
    # split "outer", onboard status (wire ONBOARD_STATUS): bridge.onboard = gateway.onboard.OnboardSync
    #   (its fresh status gives the onboard k_hat_q and the actual rotor speeds to telemetry)
    # heartbeats while no state arrives: vehicle.start(rate_hz=50) runs poll in a thread (poll is locked)
    # shutdown: vehicle.close()

Note: ``GatewayCore.reset()`` builds a fresh controller from its factory, so a live retune is lost on
a plant resync unless the factory reads ``bridge.controller_config()``.
"""

from __future__ import annotations

import math

import numpy as np

from gateway.mavlink.backend import BackendSnapshot
from qdelay_sitl.control.api import Reference


class GatewayBridge:
    """``VehicleBackend`` + ``ReferenceSource`` for the Zenoh gateway process."""

    def __init__(self, rotor_max_rad_s: float = 1100.0) -> None:
        self.rotor_max_rad_s = float(rotor_max_rad_s)
        self.plant_alive = False
        self.link_delay_s = math.nan
        self.core = None
        self._t_s = math.nan
        self._x: np.ndarray | None = None
        self._arrived_mono = -math.inf
        self._rotor = np.zeros(4)
        self._ref: Reference | None = None
        self.onboard = None  # split "outer": an OnboardSync whose status(now) is the onboard loop's

    def attach(self, core) -> None:
        """The ``GatewayCore`` whose controller gives k_hat and takes live retunes."""
        self.core = core

    # ------------------------------------------------------------------ from the process
    def on_state(self, t_s: float, x: np.ndarray, now_mono_s: float) -> None:
        """A decoded (finite) state sample at sim time ``t_s`` arrived at gateway time ``now_mono_s``."""
        self._t_s, self._x, self._arrived_mono = float(t_s), np.array(x, dtype=float), float(now_mono_s)

    def on_command(self, rotor_rad_s) -> None:
        """The rotor command just published (for SERVO_OUTPUT_RAW / ACTUATOR_OUTPUT_STATUS)."""
        self._rotor = np.array(rotor_rad_s, dtype=float)

    @property
    def motors_off(self) -> bool:
        """True when the flight manager gives no reference (disarmed, or landed waiting to disarm)."""
        return self._ref is None

    # ------------------------------------------------------------------ ReferenceSource
    def reference(self, t_s: float) -> Reference:
        """This tick's reference; when motors are off, a hold at the last state (never used to fly:
        the process checks ``motors_off`` first)."""
        if self._ref is not None:
            return self._ref
        p = np.zeros(3) if self._x is None else self._x[0:3]
        return Reference.hold(p)

    # ------------------------------------------------------------------ VehicleBackend
    def snapshot(self, now_s: float) -> BackendSnapshot | None:
        if self._x is None:
            return None
        gains = (0.0, 0.0)
        if self.core is not None:
            gains = self.core.controller.gains
        rotor = self._rotor if self._ref is not None else np.zeros(4)
        onboard = self.onboard.status(now_s) if self.onboard is not None else None
        if onboard is not None:  # split "outer": what the onboard loop really does
            gains = (gains[0], onboard.k_hat_q)
            rotor = onboard.rotor_rad_s
        return BackendSnapshot(
            t_s=self._t_s,
            x=self._x,
            state_age_s=max(0.0, now_s - self._arrived_mono),
            plant_alive=self.plant_alive,
            rotor_rad_s=rotor,
            rotor_max_rad_s=self.rotor_max_rad_s,
            k_hat=gains,
            link_delay_s=self.link_delay_s,
        )

    def apply_reference(self, now_s: float, ref: Reference | None) -> None:
        self._ref = ref

    def controller_config(self):
        return None if self.core is None else self.core.controller.cfg

    def set_controller_config(self, cfg) -> None:
        if self.core is None:
            raise ValueError("no controller attached")
        self.core.controller.set_config(cfg)
