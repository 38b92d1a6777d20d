"""Wire format: round trips, and every malformed sample raises WireError (never another exception)."""

from __future__ import annotations

import logging
import math
import struct

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from qdelay_sitl import wire

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
u32 = st.integers(min_value=0, max_value=2**32 - 1)
VH = wire.vehicle_hash("uav1")


@given(seq=u32, t=finite, x=st.lists(finite, min_size=13, max_size=13))
def test_state_round_trip_is_bit_exact(seq, t, x):
    msg = wire.decode(wire.encode_state(VH, seq, t, x), expect_kind=wire.Kind.STATE, expect_vehicle=VH)
    assert msg.kind == wire.Kind.STATE and msg.seq == seq and msg.vehicle == VH
    assert msg.t_s == t or (t == 0.0 and msg.t_s == 0.0)
    assert msg.values.tolist() == [float(v) for v in x]  # f64 on the wire: lossless


@given(seq=u32, t=finite, w=st.lists(finite, min_size=4, max_size=4))
def test_rotor_round_trip(seq, t, w):
    msg = wire.decode(wire.encode_rotor(VH, seq, t, w))
    assert msg.kind == wire.Kind.ROTOR and msg.values.tolist() == w


def test_outer_round_trip_keeps_thrust_and_yaw():
    buf = wire.encode_outer(VH, 7, 0.028, [0.1, -0.2, 11.8], 0.5)
    msg = wire.decode(buf, expect_kind=(wire.Kind.ROTOR, wire.Kind.OUTER))
    assert msg.kind == wire.Kind.OUTER
    assert msg.values.tolist() == [0.1, -0.2, 11.8, 0.5]
    assert len(buf) == wire.HEADER_SIZE + 32


def test_link_round_trip_allows_nan_times():
    stats = wire.LinkStats(received=10, applied=9, late=1, lost=2, duplicated=3, out_of_order=4,
                           decode_errors=5, flags=wire.FLAG_FAILSAFE, applied_delay_s=0.2,
                           age_last_s=math.nan, age_p50_s=1e-4, age_p99_s=3e-4)
    msg = wire.decode(wire.encode_link(VH, 1, 2.0, stats))
    assert msg.link.received == 10 and msg.link.flags == wire.FLAG_FAILSAFE
    assert math.isnan(msg.link.age_last_s) and msg.link.age_p99_s == 3e-4


def test_state_sample_is_compact():
    assert len(wire.encode_state(VH, 0, 0.0, np.zeros(13))) == 28 + 112


@pytest.mark.parametrize(
    "mutate, reason",
    [
        (lambda b: b[:10], "too short"),
        (lambda b: b"XX" + b[2:], "magic"),
        (lambda b: b[:2] + bytes([wire.VERSION + 1]) + b[3:], "version"),
        (lambda b: b[:3] + bytes([99]) + b[4:], "kind"),
        (lambda b: b[:-1], "payload"),
        (lambda b: b + b"\0", "payload"),
        (lambda b: b[:28] + struct.pack("<d", math.nan) + b[36:], "non-finite"),
        (lambda b: b[:12] + struct.pack("<d", math.inf) + b[20:], "non-finite sim time"),
    ],
)
def test_given_malformed_rotor_sample_when_decoded_then_wire_error_names_it(mutate, reason):
    good = wire.encode_rotor(VH, 3, 0.1, [500.0, 500.0, 500.0, 500.0])
    with pytest.raises(wire.WireError, match=reason):
        wire.decode(mutate(good))


def test_given_other_vehicle_or_kind_when_expected_then_rejected():
    buf = wire.encode_rotor(wire.vehicle_hash("uav2"), 0, 0.0, np.ones(4))
    with pytest.raises(wire.WireError, match="vehicle"):
        wire.decode(buf, expect_vehicle=VH)
    with pytest.raises(wire.WireError, match="unexpected kind"):
        wire.decode(buf, expect_kind=wire.Kind.STATE)


@given(st.binary(max_size=200))
def test_arbitrary_bytes_decode_or_raise_wire_error(data):
    try:
        msg = wire.decode(data)
    except wire.WireError:
        return
    assert msg.values is None or np.all(np.isfinite(msg.values))


@given(st.integers(min_value=0, max_value=(28 + 32) * 8 - 1))
def test_any_single_bit_flip_never_crashes_and_never_yields_nan(bit):
    buf = bytearray(wire.encode_rotor(VH, 3, 0.1, [500.0, 501.0, 502.0, 503.0]))
    buf[bit // 8] ^= 1 << (bit % 8)
    try:
        msg = wire.decode(bytes(buf))
    except wire.WireError:
        return
    assert np.all(np.isfinite(msg.values))


def test_encoder_refuses_nan_command():
    with pytest.raises(ValueError, match="non-finite"):
        wire.encode_rotor(VH, 0, 0.0, [1.0, math.nan, 1.0, 1.0])
    with pytest.raises(ValueError, match="4 floats"):
        wire.encode_rotor(VH, 0, 0.0, [1.0, 1.0])


def test_decode_counter_logs_once_per_key_and_counts_all(caplog):
    counter = wire.DecodeCounter(logging.getLogger("t"))
    with caplog.at_level(logging.WARNING):
        for _ in range(5):
            counter.failed("qdelay/uav1/motors", wire.WireError("bad magic"))
    assert counter.count == 5
    assert sum("bad magic" in r.message for r in caplog.records) == 1


# ---- onboard attitude config (gateway -> plant) and onboard status (plant -> gateway), split "outer"
section_values = st.lists(finite, min_size=1, max_size=64)


@given(seq=u32, t=finite, vals=section_values, reset=st.booleans(), layout=u32)
def test_onboard_config_round_trip_is_bit_exact(seq, t, vals, reset, layout):
    cfg = wire.OnboardConfig(np.array(vals), layout, reset)
    buf = wire.encode_onboard_config(VH, seq, t, cfg)
    msg = wire.decode(buf, expect_kind=wire.Kind.ONBOARD_CONFIG, expect_vehicle=VH)
    assert msg.kind == wire.Kind.ONBOARD_CONFIG and msg.seq == seq
    assert msg.config.values.tolist() == [float(v) for v in vals]
    assert msg.config.reset is reset and msg.config.layout_id == layout
    assert len(buf) == wire.HEADER_SIZE + 12 + 8 * len(vals)


def test_onboard_status_round_trip():
    st_ = wire.OnboardStatus(config_seq=4, config_rejected=2, k_hat_q=0.125, rotor_rad_s=np.array([1.0, 2, 3, 4]))
    buf = wire.encode_onboard_status(VH, 99, 1.5, st_)
    msg = wire.decode(buf, expect_kind=wire.Kind.ONBOARD_STATUS, expect_vehicle=VH)
    assert msg.seq == 99 and msg.t_s == 1.5 and len(buf) == wire.HEADER_SIZE + 48
    s = msg.status
    assert (s.config_seq, s.config_rejected, s.k_hat_q) == (4, 2, 0.125)
    assert s.rotor_rad_s.tolist() == [1.0, 2.0, 3.0, 4.0]


def test_onboard_samples_refuse_to_encode_non_finite_values():
    with pytest.raises(ValueError, match="non-finite"):
        wire.encode_onboard_config(VH, 1, 0.0, wire.OnboardConfig(np.array([1.0, math.nan]), 0))
    with pytest.raises(ValueError, match="non-finite"):
        wire.encode_onboard_status(VH, 1, 0.0, wire.OnboardStatus(1, 0, math.inf, np.zeros(4)))
    with pytest.raises(ValueError, match="1..1024"):
        wire.encode_onboard_config(VH, 1, 0.0, wire.OnboardConfig(np.array([]), 0))


def _good_config() -> bytes:
    return wire.encode_onboard_config(VH, 3, 0.5, wire.OnboardConfig(np.array([1.0, 2.0, 3.0]), 7, True))


@pytest.mark.parametrize(
    "mutate, reason",
    [
        (lambda b: b[:30], "needs at least 12"),
        (lambda b: b[:-8], "3 values need 36"),
        (lambda b: b + bytes(8), "3 values need 36"),
        (lambda b: b[:36] + struct.pack("<I", 0) + b[40:], "says 0 values"),
        (lambda b: b[:36] + struct.pack("<I", 5000) + b[40:], "says 5000 values"),
        (lambda b: b[:28] + struct.pack("<I", 3) + b[32:], "unknown flag bits"),
        (lambda b: b[:48] + struct.pack("<d", math.nan) + b[56:], "non-finite value at 1"),
        (lambda b: b[:12] + struct.pack("<d", math.inf) + b[20:], "non-finite sim time"),
        (lambda b: b[:2] + bytes([wire.VERSION + 1]) + b[3:], "version"),
    ],
)
def test_given_malformed_onboard_config_when_decoded_then_wire_error_names_it(mutate, reason):
    good = _good_config()
    assert wire.decode(good).config.values.tolist() == [1.0, 2.0, 3.0]
    with pytest.raises(wire.WireError, match=reason):
        wire.decode(mutate(good))


@pytest.mark.parametrize(
    "mutate, reason",
    [
        (lambda b: b[:-1], "ONBOARD_STATUS payload is 47 bytes"),
        (lambda b: b[:36] + struct.pack("<d", math.nan) + b[44:], "non-finite"),
    ],
)
def test_given_malformed_onboard_status_when_decoded_then_wire_error_names_it(mutate, reason):
    good = wire.encode_onboard_status(VH, 1, 0.0, wire.OnboardStatus(1, 0, 0.5, np.full(4, 400.0)))
    with pytest.raises(wire.WireError, match=reason):
        wire.decode(mutate(good))


def test_onboard_config_is_not_taken_for_a_command():
    with pytest.raises(wire.WireError, match="unexpected kind ONBOARD_CONFIG"):
        wire.decode(_good_config(), expect_kind=(wire.Kind.ROTOR, wire.Kind.OUTER))


@given(e=st.floats(min_value=0.0, max_value=1e6, allow_nan=False))
def test_state_delay_echo_round_trips_and_defaults_to_none(e):
    x = np.arange(13.0)
    msg = wire.decode(wire.encode_state(VH, 3, 0.5, x, delay_echo_s=e), expect_kind=wire.Kind.STATE)
    assert msg.delay_echo_s == e and msg.values.tolist() == x.tolist()
    assert wire.decode(wire.encode_state(VH, 3, 0.5, x)).delay_echo_s == wire.NO_ECHO


@pytest.mark.parametrize("bad", [-0.5, -2.0, math.nan, math.inf])
def test_state_with_a_malformed_delay_echo_is_refused_on_both_ends(bad):
    with pytest.raises(ValueError):
        wire.encode_state(VH, 0, 0.0, np.zeros(13), delay_echo_s=bad)
    good = wire.encode_state(VH, 0, 0.0, np.zeros(13), delay_echo_s=0.1)
    forged = good[:-8] + struct.pack("<d", bad)
    with pytest.raises(wire.WireError):
        wire.decode(forged, expect_kind=wire.Kind.STATE)


@given(st.integers(0, 2**32 - 1), st.floats(0, 1e6), st.sampled_from(["state", "rotor", "outer"]))
def test_given_a_float_sample_when_decoded_on_the_fast_path_then_it_is_the_frozen_message_the_constructor_builds(
    seq, t, kind
):
    x = np.linspace(-1.0, 1.0, 13)
    if kind == "state":
        buf, echo = wire.encode_state(7, seq, t, x, delay_echo_s=0.25), 0.25
    elif kind == "rotor":
        buf, echo = wire.encode_rotor(7, seq, t, x[:4]), wire.NO_ECHO
    else:
        buf, echo = wire.encode_outer(7, seq, t, x[:3], 0.5), wire.NO_ECHO
    m = wire.decode(buf, expect_vehicle=7)
    ref = wire.Message(m.kind, 7, seq, t, m.stamp_ns, values=m.values, delay_echo_s=echo)
    assert m == ref and repr(m) == repr(ref) and vars(m).keys() == vars(ref).keys()
    with pytest.raises(AttributeError):  # dataclasses.FrozenInstanceError
        m.seq = 0
