"""Delay profiles, the delay-line rule (schedule and DelayLine), traces and config errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from qdelay_sitl.delay import (
    ARRIVAL_TOL_S,
    DelayLine,
    DelayProfile,
    DuplicationModel,
    GaussianJitter,
    LossModel,
    PaperVariableDelay,
    TraceDelay,
    UniformJitter,
    profile_from_config,
    schedule,
)
from qdelay_sitl.strict import ConfigError

REPO = Path(__file__).resolve().parents[1]
FAST = settings(max_examples=40, deadline=None)


def reference_applied(t_send, delay, lost, t_apply, tol=1e-9):
    """Brute force of the rule: highest index among the samples arrived by t, -1 if none."""
    arrival = np.where(lost, np.inf, t_send + delay)
    out = []
    for t in t_apply:
        arrived = np.nonzero(arrival <= t + tol)[0]
        out.append(int(arrived.max()) if arrived.size else -1)
    return np.array(out, dtype=np.int64)


def run_line(line, t_send, t_apply, t_arrival=None):
    """Drive a DelayLine causally: push every sample sent by t (within the arrival tolerance, since one
    sent at t + 1e-16 with zero delay counts as arrived at t), then pop at t. Values are the seq."""
    applied, k = [], 0
    for t in t_apply:
        while k < len(t_send) and t_send[k] <= t + ARRIVAL_TOL_S:
            line.push(k, float(t_send[k]), k, None if t_arrival is None else float(t_arrival[k]))
            k += 1
        v = line.pop_applied(float(t))
        applied.append(-1 if v is None else v)
    return np.array(applied, dtype=np.int64)


# -- a random scenario: send grid, delays that overtake, losses ----------------------------------------
@st.composite
def link_scenarios(draw):
    k = draw(st.integers(1, 60))
    dt = draw(st.sampled_from([0.001, 0.01, 0.05]))
    t_send = np.arange(k) * dt
    delay = np.array(draw(st.lists(st.floats(0.0, 0.3), min_size=k, max_size=k)))
    lost = np.array(draw(st.lists(st.booleans(), min_size=k, max_size=k)))
    m = draw(st.integers(1, 80))
    t_apply = np.sort(np.array(draw(st.lists(st.floats(0.0, k * dt + 0.4), min_size=m, max_size=m))))
    return t_send, delay, lost, t_apply


@FAST
@given(link_scenarios())
def test_schedule_applies_the_newest_arrived_sample_and_never_goes_back(sc):
    t_send, delay, lost, t_apply = sc
    idx = schedule(t_send, delay, lost, t_apply)
    np.testing.assert_array_equal(idx, reference_applied(t_send, delay, lost, t_apply))
    assert np.all(np.diff(idx) >= 0), "a lower seq was applied after a higher one"
    applied = idx[idx >= 0]
    assert not np.any(lost[applied]), "a lost sample was applied"


@FAST
@given(link_scenarios())
def test_delay_line_matches_schedule_with_measured_arrival_plus_injected_delay(sc):
    t_send, delay, lost, t_apply = sc
    transport = 0.5 * delay  # split each delay into a measured transport part and an injected part
    injected = delay - transport

    class Fixed:  # a profile-shaped unit fake: per-seq injected delay and loss from arrays
        max_delay_s = float(delay.max())

        def delays_s(self, t, seq):
            return injected[np.asarray(seq)]

        def lost(self, seq):
            return lost[np.asarray(seq)]

    line = DelayLine(Fixed())
    got = run_line(line, t_send, t_apply, t_arrival=t_send + transport)
    # arrival = measured arrival + injected, summed in that order as the line does (bit-equal floats)
    expected = schedule(t_send + transport, injected, lost, t_apply)
    np.testing.assert_array_equal(got, expected)
    s = line.stats
    assert s.lost == int(lost[: s.pushed].sum())  # samples pushed are seq 0..pushed-1
    assert s.received == s.applied + s.superseded + s.out_of_order + s.pending


profile_configs = st.fixed_dictionaries(
    {"kind": st.sampled_from(["constant", "paper_variable"])},
    optional={
        "jitter": st.one_of(
            st.fixed_dictionaries({"kind": st.just("uniform"), "width_s": st.floats(0.0, 0.5),
                                   "seed": st.integers(0, 2**40)}),
            st.fixed_dictionaries({"kind": st.just("gaussian"), "sigma_s": st.floats(0.0, 0.2),
                                   "seed": st.integers(0, 2**40)})),
        "loss": st.fixed_dictionaries({"probability": st.floats(0.0, 0.5), "seed": st.integers(0, 99)},
                                      optional={"burst": st.fixed_dictionaries(
                                          {"probability": st.floats(0.0, 0.2),
                                           "mean_length": st.floats(1.0, 6.0)})}),
    },
).map(lambda c: {**c, "delay_s": 0.1} if c["kind"] == "constant" else {**c, "period_s": 2.0})


@FAST
@given(profile_configs, st.integers(1, 300), st.sampled_from([0.001, 0.01]))
def test_delay_line_and_schedule_agree_on_random_profiles(cfg, k, dt):
    profile = profile_from_config(cfg, REPO)
    t_send = np.arange(k) * dt
    seq = np.arange(k)
    t_apply = np.arange(0.0, k * dt + profile.max_delay_s + 2 * dt, dt / 2)
    expected = schedule(t_send, profile.delays_s(t_send, seq), profile.lost(seq), t_apply)
    line = DelayLine(profile)
    got = run_line(line, t_send, t_apply)
    np.testing.assert_array_equal(got, expected)
    assert line.stats.pending == 0  # popped past the last arrival
    s = line.stats
    assert s.received == s.applied + s.superseded + s.out_of_order


def test_schedule_batch_axis_equals_row_by_row():
    rng = np.random.default_rng(3)
    t_send = np.arange(200) * 0.01
    delay = rng.uniform(0.0, 0.5, size=(5, 200))
    lost = rng.random((5, 200)) < 0.2
    t_apply = np.linspace(-0.1, 3.0, 97)
    batch = schedule(t_send, delay, lost, t_apply)
    assert batch.shape == (5, 97)
    for r in range(5):
        np.testing.assert_array_equal(batch[r], schedule(t_send, delay[r], lost[r], t_apply))


def test_constant_delay_applies_exactly_u_of_t_minus_h():
    dt, h = 0.001, 0.2
    t = np.arange(3000) * dt
    profile = DelayProfile.constant(h)
    seq = np.arange(t.size)
    idx = schedule(t, profile.delays_s(t, seq), profile.lost(seq), t)
    lag = round(h / dt)
    assert np.all(idx[:lag] == -1)
    np.testing.assert_array_equal(idx[lag:], seq[:-lag])
    np.testing.assert_array_equal(run_line(DelayLine(profile), t, t), idx)


def test_delay_line_holds_the_last_value_and_starts_empty():
    line = DelayLine(DelayProfile.constant(0.5))
    line.push(0, 0.0, "a")
    assert line.pop_applied(0.49) is None  # nothing arrived: the caller picks the initial hold
    assert line.applied_seq == -1
    assert line.pop_applied(0.5) == "a"
    line.push(1, 1.0, "b")
    assert [line.pop_applied(t) for t in (0.6, 1.0, 1.49)] == ["a", "a", "a"]  # held, b not yet arrived
    assert line.pop_applied(1.5) == "b"
    assert line.pop_applied(100.0) == "b"  # nothing newer: hold forever
    assert (line.stats.applied, line.stats.last_seq) == (2, 1)
    assert line.stats.last_delay_s == pytest.approx(0.5)


def test_overtaken_sample_is_discarded_and_counted_out_of_order():
    line = DelayLine()
    line.push(0, 0.0, "old", t_arrival_s=1.0)  # slow
    line.push(1, 0.1, "new", t_arrival_s=0.3)  # overtakes
    assert line.pop_applied(0.5) == "new"
    assert line.pop_applied(2.0) == "new"  # old arrived at 1.0 but must not replace new
    assert line.stats.out_of_order == 1
    assert line.stats.applied == 1
    line.push(0, 0.0, "old again", t_arrival_s=2.0)
    assert line.stats.duplicated == 1
    line.push(2, 0.2, "late", t_arrival_s=3.0)
    assert line.pop_applied(2.5) == "new"
    line.push(3, 0.3, "overtaker", t_arrival_s=2.6)
    assert line.pop_applied(2.7) == "overtaker"
    assert not line.push(2, 0.2, "late", t_arrival_s=3.0)  # duplicate of a pending-then-stale seq
    line.push(4, 0.4, "x", t_arrival_s=4.0)
    assert line.pop_applied(3.5) == "overtaker" and line.stats.out_of_order == 2 and line.stats.pending == 1


def test_sample_older_than_the_applied_one_is_discarded_on_push_without_using_memory():
    line = DelayLine()
    line.push(1, 0.1, "new", t_arrival_s=0.1)
    assert line.pop_applied(0.2) == "new"
    line.push(0, 0.0, "old", t_arrival_s=0.3)
    assert (line.stats.out_of_order, line.stats.pending) == (1, 0)
    assert line.pop_applied(1.0) == "new"


def test_duplicates_are_counted_and_never_change_what_is_applied():
    profile = DelayProfile.paper_variable(2.0, jitter=UniformJitter(0.3, seed=5),
                                          loss=LossModel(0.1, seed=6))
    dup_profile = DelayProfile(profile.base, profile.jitter, profile.loss, DuplicationModel(0.3, seed=7))
    t = np.arange(400) * 0.01
    plain, dup_line = DelayLine(profile), DelayLine(dup_profile)
    n_dup = 0
    out_plain, out_dup = [], []
    for k, tk in enumerate(t):
        plain.push(k, tk, k)
        dup_line.push(k, tk, k)
        if dup_profile.duplicated(k):
            dup_line.push(k, tk, k)
            n_dup += 1
        out_plain.append(plain.pop_applied(tk))
        out_dup.append(dup_line.pop_applied(tk))
    assert out_dup == out_plain
    assert n_dup > 50 and dup_line.stats.duplicated == n_dup and plain.stats.duplicated == 0


def test_pending_memory_is_bounded_and_overflow_counted():
    line = DelayLine(DelayProfile.constant(10.0), max_pending=8)
    accepted = [line.push(k, k * 0.001, k) for k in range(20)]
    assert sum(accepted) == 8 and line.stats.overflow == 12 and line.stats.pending == 8
    assert line.pop_applied(11.0) == 7  # the newest of the accepted ones


def test_bad_push_raises_and_changes_nothing():
    line = DelayLine(DelayProfile.constant(0.1))
    for bad in [dict(seq=-1, t_send_s=0.0), dict(seq=1.5, t_send_s=0.0), dict(seq=0, t_send_s=float("nan")),
                dict(seq=0, t_send_s=0.0, t_arrival_s=float("inf"))]:
        with pytest.raises(ValueError):
            line.push(value="x", **bad)
    assert line.stats.pushed == 0 and line.stats.pending == 0
    assert line.push(0, 0.0, "x")  # seq 0 still free


def test_schedule_rejects_negative_or_nan_delays():
    for bad in (-0.1, float("nan")):
        with pytest.raises(ValueError):
            schedule(np.zeros(2), np.array([0.1, bad]), None, np.array([1.0]))


# -- profiles -------------------------------------------------------------------------------------------
def test_paper_variable_spans_0_to_0_8_s_with_mean_0_4_s_over_60_s():
    base = PaperVariableDelay()
    t = np.arange(0.0, 60.0, 1e-3)
    h = base.h_s(t)
    assert h.min() >= 0.0 and h.max() <= 0.8
    assert h.min() < 1e-6 and h.max() > 0.8 - 1e-6
    assert abs(h.mean() - 0.4) < 1e-3
    assert np.abs(np.diff(h) / 1e-3).max() <= base.max_rate + 1e-9 and base.max_rate < 0.2


def test_paper_variable_delay_seen_at_application_time_also_averages_0_4_s():
    # eq (2) indexes h by the application time; the rule attaches it at send time. Over whole periods the
    # application-time mean is the same 0.4 s (package docstring).
    dt = 1e-3
    t = np.arange(0.0, 60.0 + 1.0, dt)
    profile = DelayProfile.paper_variable()
    idx = schedule(t, profile.delays_s(t, np.arange(t.size)), None, t)
    window = (t >= 1.0) & (t < 61.0)  # 60 s = 3 periods of application time
    seen = t[window] - t[idx[window]]
    assert abs(seen.mean() - 0.4) < 2e-3 and seen.max() <= 0.8 + dt


@pytest.mark.parametrize("make_jitter", [lambda: UniformJitter(0.05, seed=11, offset_s=0.01),
                                         lambda: GaussianJitter(0.02, seed=12)])
def test_jitter_loss_and_duplicates_are_identical_online_and_vectorised(make_jitter):
    def make():
        return DelayProfile.paper_variable(
            jitter=make_jitter(),
            loss=LossModel(0.05, seed=3, burst_probability=0.02, burst_mean_length=4.0),
            duplication=DuplicationModel(0.1, seed=4),
        )

    profile = make()
    seq = np.arange(500)
    t = seq * 0.01
    h_vec, lost_vec, dup_vec = profile.delays_s(t, seq), profile.lost(seq), profile.duplicated(seq)
    h_one = np.array([profile.delays_s(t[k], k) for k in seq])
    lost_one = np.array([bool(profile.lost(k)) for k in seq])
    dup_one = np.array([bool(profile.duplicated(np.array([k]))[0]) for k in seq])
    np.testing.assert_array_equal(h_one, h_vec)  # bit-identical
    np.testing.assert_array_equal(lost_one, lost_vec)
    np.testing.assert_array_equal(dup_one, dup_vec)
    assert lost_vec.any() and dup_vec.any() and np.ptp(h_vec - profile.base.h_s(t)) > 0.01
    rebuilt = make()  # same config -> same draws (no hidden generator state)
    np.testing.assert_array_equal(rebuilt.delays_s(t[::-1], seq[::-1]), h_vec[::-1])
    np.testing.assert_array_equal(rebuilt.lost(seq[::-1]), lost_vec[::-1])
    assert np.all(h_vec >= 0.0) and np.all(h_vec <= profile.max_delay_s)


def test_different_seeds_give_different_jitter():
    seq = np.arange(100)
    a = DelayProfile.constant(0.2, jitter=UniformJitter(0.1, seed=1)).delays_s(0.0, seq)
    b = DelayProfile.constant(0.2, jitter=UniformJitter(0.1, seed=2)).delays_s(0.0, seq)
    assert not np.array_equal(a, b)


def test_uniform_and_gaussian_jitter_have_the_configured_spread_and_clip_at_zero():
    seq = np.arange(200_000)
    u = DelayProfile.constant(0.5, jitter=UniformJitter(0.2, seed=1)).delays_s(0.0, seq)
    assert 0.4 <= u.min() < 0.401 and 0.599 < u.max() < 0.6 and abs(u.mean() - 0.5) < 1e-3
    g = DelayProfile.constant(0.5, jitter=GaussianJitter(0.05, seed=1)).delays_s(0.0, seq)
    assert abs(g.std() - 0.05) < 1e-3 and abs(g.mean() - 0.5) < 1e-3 and g.max() <= 0.5 + 4 * 0.05
    clipped = DelayProfile.constant(0.0, jitter=GaussianJitter(0.05, seed=1)).delays_s(0.0, seq)
    assert clipped.min() == 0.0 and np.mean(clipped == 0.0) == pytest.approx(0.5, abs=0.01)


def test_loss_rate_and_bursts_follow_the_model():
    seq = np.arange(200_000)
    plain = LossModel(0.05, seed=9).lost(seq)
    assert abs(plain.mean() - 0.05) < 0.003
    b, m = 0.01, 5.0
    bursty = LossModel(0.0, seed=9, burst_probability=b, burst_mean_length=m).lost(seq)
    q = 1.0 - 1.0 / m
    expected = 1.0 - np.prod(1.0 - b * q ** np.arange(50))
    assert abs(bursty.mean() - expected) < 0.005
    runs = np.diff(np.flatnonzero(np.diff(np.r_[0, bursty.astype(int), 0]) != 0))[::2]
    assert runs.mean() > 3.0  # losses come in bursts, not singly


def test_burst_loss_is_the_same_for_scattered_and_contiguous_seqs():
    model = LossModel(0.0, seed=2, burst_probability=0.05, burst_mean_length=3.0)
    dense = model.lost(np.arange(100_000))
    scattered = np.random.default_rng(0).permutation(np.arange(0, 100_000, 89))  # the look-back path
    np.testing.assert_array_equal(model.lost(scattered), dense[scattered])


def test_trace_interpolates_linearly_and_holds_at_the_ends(tmp_path):
    path = tmp_path / "x.csv"
    path.write_text("t,h\n1.0,0.1\n2.0,0.3\n4.0,0.0\n")
    p = profile_from_config({"kind": "trace", "path": "x.csv"}, tmp_path)
    t = np.array([-5.0, 1.0, 1.5, 2.0, 3.0, 4.0, 9.0])
    np.testing.assert_allclose(p.delays_s(t, np.zeros(7, dtype=int)), [0.1, 0.1, 0.2, 0.3, 0.15, 0.0, 0.0])
    assert p.max_delay_s == 0.3


def test_profile_csv_round_trips_through_the_trace_reader(tmp_path):
    profile = DelayProfile.paper_variable(jitter=UniformJitter(0.02, seed=3))
    t = np.arange(0.0, 5.0, 0.01)
    profile.to_csv(tmp_path / "p.csv", t)
    assert (tmp_path / "p.csv").read_text().startswith("t,h\n")
    back = TraceDelay.from_csv(tmp_path / "p.csv")
    np.testing.assert_array_equal(back.h_s(t), profile.delays_s(t, np.arange(t.size)))


def test_example_trace_makes_samples_overtake():
    profile = profile_from_config({"kind": "trace", "path": "qdelay_sitl/configs/delay/congested_link.csv"}, REPO)
    t = np.arange(0.0, 15.0, 0.01)
    line = DelayLine(profile)
    applied = run_line(line, t, t)
    assert line.stats.out_of_order > 0 and np.all(np.diff(applied) >= 0)


@pytest.mark.parametrize(
    ("text", "line", "what"),
    [
        ("", "line 1", "empty"),
        ("time,delay\n0,0.1\n", "line 1", "header"),
        ("t,h\n0,0.1\n1,0.2,3\n", "line 3", "2 fields"),
        ("t,h\n0,abc\n", "line 2", "not a number"),
        ("t,h\n0,-0.1\n", "line 2", ">= 0"),
        ("t,h\n0,0.1\n0,0.2\n", "line 3", "increas"),
        ("t,h\n# note\n0,nan\n", "line 3", "finite"),
        ("t,h\n", "file", "no data"),
    ],
)
def test_malformed_trace_names_file_and_line(tmp_path, text, line, what):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        profile_from_config({"kind": "trace", "path": "bad.csv"}, tmp_path)
    assert err.value.file == str(path) and err.value.key == line and what in err.value.message
    assert str(err.value).startswith(f"{path}: {line}: ")


# -- config ---------------------------------------------------------------------------------------------
def test_config_examples_build_the_documented_profiles(tmp_path):
    c = profile_from_config({"kind": "constant", "delay_s": 0.2}, tmp_path)
    assert c.max_delay_s == 0.2 and c.jitter is None and c.loss is None
    v = profile_from_config({"kind": "paper_variable", "jitter": {"kind": "uniform", "width_s": 0.01, "seed": 1},
                             "loss": {"probability": 0.05, "seed": 2}}, tmp_path)
    assert v.jitter == UniformJitter(0.01, seed=1) and v.loss == LossModel(0.05, seed=2)
    assert v.max_delay_s == pytest.approx(0.805)
    g = profile_from_config({"kind": "gaussian_jitter", "base": {"kind": "constant", "delay_s": 0.1},
                             "sigma_s": 0.01, "seed": 4, "duplication": {"probability": 0.1}}, tmp_path)
    assert g.jitter == GaussianJitter(0.01, seed=4) and g.duplication is not None


@pytest.mark.parametrize(
    ("cfg", "key"),
    [
        ({"kind": "constant", "delay_s": -0.1}, "scenario.delay.delay_s"),
        ({"kind": "constant", "delay_s": "0.2"}, "scenario.delay.delay_s"),
        ({"kind": "constant", "delay_s": True}, "scenario.delay.delay_s"),
        ({"kind": "constant"}, "scenario.delay.delay_s"),
        ({"kind": "constant", "delay_s": 0.2, "dealy": 1}, "scenario.delay.dealy"),
        ({"kind": "warp"}, "scenario.delay.kind"),
        ({"kind": "paper_variable", "period_s": 0}, "scenario.delay.period_s"),
        ({"kind": "paper_variable", "jitter": {"kind": "uniform", "width": 0.1}}, "scenario.delay.jitter.width"),
        ({"kind": "paper_variable", "jitter": {"kind": "uniform", "width_s": 0.1, "seed": 1.5}},
         "scenario.delay.jitter.seed"),
        ({"kind": "paper_variable", "loss": {"probability": 1.5}}, "scenario.delay.loss.probability"),
        ({"kind": "paper_variable", "loss": {"burst": {"probability": 0.1, "mean_length": 0.5}}},
         "scenario.delay.loss.burst.mean_length"),
        ({"kind": "paper_variable", "loss": 0.1}, "scenario.delay.loss"),
        ({"kind": "uniform_jitter", "width_s": 0.1}, "scenario.delay.base"),
        ({"kind": "uniform_jitter", "base": {"kind": "constant", "delay_s": 0.1}, "width_s": 0.1,
          "jitter": {}}, "scenario.delay.jitter"),
        ({"kind": "trace", "path": "missing.csv"}, "scenario.delay.path"),
    ],
)
def test_config_errors_name_the_key(tmp_path, cfg, key):
    with pytest.raises(ConfigError) as err:
        profile_from_config(cfg, tmp_path, source="s.toml", key="scenario.delay")
    assert err.value.file == "s.toml" and err.value.key == key
    assert str(err.value).startswith(f"s.toml: {key}: ")


def test_given_lossy_profile_when_loss_decided_at_arrival_then_it_matches_the_draws_and_lost_never_apply():
    # given: a line with 30 % injected loss and a constant 10 ms delay
    prof = profile_from_config({"kind": "constant", "delay_s": 0.01, "loss": {"probability": 0.3, "seed": 5}},
                               Path("."), source=Path("x.toml"))
    line = DelayLine(prof)
    draws = prof.lost(np.arange(200))
    applied = set()
    # when: each sample is first asked drop_lost (as the realtime plant does before its watchdog), and only
    # the kept ones are pushed
    for seq in range(200):
        if not line.drop_lost(seq):
            assert line.push(seq, seq * 0.004, seq, loss_drawn=True)
        v = line.pop_applied(seq * 0.004 + 0.011)
        if v is not None:
            applied.add(v)
    # then: dropped exactly the profile's draws, counted once each, and no lost sample was ever applied
    st = line.stats
    assert st.lost == int(draws.sum()) and st.pushed == 200 and st.received == 200 - st.lost
    assert not applied & set(np.flatnonzero(draws).tolist())
    assert st.received == st.applied + st.superseded + st.out_of_order + st.pending
    assert line.drop_lost(int(np.flatnonzero(~draws)[0])) is False  # a kept seq stays kept
    assert DelayLine(None).drop_lost(3) is False  # no profile: nothing is lost
