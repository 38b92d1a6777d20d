"""Plant core (no I/O): when the delay line is read and when the onboard attitude loop ticks."""

from __future__ import annotations

import numpy as np
import pytest

import plant.core
from plant.core import GridProfile, PlantCore
from qdelay_sitl.config.scenarios import load_scenario
from qdelay_sitl.delay import DelayProfile
from qdelay_sitl.delay.noise import DuplicationModel, LossModel, UniformJitter
from qdelay_sitl.delay.site import POSITION_DELAYED
from qdelay_sitl.sim.step import initial_hold, initial_state

OVERRIDES = {"duration_s": 1.0, "delay_on": "position", "sim": {"control_dt_s": 0.004}}


def _outer_core(realtime: bool) -> PlantCore:
    scen = load_scenario("table2/0.2", overrides=OVERRIDES)
    return PlantCore(scen, "outer", DelayProfile.constant(0.0), pop_every_substep=realtime,
                     controller_kind="lee")


def _count_ticks(core: PlantCore, monkeypatch) -> list[int]:
    """The control step of every onboard attitude-loop tick: a plant step (``sim.step.plant_steps``) asked to
    turn the applied outer command into rotor speeds (``tick``) through the attitude loop (code 1)."""
    ticks: list[int] = []
    inner = plant.core.plant_steps

    def counted(code, tick, *rest):
        if tick and code == POSITION_DELAYED:
            ticks.append(core.k)
        return inner(code, tick, *rest)

    monkeypatch.setattr(plant.core, "plant_steps", counted)
    return ticks


def _climb(core: PlantCore) -> np.ndarray:
    hold = core.hold0.copy()
    hold[2] += 2.0  # more thrust than the trim: a visibly different rotor command
    return hold


def test_given_realtime_outer_when_command_arrives_mid_step_then_onboard_loop_applies_it_at_that_physics_step(
    monkeypatch,
):
    core = _outer_core(realtime=True)
    ticks = _count_ticks(core, monkeypatch)
    dtp = core.dtp
    cmd = core.begin_step(0.0)  # ticks once on the held trim
    trim_rotor = cmd.copy()
    cmd = core.physics(0, cmd, 0.0)
    core.push_command(0, _climb(core), t_arrival_s=1.5 * dtp)  # arrives between physics steps 1 and 2
    cmd = core.physics(1, cmd, 1.0 * dtp)
    assert core.line.stats.last_seq == -1 and np.array_equal(cmd, trim_rotor) and len(ticks) == 1
    cmd = core.physics(2, cmd, 2.0 * dtp)
    assert core.line.stats.last_seq == 0  # applied at the first physics step after its arrival
    assert len(ticks) == 2 and np.all(cmd > trim_rotor)  # and the onboard loop turned it into rotor speeds


def test_given_realtime_outer_without_new_commands_then_onboard_loop_ticks_every_one_and_a_half_periods(
    monkeypatch,
):
    core = _outer_core(realtime=True)
    ticks = _count_ticks(core, monkeypatch)
    for k in range(10):
        t0 = k * core.dtc
        cmd = core.begin_step(t0)
        for j in range(core.substeps):
            cmd = core.physics(j, cmd, t0 + j * core.dtp)
        core.end_step()
    steps = 10 * core.substeps
    assert len(ticks) == 1 + (steps - 1) // core._tick_timeout  # never starved, never more than needed


def test_given_lockstep_outer_then_onboard_loop_ticks_exactly_once_per_control_step(monkeypatch):
    core = _outer_core(realtime=False)
    ticks = _count_ticks(core, monkeypatch)
    for k in range(25):
        core.push_command(k, core.hold0)
        core.step_lockstep()
    assert ticks == list(range(25))


def test_core_starts_from_the_runners_initial_state_and_hold():
    scen = load_scenario("table2/0.2", overrides=OVERRIDES)
    core = PlantCore(scen, "outer", controller_kind="lee")
    assert np.array_equal(core.x, initial_state(scen))
    assert np.array_equal(core.hold0, initial_hold(scen, scen.controller.with_kind("lee"), "position"))


@pytest.mark.parametrize("profile", [
    DelayProfile.paper_variable(),
    DelayProfile.constant(0.05, jitter=UniformJitter(0.01, seed=3), loss=LossModel(0.2, seed=4),
                          duplication=DuplicationModel(0.3, seed=5)),
], ids=["paper-variable", "constant-jitter-loss-dup"])
def test_grid_profile_answers_one_sample_queries_as_the_runners_vectorised_evaluation(profile):
    dtc, n = 0.004, 500
    grid = GridProfile(profile, n, dtc)
    seq = np.arange(n)
    h, lost, dup = profile.delays_s(seq * dtc, seq), profile.lost(seq), profile.duplicated(seq)
    assert lost.any() and dup.any() or profile.loss is None
    for k in range(n):
        t = np.array([k * dtc])
        assert grid.delays_s(t, np.array([k]))[0] == h[k]
        assert grid.delays_s(t, np.array([k]))[0] == pytest.approx(profile.delays_s(t, np.array([k]))[0], abs=1e-15)
        assert grid.lost(np.array([k]))[0] == lost[k]
        assert bool(grid.duplicated(k).any()) == dup[k]
    for k in (n, n + 7):  # past the grid, and off the grid: passed through
        t = np.array([k * dtc])
        assert np.array_equal(grid.delays_s(t, np.array([k])), profile.delays_s(t, np.array([k])))
        assert np.array_equal(grid.lost(np.array([k])), profile.lost(np.array([k])))
    off = np.array([0.0011])
    assert np.array_equal(grid.delays_s(off, np.array([1])), profile.delays_s(off, np.array([1])))
    assert grid.describe() == profile.describe()
