"""Split "outer": the gateway's attitude parameters reach the plant's onboard loop (pure parts, no I/O).

* ``qdelay_sitl.control.onboard``: the attitude section of a parameter row, checked entry by entry;
* ``PlantCore.offer_onboard_config``: checked at once, applied at the next control-step boundary, with
  the adaptive-state reset when asked; a refused one changes nothing;
* ``gateway.onboard_sync.OnboardSync``: when the gateway publishes (sync, retune, reset requests, re-send
  while the plant reports an older generation) and when its status is fresh enough for telemetry.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from gateway.mavlink.param_store import controller_with
from gateway.onboard_sync import STATUS_FRESH_S, OnboardSync
from plant.core import PlantCore
from qdelay_sitl.config.scenarios import controller_airframe, load_scenario
from qdelay_sitl.control import onboard
from qdelay_sitl.control.api import Controller
from qdelay_sitl.delay import DelayProfile
from qdelay_sitl.wire import OnboardConfig, OnboardStatus

OVERRIDES = {"duration_s": 1.0, "delay_on": "position", "sim": {"control_dt_s": 0.004}}


def _scen():
    return load_scenario("table2/0.2", overrides=OVERRIDES)


def _controller(cfg=None) -> Controller:
    s = _scen()
    return Controller.from_config(cfg or s.controller, controller_airframe(s), s.control_dt_s)


def _fly(core: PlantCore, steps: int) -> None:
    """Steps with a tilted thrust and a yaw turn commanded: the attitude loop has errors to adapt on."""
    cmd = core.hold0.copy()
    cmd[0:2] = (3.0, -2.0)
    cmd[3] = 0.8
    for _ in range(steps):
        core.push_command(core.k, cmd)
        core.step_lockstep()


# ---------------------------------------------------------------- section
def test_section_holds_the_attitude_gains_and_round_trips_into_a_row():
    c = _controller()
    sec = c.attitude_section
    assert sec.shape == (onboard.SECTION_LEN,)
    cfg = controller_with(c.cfg, "QD_A_K1_X", 7.5)
    tuned = _controller(cfg).row
    new = onboard.section(tuned)
    assert np.count_nonzero(new != sec) >= 1
    row = onboard.with_section(c.row, onboard.check_section(new))
    np.testing.assert_array_equal(row, tuned)  # the section is all of the attitude retune
    assert "k1_q[0] " in onboard.changes(sec, new)


def test_position_and_airframe_entries_are_not_in_the_section():
    c = _controller()
    tuned = _controller(replace(c.cfg, m_hat_kg=3.0, position=replace(c.cfg.position, alpha=9.0))).row
    np.testing.assert_array_equal(onboard.section(tuned), c.attitude_section)


@pytest.mark.parametrize(
    "name, value, reason",
    [
        ("k1_q", -1.0, r"k1_q\[0\] = -1 outside \(0"),
        ("omega_q", 0.0, r"omega_q = 0 outside \(0"),
        ("kind", 1.5, "kind = 1.5 not one of"),
        ("thrust_mode", 2.0, "thrust_mode = 2 outside"),
        ("gamma_q", float("nan"), "gamma_q = nan is not finite"),
        ("j_hat_kg_m2", 1e7, r"j_hat_kg_m2\[0\] = 1e\+07 outside"),
    ],
)
def test_given_bad_entry_when_checked_then_value_error_names_it(name, value, reason):
    vals = _controller().attitude_section
    first = 0
    for n_, _, n, *_ in onboard.SECTION:
        if n_ == name:
            break
        first += n
    vals[first] = value
    with pytest.raises(ValueError, match=reason):
        onboard.check_section(vals)


def test_given_other_layout_when_checked_then_refused():
    vals = _controller().attitude_section
    n = onboard.SECTION_LEN
    with pytest.raises(ValueError, match=f"has {n - 1} values, this build.s layout has {n}"):
        onboard.check_section(vals[:-1])
    with pytest.raises(ValueError, match="layout id"):
        onboard.check_section(vals, layout_id=onboard.LAYOUT_ID ^ 1)


@given(st.floats(min_value=1e-3, max_value=1e4), st.floats(min_value=1e-3, max_value=1e4))
def test_any_mavlink_range_attitude_gain_passes_the_check(k1, q):
    c = _controller(controller_with(controller_with(_scen().controller, "QD_A_K1_Y", k1), "QD_A_Q3", q))
    onboard.check_section(c.attitude_section)


# ---------------------------------------------------------------- plant core
def _core() -> PlantCore:
    return PlantCore(_scen(), "outer", DelayProfile.constant(0.0))


def test_given_config_offered_mid_step_when_next_step_begins_then_applied_there_with_reset():
    core = _core()
    _fly(core, 20)
    assert core.onboard.gains[1] != 0.0
    tuned = _controller(controller_with(_scen().controller, "QD_A_ALPHA", 5.0)).attitude_section
    core.offer_onboard_config(3, OnboardConfig(tuned, onboard.LAYOUT_ID, reset=True))
    assert core.onboard_config_seq == 0 and core.onboard.attitude_section.tolist() != tuned.tolist()
    _fly(core, 1)
    assert core.onboard_config_seq == 3 and core.onboard_configs_applied == 1
    np.testing.assert_array_equal(core.onboard.attitude_section, tuned)
    twin = _core()  # the same flight and config without the reset
    _fly(twin, 20)
    twin.offer_onboard_config(3, OnboardConfig(tuned, onboard.LAYOUT_ID, reset=False))
    _fly(twin, 1)
    k0 = _scen().controller.attitude.k_hat0
    # reset: one tick from k_hat0 (the paper's eq 27 integrates once per control period) ...
    assert abs(core.onboard.gains[1] - k0) < abs(twin.onboard.gains[1] - k0)
    assert core.onboard.gains[1] != twin.onboard.gains[1]  # ... not the value it had gathered
    alpha = _scen().controller.attitude.alpha
    assert core.events == [f"onboard attitude config #3 applied at step 20 with adaptive-state reset: "
                           f"alpha_q {alpha:g} -> 5"]
    st_ = core.onboard_status(config_rejected=2)
    assert st_.config_seq == 3 and st_.config_rejected == 2 and st_.k_hat_q == core.onboard.gains[1]
    np.testing.assert_array_equal(st_.rotor_rad_s, core.rotor)


def test_given_refused_config_then_nothing_staged_or_changed():
    core = _core()
    _fly(core, 5)
    before = core.onboard.attitude_section
    bad = before.copy()
    bad[onboard.SECTION_LEN - 2] = -3.0  # lee_kw (the last entry is c_hat_mode)
    with pytest.raises(ValueError, match="lee_kw = -3"):
        core.offer_onboard_config(1, OnboardConfig(bad, onboard.LAYOUT_ID))
    _fly(core, 2)
    np.testing.assert_array_equal(core.onboard.attitude_section, before)
    assert core.onboard_config_seq == 0 and not core.events


def test_given_identical_config_without_reset_then_flight_is_bit_identical():
    a, b = _core(), _core()
    _fly(a, 10)
    _fly(b, 10)
    b.offer_onboard_config(1, OnboardConfig(b.onboard.attitude_section, onboard.LAYOUT_ID))
    _fly(a, 50)
    _fly(b, 50)
    np.testing.assert_array_equal(a.x, b.x)
    assert b.onboard_config_seq == 1


def test_split_full_refuses_onboard_config():
    core = PlantCore(_scen(), "full", DelayProfile.constant(0.0))
    with pytest.raises(ValueError, match="split"):
        core.offer_onboard_config(1, OnboardConfig(_controller().attitude_section, onboard.LAYOUT_ID))


# ---------------------------------------------------------------- gateway sync
def test_sync_sends_on_request_and_on_retune_only():
    c = _controller()
    sync = OnboardSync(resend_s=0.5)
    assert sync.poll(c.row, 0.0) is None  # nothing asked, nothing sent
    sync.request("sync")
    out = sync.poll(c.row, 0.0)
    assert out.seq == 1 and not out.config.reset and out.reason == "sync"
    np.testing.assert_array_equal(out.config.values, c.attitude_section)
    assert sync.poll(c.row, 0.1) is None
    c.set_config(controller_with(c.cfg, "QD_P_ALPHA", 4.0))  # position loop: not onboard
    assert sync.poll(c.row, 0.2) is None
    c.set_config(controller_with(c.cfg, "QD_A_GAMMA", 0.5))
    out = sync.poll(c.row, 0.3)
    assert out.seq == 2 and out.reason == "attitude parameters changed"
    sync.request("motors off", reset=True)
    out = sync.poll(c.row, 0.4)
    assert out.seq == 3 and out.config.reset


def test_sync_resends_while_plant_reports_an_older_generation():
    c = _controller()
    sync = OnboardSync(resend_s=0.5)
    sync.request("sync", reset=True)
    assert sync.poll(c.row, 0.0).seq == 1
    sync.on_status(OnboardStatus(0, 0, 0.0, np.zeros(4)), 0.1)  # too early to say it was lost
    assert sync.poll(c.row, 0.6) is None
    sync.on_status(OnboardStatus(0, 0, 0.0, np.zeros(4)), 0.7)
    again = sync.poll(c.row, 0.7)
    assert again.seq == 1 and again.config.reset and "re-send" in again.reason and sync.resends == 1
    sync.on_status(OnboardStatus(1, 0, 0.2, np.full(4, 400.0)), 1.5)
    assert sync.poll(c.row, 2.0) is None


def test_status_is_shown_only_while_fresh():
    sync = OnboardSync()
    assert sync.status(0.0) is None
    s = OnboardStatus(1, 0, 0.3, np.full(4, 410.0))
    sync.on_status(s, 10.0)
    assert sync.status(10.0 + STATUS_FRESH_S) is s
    assert sync.status(10.0 + STATUS_FRESH_S + 0.01) is None
