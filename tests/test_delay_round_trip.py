"""The round-trip delay estimate (qdelay_sitl/delay/round_trip.py) and a measured-delay controller fed it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from qdelay_sitl.config.scenarios import load_scenario, resolve_controller_config
from qdelay_sitl.control.params import load_controller_config
from qdelay_sitl.delay.measurement import DelayMeasurement
from qdelay_sitl.delay.round_trip import (
    RoundTripPings,
    estimate_at,
    ping_returns,
    told_round_trip_s,
    true_loop_delay_s,
)
from qdelay_sitl.sim.runner import RunSpec, run_batch

DT = 0.001
T = np.arange(5000) * DT
NONE = np.zeros(T.size, bool)


@settings(max_examples=40, deadline=None)
@given(cmd_ms=st.integers(0, 600), state_ms=st.integers(0, 600))
def test_given_constant_delays_split_any_way_when_pings_return_then_the_estimate_is_the_loop_delay(cmd_ms, state_ms):
    h_c, h_s = np.full(T.size, cmd_ms * DT), np.full(T.size, state_ms * DT)
    est = told_round_trip_s(T, h_c, NONE, RoundTripPings(), h_s, NONE)
    loop = true_loop_delay_s(T, h_c, h_s, NONE)
    first = np.argmax(np.isfinite(est))
    assert np.isfinite(est[first]) and np.all(np.isnan(est[:first]))
    assert first * DT >= (cmd_ms + state_ms) * DT - 1e-9  # nothing is known before a ping came back
    np.testing.assert_allclose(est[first:], loop[first:], atol=1e-9)


def test_given_a_delay_step_when_the_estimate_follows_then_it_lags_by_about_one_round_trip_and_a_median():
    h_c = np.where(T < 2.0, 0.1, 0.3)
    est = told_round_trip_s(T, h_c, NONE, RoundTripPings(ping_period_s=0.1, window=3))
    at = lambda t: est[int(round(t / DT))]  # noqa: E731
    assert at(1.99) == pytest.approx(0.1)
    # pings sent from 2.0 s return from 2.3 s; the median of 3 moves on the second of them (2.4 s)
    assert at(2.35) == pytest.approx(0.1) and at(2.45) == pytest.approx(0.3)


def test_given_a_lost_ping_or_a_late_outlier_then_the_estimate_ignores_it():
    h_c = np.full(T.size, 0.2)
    lost = NONE.copy()
    lost[1000] = True  # the ping riding command 1000 never arrives
    back, rtt = ping_returns(T, h_c, lost, np.zeros(T.size), NONE, 0.1)
    assert rtt.size == 47 and np.allclose(rtt, 0.2)  # 50 pings: one lost, two would be answered after the end
    h_c[2000] = 0.5  # one ping late by 0.3 s
    est = told_round_trip_s(T, h_c, NONE, RoundTripPings(window=3))
    assert np.nanmax(est) == pytest.approx(0.2)
    assert np.all(np.isnan(told_round_trip_s(T, h_c, np.ones(T.size, bool), RoundTripPings())))
    assert np.all(np.isnan(estimate_at(T, np.array([]), np.array([]), 3)))


def _measured(name: str, meas: DelayMeasurement | None):
    cfg = load_controller_config(resolve_controller_config("measured"))
    s = load_scenario(name, overrides={"duration_s": 8.0})
    return RunSpec(dataclasses.replace(s, controller=cfg, delay_measurement=meas), "adaptive", "position")


def test_given_a_constant_command_delay_when_told_the_round_trip_then_it_flies_what_the_exact_echo_flies():
    """In-process the state path is undelayed, so on a constant delay the round trip is the echo, from
    the same step on: the two flights are the same flight."""
    echo, rtt, wrong = run_batch([_measured("table2/0.4", None),
                                  _measured("table2/0.4", DelayMeasurement(source="round_trip")),
                                  _measured("table2/0.4", DelayMeasurement(source="round_trip", scale=1.5))])
    assert not echo.diverged
    np.testing.assert_array_equal(rtt.p_enu_m, echo.p_enu_m)
    assert not np.array_equal(wrong.p_enu_m, echo.p_enu_m)  # the estimate really is what it reads


def test_given_a_varying_delay_when_told_the_round_trip_then_it_differs_from_the_echo_and_stays_bounded():
    echo, rtt = run_batch([_measured("table2/variable", None),
                           _measured("table2/variable", DelayMeasurement(source="round_trip"))])
    assert not rtt.diverged and not np.array_equal(rtt.p_enu_m, echo.p_enu_m)


def test_given_a_round_trip_measurement_when_the_gateway_process_starts_then_it_refuses_with_a_config_error(
        tmp_path):
    """The gateway does not ping over Zenoh yet: a scenario that asks for the round-trip estimate is a
    config error naming the key (exit 2), not a flight told the echo instead."""
    from _proc_helpers import Procs, loopback_config

    cfg = loopback_config(tmp_path, "rtt", {"delay_measurement": {"source": "round_trip"}}, scenario="table2/0.2",
                          mode="lockstep")
    with Procs(tmp_path) as procs:
        gw = procs.gateway(cfg)
        assert gw.wait_exit(60) == 2, gw.text
    assert "delay_measurement.source" in gw.text and "in-process" in gw.text
