"""Ground-station sessions with no end (``duration_s = inf``): lazy reference and delay grids, the plant
core never "done" by length, and the configs that may not have it refused clearly."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from plant.core import GridProfile, PlantCore
from qdelay_sitl.config.scenarios import load_scenario
from qdelay_sitl.console.settings import load_sitl_config
from qdelay_sitl.delay import profile_from_config
from qdelay_sitl.sim.runner import RunSpec, run_batch
from qdelay_sitl.strict import ConfigError
from qdelay_sitl.trajectories import TRAJECTORIES, ReferenceChunks, reference_grid

JITTER_LOSS = {"kind": "paper_variable", "jitter": {"kind": "uniform", "width_s": 0.01, "seed": 3},
               "loss": {"probability": 0.2, "seed": 4}, "duplication": {"probability": 0.1, "seed": 5}}


def test_given_the_sitl_scenario_when_loaded_then_it_has_no_end():
    s = load_scenario("sitl")
    assert s.duration_s == math.inf
    core = PlantCore(s, split="outer")
    assert core.k_steps is None and not core.done and "without end" in core.length_text
    with pytest.raises(ValueError, match="inf"):
        reference_grid(s)


def test_given_no_end_when_reference_read_across_chunks_then_it_is_the_trajectory_on_the_grid():
    s = load_scenario("table2/0", overrides={"duration_s": math.inf})
    ref = ReferenceChunks(s, chunk_steps=50)
    ks = np.arange(0, 260)
    p, v, a, yaw = TRAJECTORIES[s.trajectory](ks * s.control_dt_s)
    for k in [*ks, 3, 120, 7]:  # forwards over four chunk boundaries, then back
        pk, vk, ak, yk = ref.at(int(k))
        np.testing.assert_allclose(pk, p[k], rtol=0, atol=1e-15)
        np.testing.assert_allclose(np.concatenate([vk, ak, [yk]]), np.concatenate([v[k], a[k], [yaw[k]]]),
                                   rtol=0, atol=1e-15)
        np.testing.assert_array_equal(ref.p(int(k)), pk)
    assert ref.on_grid(10**9) and not ref.on_grid(-1)


def test_given_a_duration_when_reference_chunks_built_then_they_are_the_reference_grid_itself():
    s = load_scenario("table2/0", overrides={"duration_s": 0.5})
    ref = ReferenceChunks(s)
    _, p, v, a, yaw = reference_grid(s)
    assert ref.k_steps == len(p) and not ref.on_grid(len(p))
    for k in (0, 17, len(p) - 1):
        got = ref.at(k)
        for g, w in zip(got, (p[k], v[k], a[k], yaw[k]), strict=True):
            np.testing.assert_array_equal(g, w)


@settings(max_examples=25, deadline=None)
@given(seqs=st.lists(st.integers(0, 400), min_size=1, max_size=60), chunk=st.integers(1, 70))
def test_given_no_end_when_the_delay_table_is_chunked_then_it_answers_as_the_whole_grid(seqs, chunk):
    profile = profile_from_config(JITTER_LOSS, ".")
    dtc = 0.004
    whole = GridProfile(profile, 401, dtc)
    chunked = GridProfile(profile, None, dtc, chunk_steps=chunk)
    for k in seqs:  # any order: newer seqs move the chunk on, older ones go to the profile
        t = np.array([k * dtc])
        sq = np.array([k])
        np.testing.assert_array_equal(chunked.delays_s(t, sq), whole.delays_s(t, sq))
        np.testing.assert_array_equal(chunked.lost(sq), whole.lost(sq))
        np.testing.assert_array_equal(chunked.duplicated(sq), whole.duplicated(sq))
        assert bool(chunked.duplicated(k)) == bool(whole.duplicated(k))


def test_given_no_end_when_many_steps_flown_then_the_core_goes_on_past_the_first_chunks():
    s = load_scenario("sitl", overrides={"sim": {"control_dt_s": 0.004}})
    core = PlantCore(s, split="outer", command_profile=None)
    core.reference = ReferenceChunks(s, chunk_steps=40)  # small chunks: cross several
    for k in range(200):
        core.push_command(k, core.hold0)
        core.step_lockstep()
    assert core.k == 200 and not core.done and core.stopped_at == -1
    assert np.isfinite(core.x).all() and len(core.log.step) == 100


def test_given_no_end_when_a_scripted_flight_is_configured_then_it_is_refused(tmp_path):
    cfg = tmp_path / "sitl.toml"
    cfg.write_text('scenario = "sitl"\nmode = "realtime"\n[gateway]\nmavlink = "off"\n')
    with pytest.raises(ConfigError, match="duration_s.*ground-station"):
        load_sitl_config(cfg)
    cfg.write_text('scenario = "sitl"\nmode = "lockstep"\n[gateway]\nmavlink = "off"\n')
    with pytest.raises(ConfigError, match="duration_s"):
        load_sitl_config(cfg)
    cfg.write_text('scenario = "sitl"\n[overrides]\nduration_s = 30.0\n[gateway]\nmavlink = "off"\n')
    _, scen = load_sitl_config(cfg)  # a duration: a scripted flight again
    assert scen.duration_s == 30.0


def test_given_no_end_when_flown_in_process_then_the_runner_refuses_with_a_clear_error():
    with pytest.raises(ValueError, match="duration_s = inf"):
        run_batch([RunSpec(load_scenario("sitl"), "adaptive", None)])


def test_given_a_ground_station_config_when_loaded_then_it_accepts_no_end():
    cfg, scen = load_sitl_config("gcs")
    assert scen.duration_s == math.inf and cfg.gateway.mavlink == "px4" and cfg.mode == "realtime"
