"""Parameter store: validation, PARAM_VALUE encodings, live binding to flight settings and controller."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from gateway.mavlink.flight import FlightManager
from gateway.mavlink.param_store import (
    MAV_PARAM_TYPE_INT32,
    MAV_PARAM_TYPE_REAL32,
    ParamError,
    ParamStore,
    bind_controller,
    bind_flight_settings,
    controller_with,
    decode_value,
    encode_value,
)
from qdelay_sitl.control.params import controller_config_from_dict


@given(st.integers(-(2**31), 2**31 - 1), st.booleans())
def test_int32_encoding_round_trips_both_ways(v, bytewise):
    wire = encode_value(v, MAV_PARAM_TYPE_INT32, bytewise)
    if not bytewise and abs(v) > 2**24:
        return  # a float32 cast cannot carry it (ArduPilot's known limit); not our wire format
    if bytewise and (v & 0x7F800000) == 0x7F800000:
        return  # bit pattern of a float32 NaN/Inf: Python floats quiet signalling NaNs (our INT32s are small)
    assert decode_value(wire, MAV_PARAM_TYPE_INT32, bytewise) == v


def test_bytewise_int_is_the_bit_pattern():
    import struct

    assert struct.pack("<f", encode_value(3, MAV_PARAM_TYPE_INT32, True)) == struct.pack("<i", 3)
    assert encode_value(3, MAV_PARAM_TYPE_INT32, False) == 3.0
    assert encode_value(1.5, MAV_PARAM_TYPE_REAL32, True) == 1.5


def _store():
    fm = FlightManager()
    store = ParamStore()
    bind_flight_settings(store, fm)
    return fm, store


@pytest.mark.parametrize(
    "name,value",
    [
        ("MIS_TAKEOFF_ALT", math.nan),
        ("MIS_TAKEOFF_ALT", math.inf),
        ("MIS_TAKEOFF_ALT", -1.0),
        ("MIS_TAKEOFF_ALT", 1e9),
        ("GF_ACTION", 2.5),
        ("GF_ACTION", 4),
        ("NO_SUCH_PARAM", 1.0),
    ],
)
def test_bad_values_are_rejected_and_change_nothing(name, value):
    fm, store = _store()
    before = {n: store.get(n) for n in store.names()}
    alt = fm.settings.takeoff_alt_m
    with pytest.raises(ParamError):
        store.set(name, value)
    assert {n: store.get(n) for n in store.names()} == before
    assert fm.settings.takeoff_alt_m == alt


def test_flight_settings_are_live():
    fm, store = _store()
    store.set("MIS_TAKEOFF_ALT", 7.0)
    store.set("COM_OF_LOSS_T", 0.5)
    store.set("GF_ACTION", 2)
    store.set("MPC_XY_VEL_MAX", 1.5)
    assert fm.settings.takeoff_alt_m == 7.0 and fm.settings.offboard_loss_timeout_s == 0.5
    assert fm.settings.fence_action == 2 and isinstance(fm.settings.fence_action, int)
    assert fm.settings.limits.v_xy_max_m_s == 1.5 and fm.state.target.limits.v_xy_max_m_s == 1.5
    assert store.by_index(store.index("MIS_TAKEOFF_ALT")) == ("MIS_TAKEOFF_ALT", 7.0)


def test_controller_parameters_rebuild_the_config_live_and_refusals_keep_it():
    cfg_box = [controller_config_from_dict({})]
    store = ParamStore()
    bind_controller(store, lambda: cfg_box[0], lambda c: cfg_box.__setitem__(0, c))
    names = store.names()
    for n in ("QD_P_ALPHA", "QD_A_OMEGA", "QD_P_GAMMA", "QD_P_K1_X", "QD_A_K2_Z", "QD_P_Q6", "QD_M_HAT", "QD_J_HAT_Z"):
        assert n in names
    assert all(len(n) <= 16 for n in names)
    store.set("QD_P_ALPHA", 3.0)
    store.set("QD_A_K2_Z", 2.0)
    store.set("QD_J_HAT_Y", 0.02)
    store.set("QD_P_Q6", 4.0)
    c = cfg_box[0]
    assert c.position.alpha == 3.0 and c.attitude.k2 == (1.0, 1.0, 2.0)
    assert c.j_hat_kg_m2[1] == 0.02 and c.position.q[5] == 4.0
    with pytest.raises(ParamError):
        store.set("QD_P_OMEGA", 0.0)  # omega > 0 (eq 14 divides by it)
    assert cfg_box[0] is c


def test_controller_with_is_pure():
    c = controller_config_from_dict({})
    c2 = controller_with(c, "QD_P_K1_Y", 5.0)
    assert c.position.k1 == (1.0, 1.0, 1.0) and c2.position.k1 == (1.0, 5.0, 1.0)


def test_callback_refusal_is_reported_and_value_kept():
    store = ParamStore()
    from gateway.mavlink.param_store import ParamSpec

    def refuse(name, value):
        raise ValueError("controller busy")

    store.add(ParamSpec("X_TEST", 1.0, 0.0, 10.0), refuse)
    with pytest.raises(ParamError, match="controller busy"):
        store.set("X_TEST", 2.0)
    assert store.get("X_TEST") == 1.0
