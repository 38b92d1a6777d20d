"""One small object per flight mode (gateway/mavlink/flight/modes/): every mode a vehicle can be switched to
has one, and switching to it while armed runs its ``enter`` (the flights themselves: test_mavlink_flight.py)."""

from __future__ import annotations

import numpy as np

from gateway.mavlink.flight import FlightManager, Health
from gateway.mavlink.flight.modes import MODE_OF
from gateway.mavlink.modes import Identity, Mode, modes_of


def test_given_every_mode_of_both_identities_then_each_has_a_mode_object_with_enter_and_tick():
    modes = set(modes_of(Identity.PX4)) | set(modes_of(Identity.ARDUPILOT))
    assert modes <= set(MODE_OF) == set(Mode)
    assert all(callable(MODE_OF[m].enter) and callable(MODE_OF[m].tick) for m in Mode)


def test_given_an_armed_px4_vehicle_when_it_switches_to_takeoff_then_the_takeoff_object_sets_the_climb():
    fm = FlightManager(Identity.PX4)
    x = np.zeros(13)
    x[6] = 1.0
    assert fm.arm(0.0, x, Health(True, True)).accepted
    assert fm.state.takeoff_target is None
    assert fm.set_mode(0.1, x, Mode.TAKEOFF).accepted
    assert fm.state.takeoff_target[2] == fm.settings.takeoff_alt_m
