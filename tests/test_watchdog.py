"""The plant's command watchdog (``plant.link.Watchdog``, pure): it judges the link on the states it owes
an answer to, and a stall of the plant itself (no state sent) is not counted as link silence."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from plant.link import Watchdog

DTC = 0.004
TIMEOUT = 0.25


def _sending(wd: Watchdog, t0: float, t1: float) -> None:
    for t in np.arange(t0, t1, DTC):
        wd.sent(float(t), DTC)


def test_given_states_sent_on_time_and_no_answer_then_it_expires_after_the_timeout():
    wd = Watchdog(TIMEOUT)
    wd.arm(0.0)
    _sending(wd, 0.0, 0.4)
    assert not wd.expired(0.24)
    assert wd.expired(0.26)


def test_given_answers_keep_coming_then_it_never_expires():
    wd = Watchdog(TIMEOUT)
    wd.arm(0.0)
    for t in np.arange(0.0, 5.0, DTC):
        wd.sent(float(t), DTC)
        wd.arrived(float(t) + 0.001)
        assert not wd.expired(float(t) + DTC)


def test_given_the_plant_itself_stalled_then_its_stall_is_not_link_silence():
    # a state at 1.0 s, then the plant was not scheduled for 0.68 s (a host stall), then it catches up
    wd = Watchdog(TIMEOUT)
    wd.arm(0.0)
    _sending(wd, 0.0, 1.0 + DTC / 2)
    wd.arrived(0.999)
    wd.sent(1.0, DTC)  # owed from here, unanswered when the stall began
    wd.sent(1.68, DTC)  # the first state after the stall
    assert abs(wd.excused_s - (0.68 - DTC)) < 1e-9
    # the catch-up steps are judged at their flight times 1.0 .. 1.68 s: none expires
    assert not any(wd.expired(float(t)) for t in np.arange(1.0, 1.69, DTC))
    # but a link that stays silent after the stall still trips, 0.25 s of the plant's running time later
    _sending(wd, 1.68 + DTC, 2.2)
    assert not wd.expired(1.68 + 0.24)
    assert wd.expired(1.68 + 0.26)


def test_given_lockstep_resends_without_a_period_then_no_gap_is_excused():
    wd = Watchdog(TIMEOUT)
    wd.arm(0.0)
    for t in np.arange(0.0, 1.0, 0.1):  # the lockstep plant re-sends every resend_s while nothing comes
        wd.sent(float(t))
    assert wd.excused_s == 0.0 and wd.expired(0.3)


@given(st.lists(st.floats(0.0, 1.9 * DTC), min_size=100, max_size=400))
def test_given_send_jitter_below_two_periods_then_nothing_is_excused(gaps):
    wd = Watchdog(TIMEOUT)
    wd.arm(0.0)
    t = 0.0
    for g in gaps:
        t += g
        wd.sent(t, DTC)
    assert wd.excused_s == 0.0
    assert wd.expired(TIMEOUT + 1e-6)  # silence since arm, nothing came


def test_given_an_arrival_then_the_excuse_and_the_debt_start_over():
    wd = Watchdog(TIMEOUT)
    wd.arm(0.0)
    wd.sent(0.0, DTC)
    wd.sent(0.5, DTC)
    assert wd.excused_s > 0
    wd.arrived(0.501)
    assert wd.excused_s == 0.0 and wd.silence_s(10.0) == 0.0  # nothing owed until a state goes out
    wd.sent(0.504, DTC)
    assert wd.expired(0.504 + TIMEOUT + 0.001)
