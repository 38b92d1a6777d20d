"""The pytest kit's in-process backend flies the closed loop's plant step (``sim.step.plant_steps``): a
control period is the model's physics step held ``substeps`` times, bit for bit, and a scripted flight
on a synthetic clock (no thread, no wall clock) takes off, goes where it is sent and lands."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gateway.mavlink.config import MavlinkConfig
from gateway.mavlink.flight import Health
from gateway.mavlink.vehicle import MavlinkVehicle
from qdelay_sitl.model.dynamics import Plant
from qdelay_sitl.testing.mavlink_backend import InProcessBackend, SimLoop

pytestmark = pytest.mark.timeout(300)

speed = st.floats(0.0, 1200.0, allow_nan=False)


@settings(max_examples=30, deadline=None)  # the first example loads the kernels from numba's cache
@given(st.lists(st.tuples(speed, speed, speed, speed), min_size=1, max_size=6), st.floats(0.0, 0.5))
def test_given_rotor_commands_then_a_kit_control_period_is_the_models_physics_step_held_bit_for_bit(cmds, payload):
    backend = InProcessBackend(payload_kg=payload, control_dt_s=0.004)
    x0 = backend.plant.x.copy()
    x0[2] = 5.0  # in the air (the ground is at 0 m): the rotors move it
    backend.plant.x[:] = x0
    mirror = Plant(backend.vehicle, None, x0, backend.plant.dt_s, ground_z_m=0.0)
    for c in cmds:
        backend.rotor = np.array(c)
        backend.advance()
        for _ in range(backend.substeps):
            mirror.step(np.array(c))
        assert backend.plant.x.tobytes() == mirror.x.tobytes()
        assert backend.plant.rotor_rad_s.tobytes() == mirror.rotor_rad_s.tobytes()
        assert backend.plant.t_s == mirror.t_s and backend.plant.steps == mirror.steps


def test_given_a_scripted_kit_flight_then_it_takes_off_flies_to_the_target_and_lands():
    dt = 0.005
    backend = InProcessBackend(control_dt_s=dt)
    vehicle = MavlinkVehicle(MavlinkConfig(links=("udpin:127.0.0.1:0",)), backend.tuning)
    loop = SimLoop(vehicle, backend)  # stepped here, on sim time; never started
    fm, ok = vehicle.manager, Health(True, True)
    t = 0.0

    def fly(seconds: float) -> np.ndarray:
        nonlocal t
        xs = []
        for _ in range(int(round(seconds / dt))):
            t += dt
            loop.step(t)
            xs.append(backend.plant.x.copy())
        return np.array(xs)

    try:
        assert fm.arm(t, backend.plant.x, ok).accepted
        assert fm.takeoff(t, backend.plant.x, ok, 2.0).accepted
        up = fly(6.0)
        assert abs(up[-1, 2] - 2.0) < 0.1 and np.all(np.isfinite(up))
        target = np.array([3.0, 2.0, 2.5])
        assert fm.reposition(t, backend.plant.x, target, 0.5, True).accepted
        there = fly(8.0)
        assert np.linalg.norm(there[-1, 0:3] - target) < 0.1
        assert fm.land(t, backend.plant.x).accepted
        down = fly(10.0)
        assert down[-1, 2] == pytest.approx(0.0, abs=0.02)
        assert np.linalg.norm(down[-1, 0:2] - target[0:2]) < 0.2  # landed where it was
    finally:
        vehicle.close()
