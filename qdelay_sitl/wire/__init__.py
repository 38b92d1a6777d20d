"""Versioned compact binary wire format for every sample that crosses Zenoh (issue 3).

All integers and floats are little-endian. Every sample is ``HEADER + PAYLOAD``; the payload size is
fixed by the kind, so a sample of the wrong length is malformed.

Header (28 bytes, ``struct`` format ``<2sBBIIdQ``):

====== ======= ===================================================================================
offset type    field
====== ======= ===================================================================================
0      2 bytes magic ``b"QD"``
2      u8      format version (``VERSION`` = 2; a decoder rejects any other version)
3      u8      kind (``Kind``)
4      u32     vehicle id hash: CRC-32 of the UTF-8 vehicle id (``vehicle_hash``)
8      u32     sequence number. State: the plant's control step that sent it. Rotor / outer command:
               the sequence number of the state sample it answers (so the plant can match a
               command to its state and count lost / duplicated / out-of-order commands).
12     f64     sim time [s] of the sample (state: its own measurement stamp, older than seq * control_dt
               on a delayed state path; command: that of the state it was computed from)
20     u64     sender's ``time.monotonic_ns()`` at send [ns] (comparable between processes on one
               host only; diagnostics)
====== ======= ===================================================================================

Payloads (all ``f64`` unless said):

- ``STATE`` (112 bytes): the 13-element state of ``qdelay_sitl.model.state``: p_enu [m], v_enu [m/s],
  q_wxyz (body FLU -> world ENU), w_flu [rad/s]; then the delay echo [s]: the age of the command in
  force when it took effect (its arrival at the plant minus its send time ``seq * control_dt``, on the
  shared sim clock), or -1 before any command took effect. The predictor of the outer loop
  (``control/predictor.py``) uses it as the measured delay. Any other negative value is malformed.
- ``ROTOR`` (32 bytes): four rotor speeds [rad/s], rotor order of ``qdelay_sitl.model.airframe``.
- ``OUTER`` (32 bytes): outer-loop command for ``split = "outer"``: thrust vector tau_p of eq (5) in
  ENU [N] (3) and desired yaw psi_d [rad] (1); the onboard attitude loop forms the desired attitude
  from them by eq (18), so the desired attitude is not sent twice.
- ``LINK`` (68 bytes): link statistics of the command path, ``LinkStats`` (7 x u32 counters, u32
  flags, 4 x f64 times [s]).
- ``ONBOARD_CONFIG`` (12 + 8 n bytes), gateway -> plant, split "outer": the attitude-loop parameters the
  gateway wants onboard, ``OnboardConfig``: u32 flags (``CONFIG_RESET``: also reset the onboard
  adaptive state; other bits must be 0), u32 layout id and u32 n of ``qdelay_sitl.control.onboard``,
  then n x f64, the attitude section of the gateway's parameter row. The header's seq is the
  gateway's config generation (1, 2, ...; a re-send keeps it), t_s the sim time of the newest state the
  gateway had. The decoder checks that the length matches n (n <= ``MAX_SECTION``); the plant checks
  layout id, n and ranges (``onboard.check_section``).
- ``ONBOARD_STATUS`` (48 bytes), plant -> gateway, split "outer": what the onboard loop does,
  ``OnboardStatus``: u32 generation of the last config applied (0: none yet), u32 config samples
  dropped, k_hat_q (f64, eq 27) and the four actual rotor speeds [rad/s] (f64). Header seq: the plant's
  control step; t_s its sim time.

Versions: version 2 added the delay echo to ``STATE`` (104 -> 112 bytes); a version-1 peer is refused
with "unsupported wire version". ``ONBOARD_CONFIG`` and ``ONBOARD_STATUS`` were added to version 1
without a bump: the layout of every earlier kind was unchanged and they travel on their own keys, so a
peer that predates them never meets them (it would say "unknown sample kind"); a gateway whose plant
sends no status falls back to its own estimates.

Decoding is strict: wrong magic, version, kind, vehicle, length, or any non-finite number raises
``WireError`` (a ``ValueError``) that says what was wrong. A receiver drops such a sample, counts it,
and logs the first one (``DecodeCounter``); it never applies it. After the header checks, each kind's
payload has its decoder (``_PAYLOAD_DECODERS``). The records (``LinkStats``, ``OnboardConfig``,
``OnboardStatus``) are defined in ``payloads.py`` and importable from here.
"""

from __future__ import annotations

import logging
import math
import struct
import time
import zlib
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from qdelay_sitl.records import frozen_record
from qdelay_sitl.wire.payloads import CONFIG_RESET as CONFIG_RESET
from qdelay_sitl.wire.payloads import FLAG_FAILSAFE as FLAG_FAILSAFE
from qdelay_sitl.wire.payloads import LinkStats, OnboardConfig, OnboardStatus

MAGIC = b"QD"
VERSION = 2

_HEADER = struct.Struct("<2sBBIIdQ")
HEADER_SIZE = _HEADER.size  # 28


class Kind(IntEnum):
    """Sample kinds of the wire format."""

    STATE = 1
    ROTOR = 2
    OUTER = 3
    LINK = 4
    ONBOARD_CONFIG = 5
    ONBOARD_STATUS = 6


_VEC = {
    Kind.STATE: struct.Struct("<14d"),  # x (13) + delay echo
    Kind.ROTOR: struct.Struct("<4d"),
    Kind.OUTER: struct.Struct("<4d"),
}
_LINK = struct.Struct("<8I4d")
_CONFIG_HEAD = struct.Struct("<3I")
_STATUS = struct.Struct("<2I5d")
_PAYLOAD_SIZE = {**{k: s.size for k, s in _VEC.items()}, Kind.LINK: _LINK.size, Kind.ONBOARD_STATUS: _STATUS.size}
MAX_SECTION = 1024  # most f64 values an ONBOARD_CONFIG may carry

_CONFIG_FLAGS = CONFIG_RESET


class WireError(ValueError):
    """A sample that cannot be decoded (the message says why)."""


def vehicle_hash(vehicle_id: str) -> int:
    """CRC-32 of the UTF-8 vehicle id: the 32-bit vehicle field of the header."""
    return zlib.crc32(vehicle_id.encode("utf-8")) & 0xFFFFFFFF


@dataclass(frozen=True)
class Message:
    """A decoded sample. ``values`` holds the float payload (STATE/ROTOR/OUTER), ``link`` the LINK one,
    ``config`` the ONBOARD_CONFIG one, ``status`` the ONBOARD_STATUS one. STATE: ``values`` is the
    13-element state and ``delay_echo_s`` the delay echo [s] (-1: none yet)."""

    kind: Kind
    vehicle: int
    seq: int
    t_s: float
    stamp_ns: int
    values: np.ndarray | None = None
    link: LinkStats | None = None
    config: OnboardConfig | None = None
    status: OnboardStatus | None = None
    delay_echo_s: float = -1.0


NO_ECHO = -1.0  # STATE delay echo before any command took effect

def _float_message(kind: Kind, vehicle: int, seq: int, t_s: float, stamp_ns: int, values: np.ndarray,
                   delay_echo_s: float = NO_ECHO) -> Message:
    """``Message(kind, vehicle, seq, t_s, stamp_ns, values, delay_echo_s=delay_echo_s)`` for the per-step
    path (one STATE / ROTOR / OUTER sample a step in each process), built by ``frozen_record``."""
    return frozen_record(Message, {"kind": kind, "vehicle": vehicle, "seq": seq, "t_s": t_s, "stamp_ns": stamp_ns,
                                   "values": values, "link": None, "config": None, "status": None,
                                   "delay_echo_s": delay_echo_s})


def _header(kind: Kind, vehicle: int, seq: int, t_s: float, stamp_ns: int | None) -> bytes:
    if not math.isfinite(t_s):
        raise ValueError(f"sim time must be finite, got {t_s!r}")
    if stamp_ns is None:
        stamp_ns = time.monotonic_ns()
    return _HEADER.pack(MAGIC, VERSION, int(kind), vehicle & 0xFFFFFFFF, seq & 0xFFFFFFFF, t_s, stamp_ns)


# Header and float payload as one struct per kind: one pack / unpack per sample (the per-step path).
_FULL = {k: struct.Struct(_HEADER.format + v.format[1:]) for k, v in _VEC.items()}
_FULL_BY_CODE = {int(k): (k, f, f.size - HEADER_SIZE) for k, f in _FULL.items()}
_PREFIX = MAGIC + bytes([VERSION])


def _all_finite(vals: list[float]) -> bool:
    """True if every value is finite. A finite sum proves it (NaN and inf propagate); only a sum that
    overflowed needs the value-by-value look."""
    return math.isfinite(sum(vals)) or all(map(math.isfinite, vals))


def _encode_vec(kind: Kind, vehicle: int, seq: int, t_s: float, values, stamp_ns: int | None) -> bytes:
    full = _FULL[kind]
    n = (full.size - HEADER_SIZE) // 8
    arr = np.asarray(values, dtype=float)
    if arr.shape != (n,):
        arr = arr.reshape(-1)
        if arr.shape != (n,):
            raise ValueError(f"{kind.name} payload needs {n} floats, got shape {np.shape(values)}")
    return _pack_vec(full, kind, vehicle, seq, t_s, arr.tolist(), stamp_ns)


def _pack_vec(full: struct.Struct, kind: Kind, vehicle: int, seq: int, t_s: float, vals: list[float],
              stamp_ns: int | None) -> bytes:
    """Header and the float payload ``vals`` (its length already checked) in one pack."""
    if not _all_finite(vals):
        raise ValueError(f"{kind.name} payload has a non-finite value: {vals}")
    if not math.isfinite(t_s):
        raise ValueError(f"sim time must be finite, got {t_s!r}")
    if stamp_ns is None:
        stamp_ns = time.monotonic_ns()
    return full.pack(MAGIC, VERSION, kind.value, vehicle & 0xFFFFFFFF, seq & 0xFFFFFFFF, t_s, stamp_ns, *vals)


def encode_state(
    vehicle: int, seq: int, t_s: float, x, stamp_ns: int | None = None, delay_echo_s: float = NO_ECHO
) -> bytes:
    """State sample: ``x`` is the (13,) state [SI units, see module doc]; ``delay_echo_s`` the age [s]
    of the command in force when it took effect (``NO_ECHO`` = -1: none yet)."""
    e = float(delay_echo_s)
    if not (e == NO_ECHO or (math.isfinite(e) and e >= 0.0)):
        raise ValueError(f"STATE delay echo must be >= 0 or {NO_ECHO:g}, got {delay_echo_s!r}")
    xs = np.asarray(x, dtype=float).reshape(-1)
    if xs.shape != (13,):
        raise ValueError(f"STATE payload needs 13 floats, got shape {np.shape(x)}")
    vals = xs.tolist()  # the 13 states and the echo as one list: no array built for np.append (~1 us)
    vals.append(e)
    return _pack_vec(_FULL[Kind.STATE], Kind.STATE, vehicle, seq, t_s, vals, stamp_ns)


def _state_echo(vals) -> float:
    """A STATE message's delay echo [s] from its 14 decoded floats, checked: -1 or >= 0."""
    e = vals[13]
    if not (e == NO_ECHO or e >= 0.0):
        raise WireError(f"STATE delay echo {e!r} is negative (only {NO_ECHO:g} = none is allowed)")
    return float(e)


def encode_rotor(vehicle: int, seq: int, t_s: float, rotor_rad_s, stamp_ns: int | None = None) -> bytes:
    """Rotor command sample: (4,) rotor speeds [rad/s]."""
    return _encode_vec(Kind.ROTOR, vehicle, seq, t_s, rotor_rad_s, stamp_ns)


def encode_outer(
    vehicle: int, seq: int, t_s: float, thrust_enu_n, yaw_rad: float, stamp_ns: int | None = None
) -> bytes:
    """Outer command sample: thrust vector tau_p (3,) in ENU [N] and desired yaw [rad]."""
    vals = np.concatenate([np.asarray(thrust_enu_n, dtype=float).reshape(-1), [float(yaw_rad)]])
    return _encode_vec(Kind.OUTER, vehicle, seq, t_s, vals, stamp_ns)


def encode_link(vehicle: int, seq: int, t_s: float, stats: LinkStats, stamp_ns: int | None = None) -> bytes:
    """Link statistics sample (NaN allowed in the time fields: "not measured yet")."""
    counts = [
        stats.received,
        stats.applied,
        stats.late,
        stats.lost,
        stats.duplicated,
        stats.out_of_order,
        stats.decode_errors,
        stats.flags,
    ]
    counts = [min(max(int(c), 0), 0xFFFFFFFF) for c in counts]
    times = [stats.applied_delay_s, stats.age_last_s, stats.age_p50_s, stats.age_p99_s]
    return _header(Kind.LINK, vehicle, seq, t_s, stamp_ns) + _LINK.pack(*counts, *map(float, times))


def encode_onboard_config(vehicle: int, seq: int, t_s: float, config: OnboardConfig,
                          stamp_ns: int | None = None) -> bytes:
    """Onboard config sample (``seq``: the sender's config generation); every value must be finite."""
    vals = np.asarray(config.values, dtype=float).reshape(-1).tolist()
    if not 0 < len(vals) <= MAX_SECTION:
        raise ValueError(f"ONBOARD_CONFIG carries 1..{MAX_SECTION} values, got {len(vals)}")
    if not _all_finite(vals):
        raise ValueError(f"ONBOARD_CONFIG payload has a non-finite value: {vals}")
    flags = CONFIG_RESET if config.reset else 0
    return (_header(Kind.ONBOARD_CONFIG, vehicle, seq, t_s, stamp_ns)
            + _CONFIG_HEAD.pack(flags, config.layout_id & 0xFFFFFFFF, len(vals))
            + struct.pack(f"<{len(vals)}d", *vals))


def encode_onboard_status(vehicle: int, seq: int, t_s: float, status: OnboardStatus,
                          stamp_ns: int | None = None) -> bytes:
    """Onboard status sample (``seq``: the plant's control step); k_hat_q and rotor speeds finite."""
    floats = [float(status.k_hat_q), *np.asarray(status.rotor_rad_s, dtype=float).reshape(-1).tolist()]
    if len(floats) != 5:
        raise ValueError(f"ONBOARD_STATUS needs 4 rotor speeds, got {len(floats) - 1}")
    if not _all_finite(floats):
        raise ValueError(f"ONBOARD_STATUS payload has a non-finite value: {floats}")
    counts = [min(max(int(c), 0), 0xFFFFFFFF) for c in (status.config_seq, status.config_rejected)]
    return _header(Kind.ONBOARD_STATUS, vehicle, seq, t_s, stamp_ns) + _STATUS.pack(*counts, *floats)


def _decode_config(buf: bytes, size: int) -> OnboardConfig:
    if size < _CONFIG_HEAD.size:
        raise WireError(f"ONBOARD_CONFIG payload is {size} bytes, needs at least {_CONFIG_HEAD.size}")
    flags, layout_id, n = _CONFIG_HEAD.unpack_from(buf, HEADER_SIZE)
    if not 0 < n <= MAX_SECTION:
        raise WireError(f"ONBOARD_CONFIG says {n} values, allowed 1..{MAX_SECTION}")
    if size != _CONFIG_HEAD.size + 8 * n:
        raise WireError(f"ONBOARD_CONFIG payload is {size} bytes, {n} values need {_CONFIG_HEAD.size + 8 * n}")
    if flags & ~_CONFIG_FLAGS:
        raise WireError(f"ONBOARD_CONFIG has unknown flag bits {flags & ~_CONFIG_FLAGS:#x}")
    values = np.array(struct.unpack_from(f"<{n}d", buf, HEADER_SIZE + _CONFIG_HEAD.size))
    if not np.all(np.isfinite(values)):
        bad = int(np.flatnonzero(~np.isfinite(values))[0])
        raise WireError(f"ONBOARD_CONFIG payload has a non-finite value at {bad}: {values[bad]!r}")
    return OnboardConfig(values, layout_id, bool(flags & CONFIG_RESET))


def _decode_fast(buf: bytes, expect_kind, expect_vehicle) -> Message | None:
    """A well-formed float sample (STATE / ROTOR / OUTER) in one unpack; None: let :func:`decode`'s
    checks say what is wrong (or decode another kind)."""
    fast = _FULL_BY_CODE.get(buf[3]) if len(buf) > 3 else None
    if fast is None or len(buf) != fast[1].size or buf[:3] != _PREFIX:
        return None
    kind = fast[0]
    if not (expect_kind is None or kind == expect_kind or (isinstance(expect_kind, tuple) and kind in expect_kind)):
        return None
    fields = fast[1].unpack(buf)
    vals = fields[7:]
    if not ((expect_vehicle is None or fields[3] == expect_vehicle) and math.isfinite(fields[5])
            and _all_finite(vals)):
        return None
    if kind == Kind.STATE:
        e = _state_echo(vals)
        return _float_message(kind, fields[3], fields[4], fields[5], fields[6], np.array(vals[:13]), e)
    return _float_message(kind, fields[3], fields[4], fields[5], fields[6], np.array(vals))


def _decode_header(buf: bytes, expect_kind, expect_vehicle) -> tuple[Kind, int, int, float, int]:
    """(kind, vehicle, seq, t_s, stamp_ns) of a sample whose header is ours and as expected."""
    if len(buf) < HEADER_SIZE:
        raise WireError(f"sample too short: {len(buf)} bytes, header needs {HEADER_SIZE}")
    magic, version, kind_raw, vehicle, seq, t_s, stamp_ns = _HEADER.unpack_from(buf)
    if magic != MAGIC:
        raise WireError(f"bad magic {magic!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise WireError(f"unsupported wire version {version}, this build speaks {VERSION}")
    try:
        kind = Kind(kind_raw)
    except ValueError:
        raise WireError(f"unknown sample kind {kind_raw}") from None
    if expect_kind is not None:
        allowed = expect_kind if isinstance(expect_kind, tuple) else (expect_kind,)
        if kind not in allowed:
            raise WireError(f"unexpected kind {kind.name}, expected {'/'.join(k.name for k in allowed)}")
    if expect_vehicle is not None and vehicle != expect_vehicle:
        raise WireError(f"sample for vehicle hash {vehicle:#010x}, expected {expect_vehicle:#010x}")
    return kind, vehicle, seq, t_s, stamp_ns


def _payload_status(kind: Kind, buf: bytes, size: int) -> dict:
    cseq, rejected, *floats = _STATUS.unpack_from(buf, HEADER_SIZE)
    if not all(map(math.isfinite, floats)):
        raise WireError(f"ONBOARD_STATUS payload has a non-finite value: {floats}")
    return {"status": OnboardStatus(cseq, rejected, floats[0], np.array(floats[1:5]))}


def _payload_link(kind: Kind, buf: bytes, size: int) -> dict:
    return {"link": LinkStats(*_LINK.unpack_from(buf, HEADER_SIZE))}


def _payload_config(kind: Kind, buf: bytes, size: int) -> dict:
    return {"config": _decode_config(buf, size)}


def _payload_vec(kind: Kind, buf: bytes, size: int) -> dict:
    values = np.array(_VEC[kind].unpack_from(buf, HEADER_SIZE))
    if not np.all(np.isfinite(values)):
        raise WireError(f"{kind.name} payload has a non-finite value: {values.tolist()}")
    if kind == Kind.STATE:
        return {"values": values[:13].copy(), "delay_echo_s": _state_echo(values.tolist())}
    return {"values": values}


#: The payload decoder of each kind: (kind, buf, payload size) -> the Message fields it fills.
_PAYLOAD_DECODERS = {
    Kind.ONBOARD_CONFIG: _payload_config,
    Kind.ONBOARD_STATUS: _payload_status,
    Kind.LINK: _payload_link,
    **{k: _payload_vec for k in _VEC},
}


def decode(buf, expect_kind: Kind | None = None, expect_vehicle: int | None = None) -> Message:
    """Decode one sample; raise ``WireError`` naming what was wrong.

    Args:
        buf: bytes-like (``bytes``, ``memoryview``, or a ``zenoh.ZBytes``).
        expect_kind: reject other kinds (or any of a tuple of kinds) when given.
        expect_vehicle: reject samples of another vehicle hash when given.
    """
    if hasattr(buf, "to_bytes"):
        buf = buf.to_bytes()
    buf = bytes(buf)
    msg = _decode_fast(buf, expect_kind, expect_vehicle)  # the per-step path; the checks below say why not
    if msg is not None:
        return msg
    kind, vehicle, seq, t_s, stamp_ns = _decode_header(buf, expect_kind, expect_vehicle)
    size = len(buf) - HEADER_SIZE
    if kind != Kind.ONBOARD_CONFIG and size != _PAYLOAD_SIZE[kind]:  # a config says its own size
        raise WireError(f"{kind.name} payload is {size} bytes, expected {_PAYLOAD_SIZE[kind]}")
    if not math.isfinite(t_s):
        raise WireError(f"non-finite sim time {t_s!r}")
    return Message(kind, vehicle, seq, t_s, stamp_ns, **_PAYLOAD_DECODERS[kind](kind, buf, size))


class DecodeCounter:
    """Counts samples that failed to decode; logs the first one of each key with the reason."""

    def __init__(self, logger: logging.Logger) -> None:
        self._log = logger
        self.count = 0
        self._seen: set[str] = set()

    def failed(self, key: str, err: Exception) -> None:
        """Record one dropped sample received on ``key``."""
        self.count += 1
        if key not in self._seen:
            self._seen.add(key)
            self._log.warning("dropped malformed sample on %s: %s (further ones only counted)", key, err)
