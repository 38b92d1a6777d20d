"""In-process vehicle side: the lead's ``Plant`` and ``Controller`` stepped in real time beside a
``MavlinkVehicle``, without Zenoh (tests and benchmarks; the real gateway process owns its loop).

Loop per control tick (``control_dt_s``), under the vehicle's lock: ``ref = vehicle.tick(now,
backend.status())`` -> ``backend.apply(ref)`` computes the rotor command with ``Controller.step`` (no
delay line here) -> the plant advances ``control_dt_s`` with that command held: the closed loop's plant
step (``sim.step.plant_steps``, the runner's and the plant process's, motor commands as in split
"full"). Disarmed (reference None) means rotors at zero and the controller reset, so adaptive gains do not
wind up on the ground.
The vehicle is built with ``backend.tuning`` (its QD_* parameters retune ``backend.ctrl`` live).
"""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import numpy as np

from gateway.mavlink.backend import BackendSnapshot, LiveTuning
from qdelay_sitl.config.paths import config_file
from qdelay_sitl.config.scenarios import load_vehicle
from qdelay_sitl.control.api import Controller, Reference
from qdelay_sitl.control.layout import CP_DIM, CS_DIM
from qdelay_sitl.control.params import load_controller_config
from qdelay_sitl.delay.site import MOTORS_DELAYED
from qdelay_sitl.model.dynamics import Plant, hover_state
from qdelay_sitl.sim.step import plant_steps


class InProcessBackend:
    """Plant + controller in this process: the status it gives the vehicle, the reference it applies.

    Args:
        vehicle_path / controller_path: TOML configs (defaults: the paper's vehicle,
            controllers/robust.toml: the measured-delay set GCS sessions flew until 2026-12-21;
            sessions over Zenoh (`sitl.toml`) now fly unknown_delay.toml).
        payload_kg: payload added to the true vehicle (the controller keeps its nominal m_hat).
        control_dt_s / physics_dt_s: control period and RK4 step [s].
        x0: initial state (default: at rest on the ground at the origin).
    """

    def __init__(
        self,
        vehicle_path: str | Path | None = None,
        controller_path: str | Path | None = None,
        payload_kg: float = 0.0,
        control_dt_s: float = 0.005,
        physics_dt_s: float = 0.001,
        x0: np.ndarray | None = None,
    ) -> None:
        vpath = Path(vehicle_path or config_file("vehicles/paper.toml"))
        cpath = Path(controller_path or config_file("controllers/robust.toml"))  # see Args
        self.vehicle = load_vehicle(vpath, payload_kg)
        self.cfg = load_controller_config(cpath)
        self.control_dt_s = control_dt_s
        self.substeps = max(1, int(round(control_dt_s / physics_dt_s)))
        self.plant = Plant(self.vehicle, None, hover_state() if x0 is None else x0, physics_dt_s, ground_z_m=0.0)
        self.tuning = LiveTuning(self.cfg, lambda c: Controller.from_config(c, self.vehicle, control_dt_s))
        self.ctrl = self.tuning.new_controller()
        self.rotor = np.zeros(4)
        self.ref: Reference | None = None
        self.plant_alive = True
        self.state_age_s = 0.0
        self.link_delay_s = 0.0
        self.t_rotor_out: float | None = None  # perf_counter() when the last rotor command was computed
        # the plant step's arguments that this side has none of, typed as PlantCore passes them (so the one
        # compiled plant step serves all three): no onboard loop (row, state), the rotor command written by
        # the step, and no divergence bound (its verdict is not used here)
        self._no_loop = (np.zeros(CP_DIM), np.zeros(CS_DIM))
        self._rotor_cmd = np.zeros(4)
        self._origin = np.zeros(3)

    # ------------------------------------------------------------------ the vehicle's seam
    def status(self) -> BackendSnapshot:
        """The vehicle's status now (the plant's state, fresh)."""
        return BackendSnapshot(
            t_s=self.plant.t_s,
            x=self.plant.x.copy(),
            state_age_s=self.state_age_s,
            plant_alive=self.plant_alive,
            rotor_rad_s=self.rotor.copy(),
            rotor_max_rad_s=self.vehicle.rotor_speed_max_rad_s,
            k_hat=self.ctrl.gains,
            link_delay_s=self.link_delay_s,
        )

    def apply(self, ref: Reference | None) -> None:
        """The vehicle's reference of this tick: the rotor command (None: motors off, controller reset)."""
        self.ref = ref
        if ref is None:
            self.rotor = np.zeros(4)
            self.ctrl.reset()
        else:
            self.rotor = np.asarray(self.ctrl.step(self.plant.t_s, self.plant.x, ref), dtype=float)
        self.t_rotor_out = time.perf_counter()

    # ------------------------------------------------------------------ stepping
    def advance(self) -> None:
        """One control period of physics with the current rotor command held: the plant step
        (``sim.step.plant_steps``) over ``substeps`` physics steps of control step k, the command being rotor
        speeds (``MOTORS_DELAYED``). ``self.plant`` keeps the state, the actual rotor speeds and the clock.

        The physics time of step j is ``k * substeps * dt + j * dt`` there and ``steps * dt`` in
        ``Plant.step``: they may differ in the last bit, and time enters only the disturbance, which is none
        here (a zero amplitude at frequency 0: the same zero at any finite time)."""
        p, n = self.plant, self.substeps
        row, state = self._no_loop
        plant_steps(MOTORS_DELAYED, True, row, state, p.x, p.rotor_rad_s, self.rotor, self._rotor_cmd,
                    p.steps // n, 0, n, n, p.dt_s, p.params, 0, self._origin, math.inf)
        p.steps += n
        p.t_s = p.steps * p.dt_s


class SimLoop:
    """Runs vehicle + backend in real time in a thread (``start`` / ``stop``), like the gateway loop.

    ``speed`` > 1 runs sim time faster than the wall clock (the vehicle still sees wall time)."""

    def __init__(self, vehicle, backend: InProcessBackend, speed: float = 1.0) -> None:
        self.vehicle, self.backend, self.speed = vehicle, backend, speed
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.overruns = 0
        self.ticks = 0

    def start(self) -> SimLoop:
        self._thread = threading.Thread(target=self._run, name="sim-loop", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        period = self.backend.control_dt_s / self.speed
        next_t = time.monotonic()
        while not self._stop.is_set():
            self.step(time.monotonic())
            self.ticks += 1
            next_t += period
            wait = next_t - time.monotonic()
            if wait > 0:
                self._stop.wait(wait)
            else:
                self.overruns += 1
                if wait < -0.5:
                    next_t = time.monotonic()

    def step(self, now_s: float) -> None:
        """One control tick at gateway time ``now_s`` [s]: vehicle tick, controller, plant."""
        with self.vehicle.lock:
            self.backend.apply(self.vehicle.tick(now_s, self.backend.status()))
        self.backend.advance()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
