"""Counter-based random numbers: every draw is a pure function of (seed, stream, seq).

A vectorised caller asking for seq 0..K-1 at once and an online caller asking for one seq at a time get
bit-identical values, because nothing depends on call order or on a generator's internal state.

Construction: the (seed, stream) pair is turned into a 64-bit key by ``numpy.random.SeedSequence`` (stable
across numpy versions by numpy's policy); draw number ``seq`` is the splitmix64 output
``mix64(key + (seq + 1) * GAMMA)`` (Steele, Lea, Flood 2014), computed in numpy uint64 arithmetic, which
wraps modulo 2**64 as splitmix64 requires.
"""

from __future__ import annotations

import numpy as np

_GAMMA = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)
_TWO_M53 = 2.0**-53

# Stream ids: one independent stream per use, so equal seeds in different tables do not correlate.
STREAM_JITTER_A = 1
STREAM_JITTER_B = 2
STREAM_LOSS = 3
STREAM_BURST_START = 4
STREAM_BURST_LENGTH = 5
STREAM_DUPLICATE = 6
STREAM_MEASUREMENT_A = 7  # delay measurement noise (measurement.py)
STREAM_MEASUREMENT_B = 8


def as_seq(seq: np.ndarray | int) -> np.ndarray:
    """Validate sequence numbers: integers (any integer dtype or Python int) >= 0; returns an int64 array."""
    arr = np.asarray(seq)
    if arr.dtype == np.bool_ or not np.issubdtype(arr.dtype, np.integer):
        raise TypeError(f"seq must be an integer array, got dtype {arr.dtype}")
    if arr.size and int(arr.min()) < 0:
        raise ValueError(f"seq must be >= 0, got min {int(arr.min())}")
    return arr.astype(np.int64, copy=False)


def stream_key(seed: int, stream: int) -> np.uint64:
    """64-bit key of stream ``stream`` under ``seed`` (any int >= 0)."""
    state = np.random.SeedSequence(entropy=int(seed), spawn_key=(int(stream),)).generate_state(1, np.uint64)
    return np.uint64(state[0])


def _mix64(z: np.ndarray) -> np.ndarray:
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


def bits64(key: np.uint64, seq: np.ndarray) -> np.ndarray:
    """Raw 64-bit draw number ``seq`` of the stream ``key`` (seq: int64 array >= 0, as from ``as_seq``)."""
    s = np.asarray(seq, dtype=np.int64).astype(np.uint64)
    with np.errstate(over="ignore"):
        return _mix64(key + (s + np.uint64(1)) * _GAMMA)


def uniform01(key: np.uint64, seq: np.ndarray) -> np.ndarray:
    """Uniform draws in [0, 1) with 53-bit resolution, same shape as ``seq``."""
    return (bits64(key, seq) >> _S11).astype(np.float64) * _TWO_M53


def uniform01_open0(key: np.uint64, seq: np.ndarray) -> np.ndarray:
    """Uniform draws in (0, 1] (safe to take the logarithm of)."""
    return ((bits64(key, seq) >> _S11).astype(np.float64) + 1.0) * _TWO_M53


def standard_normal(key_a: np.uint64, key_b: np.uint64, seq: np.ndarray) -> np.ndarray:
    """Standard normal draws by Box-Muller on two independent uniform streams."""
    u1 = uniform01_open0(key_a, seq)
    u2 = uniform01(key_b, seq)
    return np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2)
