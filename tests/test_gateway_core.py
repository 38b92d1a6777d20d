"""The gateway core's per-step records (``gateway/core.py``): the Command and the on-grid Reference it
builds without the frozen dataclasses' ``__init__`` (a per-step cost) are the records that ``__init__``
builds: equal, the same fields, still immutable."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from gateway.core import Command, GatewayCore, ScenarioReference
from qdelay_sitl.config.scenarios import controller_airframe, load_scenario
from qdelay_sitl.control.api import Controller, Reference
from qdelay_sitl.model.dynamics import hover_state


def _scenario():
    return load_scenario("table1/0", overrides={"duration_s": 1.0, "delay_on": "all"})


def _assert_same_frozen_record(built, cls):
    assert type(built) is cls
    fields = {f.name: getattr(built, f.name) for f in dataclasses.fields(cls)}
    assert vars(built).keys() == fields.keys()
    again = cls(**fields)
    assert built == again and repr(built) == repr(again)
    with pytest.raises(dataclasses.FrozenInstanceError):
        built.__setattr__(dataclasses.fields(cls)[0].name, None)


def test_given_an_on_grid_time_when_the_scenario_reference_is_asked_then_it_is_the_frozen_reference_of_the_grid():
    s = _scenario()
    src = ScenarioReference(s)
    ref = src.reference(7 * s.control_dt_s)
    _assert_same_frozen_record(ref, Reference)
    assert isinstance(ref.yaw_rad, float)
    p, v, a, yaw = src._grid.at(7)
    assert np.array_equal(ref.p_enu, p) and np.array_equal(ref.v_enu, v) and np.array_equal(ref.a_enu, a)
    assert ref.yaw_rad == float(yaw)


def test_given_a_state_when_the_core_answers_then_the_command_is_the_frozen_record_of_the_controller_output():
    s = _scenario()
    vn = controller_airframe(s)
    core = GatewayCore(lambda: Controller.from_config(s.controller, vn, s.control_dt_s), ScenarioReference(s),
                       "full", record=True)
    twin = Controller.from_config(s.controller, vn, s.control_dt_s)
    x = hover_state((0.1, -0.2, 1.0), 0.0)
    cmd = core.on_state(3, 3 * s.control_dt_s, x)
    _assert_same_frozen_record(cmd, Command)
    expected = twin.step(3 * s.control_dt_s, x, ScenarioReference(s).reference(3 * s.control_dt_s))
    assert cmd.seq == 3 and np.array_equal(cmd.values, expected)
    assert core.on_state(3, 3 * s.control_dt_s, x) is cmd  # a re-sent state gets the same command
    assert np.array_equal(core.log.p_ref_enu_m.to_array()[0], ScenarioReference(s).reference(3 * s.control_dt_s).p_enu)
