"""The realtime plant's crash rules (plant/crash.py): which ground a session simulates, that a flight above it
is bit-identical to one without ground, that a cut vehicle comes to rest on it, and when leaving the
divergence bound still ends a flight."""

from __future__ import annotations

import math

import numpy as np

from plant.core import PlantCore
from plant.crash import divergence_ends_session, session_ground_z_m
from qdelay_sitl.config.scenarios import load_scenario

OVERRIDES = {"duration_s": 2.0, "sim": {"control_dt_s": 0.004}}


def _core(name: str = "table1/0", **over) -> PlantCore:
    return PlantCore(load_scenario(name, overrides={**OVERRIDES, **over}), "full", None)


def _fly(core: PlantCore, steps: int, rotor_cmd: np.ndarray | None = None) -> np.ndarray:
    """``steps`` lockstep control steps holding the controller's trim (or ``rotor_cmd``); z per step [m]."""
    z = []
    for k in range(steps):
        core.push_command(k, core.hold0 if rotor_cmd is None else rotor_cmd)
        core.step_lockstep()
        z.append(core.x[2])
    return np.asarray(z)


def test_given_paper_scenario_then_session_ground_is_the_trajectorys_lowest_point_its_start():
    core = _core()
    assert core.scenario.ground_z_m is None
    assert session_ground_z_m(None, core.ref_p, core.x) == 0.0  # p_d(0) = (1, -1, 0), z >= 0 after


def test_given_scenario_with_ground_then_session_ground_is_the_scenarios():
    core = _core("sitl", ground_z_m=-0.5)
    assert session_ground_z_m(core.scenario.ground_z_m, core.ref_p, core.x) == -0.5


def test_given_flight_above_the_session_ground_then_states_are_bit_identical_to_no_ground():
    free, grounded = _core(), _core()
    grounded.pp.ground_z[0] = session_ground_z_m(None, grounded.ref_p, grounded.x)
    z = _fly(free, 100)
    _fly(grounded, 100)
    assert z.min() > 0.0  # never touched it (starts climbing at v_d(0) = 2.1 m/s)
    assert np.array_equal(free.x, grounded.x) and np.array_equal(free.rotor, grounded.rotor)


def test_given_rotors_cut_in_flight_then_vehicle_rests_on_the_session_ground_and_the_flight_goes_on():
    core = _core(duration_s=4.0)
    core.pp.ground_z[0] = 0.0
    _fly(core, 100)  # climbing
    cut = np.full(4, core.scenario.vehicle.rotor_speed_min_rad_s)
    z = _fly(core, 600, cut)  # 2.4 s: falls from ~1 m in under a second, then lies there
    assert z[-1] == 0.0 and np.all(z[-200:] == 0.0)
    assert np.all(core.x[3:6] == 0.0) and np.all(core.x[10:13] == 0.0)  # at rest
    assert core.stopped_at == -1 and not core.done  # within the bound: the flight goes on


def test_given_gcs_session_then_leaving_the_bound_does_not_stop_but_a_nonfinite_state_does():
    assert divergence_ends_session("off") and not divergence_ends_session("px4")
    assert not divergence_ends_session("ardupilot")
    paper, gcs = _core(), _core()
    gcs.divergence_stops = False
    for core in (paper, gcs):
        core.x[0] += 50.0  # far outside the 10 m bound of the scenario's trajectory
        core.end_step()
    assert paper.stopped_at == 0 and gcs.stopped_at == -1
    gcs.x[0] = math.nan
    gcs.end_step()
    assert gcs.stopped_at == 1
