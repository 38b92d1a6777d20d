"""The state path of the in-process link (qdelay_sitl/delay/directions.py, the runner's state line): a
state sample published at t reaches the controller at t + h_s, the round trip sees it, the default
(command path only) flies as before, and a controller on the state path really reads old state."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from qdelay_sitl.config.scenarios import load_scenario, resolve_controller_config
from qdelay_sitl.control.params import load_controller_config
from qdelay_sitl.delay import DelayProfile, LossModel, UniformJitter
from qdelay_sitl.delay.directions import STATE_SEQ_OFFSET, LinkDelays, link_delays, state_seen
from qdelay_sitl.delay.measurement import DelayMeasurement
from qdelay_sitl.sim.links import measurement_rows
from qdelay_sitl.sim.runner import RunSpec, run_batch
from qdelay_sitl.strict import ConfigError

DT = 0.001


@settings(max_examples=60, deadline=None)
@given(steps=st.lists(st.integers(0, 40), min_size=1, max_size=120), lost=st.lists(st.booleans(), max_size=120))
def test_given_any_state_delays_then_the_controller_reads_the_newest_sample_arrived_by_then(steps, lost):
    """Sample k, published at t_k with delay h_k, has arrived at t_m when t_k + h_k <= t_m; the controller
    reads the newest such sample (-1 before any), never an older one after a newer."""
    t = np.arange(len(steps)) * DT
    h = np.array(steps) * DT
    gone = np.zeros(t.size, bool)
    gone[: len(lost)] = lost[: t.size]
    seen = state_seen(t, h, gone)
    for m in range(t.size):
        arrived = [k for k in range(t.size) if not gone[k] and k + steps[k] <= m]
        assert seen[m] == (max(arrived) if arrived else -1)
    assert np.all(np.diff(seen) >= 0)


@pytest.mark.parametrize("h_s", [0.0, 0.05, 0.4])
def test_given_a_constant_state_delay_then_the_sample_published_at_t_arrives_at_t_plus_h(h_s):
    t = np.arange(1000) * DT
    seen = state_seen(t, np.full(t.size, h_s), np.zeros(t.size, bool))
    n = int(round(h_s / DT))
    assert np.all(seen[:n] == -1)
    np.testing.assert_array_equal(seen[n:], np.arange(t.size - n))


def test_given_a_share_then_each_direction_carries_its_part_with_its_own_jitter_and_loss():
    prof = DelayProfile.constant(0.4, jitter=UniformJitter(0.05, seed=2), loss=LossModel(0.1, seed=3))
    t = np.arange(4000) * DT
    seq = np.arange(t.size)
    cmd_only = link_delays(prof, t, seq, 0.0)
    # share 0 is eq (2) as it was: the profile's own delays and loss on the command path, bit for bit
    np.testing.assert_array_equal(cmd_only.h_cmd_s, prof.delays_s(t, seq))
    np.testing.assert_array_equal(cmd_only.lost_cmd, prof.lost(seq))
    assert not cmd_only.state_delayed and not cmd_only.lost_state.any()
    state_only = link_delays(prof, t, seq, 1.0)
    assert not state_only.h_cmd_s.any() and not state_only.lost_cmd.any() and state_only.state_delayed
    np.testing.assert_array_equal(state_only.h_state_s, prof.delays_s(t, seq + STATE_SEQ_OFFSET))
    half = link_delays(prof, t, seq, 0.5)
    np.testing.assert_allclose(half.h_cmd_s, 0.5 * cmd_only.h_cmd_s)
    np.testing.assert_allclose(half.h_state_s, 0.5 * state_only.h_state_s)
    assert not np.array_equal(half.lost_cmd, half.lost_state)  # independent draws
    assert abs(half.lost_state.mean() - 0.1) < 0.02
    with pytest.raises(ValueError, match="state_share"):
        link_delays(prof, t, seq, 1.5)


def test_given_the_delay_on_the_state_path_then_the_round_trip_pings_cross_it():
    t = np.arange(3000) * DT
    links = [link_delays(DelayProfile.constant(0.4), t, np.arange(t.size), 1.0)]
    est = measurement_rows([DelayMeasurement(source="round_trip")], t, DT, links)[0, 2:]
    first = np.argmax(np.isfinite(est))
    assert first * DT == pytest.approx(0.4, abs=2 * DT)  # the first ping's answer is 0.4 s on the way back
    np.testing.assert_allclose(est[first:], 0.4)


def _spec(name: str, share: float, ctrl: str = "unknown_delay", meas: DelayMeasurement | None = None,
          duration_s: float = 6.0) -> RunSpec:
    s = load_scenario(name, overrides={"duration_s": duration_s, "delay_state_share": share})
    cfg = load_controller_config(resolve_controller_config(ctrl))
    return RunSpec(dataclasses.replace(s, controller=cfg, delay_measurement=meas), "adaptive", "position")


def test_given_an_undelayed_state_path_forced_through_the_state_line_then_the_flight_is_the_default_bit_for_bit(
        monkeypatch):
    """The state line with zero delay hands the controller the state it would have read anyway: the
    default path (command only) and the state line's path give the same flight, bit for bit."""
    default = run_batch([_spec("table3/variable", 0.0, "measured"), _spec("table2/0.4", 0.0)])
    monkeypatch.setattr(LinkDelays, "state_delayed", property(lambda self: True))
    forced = run_batch([_spec("table3/variable", 0.0, "measured"), _spec("table2/0.4", 0.0)])
    for a, b in zip(default, forced, strict=True):
        np.testing.assert_array_equal(a.p_enu_m, b.p_enu_m)
        np.testing.assert_array_equal(a.k_hat_p, b.k_hat_p)


def test_given_a_constant_delay_on_the_state_path_then_a_controller_told_nothing_flies_the_command_path_flight():
    """A controller told only the bound answers the state sample stamped t_j; on the state path (0.4 s)
    its command acts at t_j + 0.4 s, as the command path's does: the same flight, bit for bit, and not
    the undelayed one (the controller does read 0.4 s old state)."""
    cmd, state, none = run_batch([_spec("table2/0.4", 0.0), _spec("table2/0.4", 1.0), _spec("table2/0", 1.0)])
    assert not state.diverged
    np.testing.assert_array_equal(state.p_enu_m, cmd.p_enu_m)
    assert np.max(np.abs(state.p_enu_m - none.p_enu_m)) > 0.01


def test_given_the_delay_on_the_state_path_then_the_echo_misses_it_and_the_round_trip_does_not():
    """The plant's echo is the command path's delay (0 here), so a controller told it predicts nothing
    across 0.4 s of state age; told the round trip it flies as on the command path (within 5 mm rms)."""
    echo, rtt = run_batch([_spec("table2/0.4", 1.0, "measured", None, 12.0),
                           _spec("table2/0.4", 1.0, "measured", DelayMeasurement(source="round_trip"), 12.0)])
    ref = run_batch([_spec("table2/0.4", 0.0, "measured", DelayMeasurement(source="round_trip"), 12.0)])[0]
    assert not rtt.diverged
    np.testing.assert_allclose(rtt.rmse_m, ref.rmse_m, atol=0.005)
    assert echo.diverged or max(echo.rmse_m) > 2.0 * max(rtt.rmse_m)


def test_given_jitter_and_loss_on_the_state_path_then_the_controllers_read_the_newest_sample_every_step():
    """50 ms of jitter on 1 ms samples reorders them all the time and 5 % are lost: the controller keeps
    answering every step from the newest sample it holds (its predictor's ring stays one command a step),
    so the flight stays what the command path's is, within centimetres, for the bound-only headline and
    for measured.toml told the round trip."""
    delay = {"kind": "paper_variable", "jitter": {"kind": "uniform", "width_s": 0.05, "seed": 5},
             "loss": {"probability": 0.05, "seed": 6}}
    specs = []
    for share in (0.0, 1.0):
        for ctrl, meas in (("unknown_delay", None), ("measured", DelayMeasurement(source="round_trip"))):
            s = load_scenario("table2/variable", overrides={"duration_s": 20.0, "delay_state_share": share,
                                                              "delay": delay})
            cfg = load_controller_config(resolve_controller_config(ctrl))
            specs.append(RunSpec(dataclasses.replace(s, controller=cfg, delay_measurement=meas), "adaptive",
                                 "position"))
    runs = run_batch(specs)
    for cmd, state in zip(runs[:2], runs[2:], strict=True):
        assert not state.diverged, state.outcome
        np.testing.assert_allclose(state.rmse_m, cmd.rmse_m, atol=0.03)


def test_given_a_state_share_when_the_sitl_processes_load_it_then_it_is_taken_unless_plant_delay_path_says_it_too():
    """The processes fly the share as the in-process runner does (the plant splits [delay] between its two
    lines, delay/directions.py ``direction_profiles``); with [plant] delay_path = "state" | "both" it would
    say twice what rides the state path: refused, naming the key. Out of [0, 1]: refused."""
    from qdelay_sitl.config.sitl import load_sitl_config

    cfg, scen = load_sitl_config(None, scenario="table2/0.2", extra={"overrides": {"delay_state_share": 1.0}})
    assert scen.delay_state_share == 1.0
    plant = {"delay_path": "both", "state_delay": {"kind": "constant", "delay_s": 0.1}}
    with pytest.raises(ConfigError, match="delay_state_share"):
        load_sitl_config(None, scenario="table2/0.2",
                         extra={"overrides": {"delay_state_share": 0.5}, "plant": plant})
    with pytest.raises(ConfigError, match="delay_state_share"):
        load_scenario("table2/0.2", overrides={"delay_state_share": 1.5})


@pytest.mark.parametrize("share", [0.0, 0.5, 1.0])
def test_given_a_share_then_the_plant_lines_profiles_answer_what_the_runner_reads(share):
    """``direction_profiles`` (the SITL plant's command and state lines) answer ``link_delays`` (the
    in-process runner's arrays) bit for bit, sample by sample as a ``DelayLine`` asks, jitter and loss too."""
    from qdelay_sitl.delay.directions import direction_profiles

    prof = DelayProfile.constant(0.4, jitter=UniformJitter(0.05, seed=2), loss=LossModel(0.1, seed=3))
    t = np.arange(500) * DT
    seq = np.arange(t.size)
    ln = link_delays(prof, t, seq, share)
    cmd, state = direction_profiles(prof, share)
    for p, h, lost in ((cmd, ln.h_cmd_s, ln.lost_cmd), (state, ln.h_state_s, ln.lost_state)):
        if p is None:
            assert not h.any() and not np.asarray(lost).any()
            continue
        one = np.array([p.delays_s(t[i : i + 1], seq[i : i + 1])[0] for i in range(t.size)])
        np.testing.assert_array_equal(one, h)
        np.testing.assert_array_equal(p.lost(seq), lost)
