"""Delay control of a running SITL, with real plant and gateway processes (through the pytest kit):
the profile is changed while flying (``qdelay/<vehicle>/delay/set``) and the state path can be delayed
instead of the command path."""

from __future__ import annotations

import time

import pytest


@pytest.mark.timeout(90)
def test_given_running_flight_when_delay_profile_set_then_applied_delay_follows(sitl_factory):
    """Given a realtime flight with 0.05 s injected delay, when a 0.2 s profile is published, then the
    plant applies 0.2 s from then on; a malformed profile sent in between changes nothing."""
    s = sitl_factory(scenario="table2/0", mode="realtime", duration_s=30.0,
                     delay={"kind": "constant", "delay_s": 0.05}, controller_config="lowgain")
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline and not (s.link_stats().applied_delay_s == pytest.approx(0.05)):
        time.sleep(0.2)
    assert s.link_stats().applied_delay_s == pytest.approx(0.05)
    # a broken table over the wire: the plant must log it and keep 0.05 s
    s.observer.session.put(f"qdelay/{s.options.vehicle_id}/delay/set", b"kind = 'constant'\ndelay_s = -1\n")
    time.sleep(1.0)
    assert s.link_stats().applied_delay_s == pytest.approx(0.05)
    s.set_delay({"kind": "constant", "delay_s": 0.2})
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and not (s.link_stats().applied_delay_s == pytest.approx(0.2)):
        time.sleep(0.2)
    assert s.link_stats().applied_delay_s == pytest.approx(0.2)


@pytest.mark.timeout(120)
def test_given_state_path_delay_when_flown_lockstep_then_trajectory_changes_and_commands_are_undelayed(
    sitl_factory,
):
    """Given delay_path = "state" (0.1 s on the state the gateway sees, none on commands), when a lockstep
    flight runs, then the command path applies no injected delay, the flight stays bounded, and it differs
    from the same flight without the state delay (so the delay really acted)."""
    import numpy as np

    common = dict(scenario="table2/0", mode="lockstep", duration_s=6.0, delay={"kind": "constant", "delay_s": 0.0},
                  controller_config="lowgain")
    delayed = sitl_factory(**common, vehicle_id="uav1",
                           plant={"delay_path": "state", "state_delay": {"kind": "constant", "delay_s": 0.1}})
    r = delayed.run_to_end(timeout_s=60.0)
    assert not r.diverged
    assert delayed.link_stats().applied_delay_s == pytest.approx(0.0)
    plain = sitl_factory(**common, vehicle_id="uav2")
    r0 = plain.run_to_end(timeout_s=60.0)
    n = min(len(r.p_enu_m), len(r0.p_enu_m))
    assert float(np.max(np.abs(r.p_enu_m[:n] - r0.p_enu_m[:n]))) > 1e-3
