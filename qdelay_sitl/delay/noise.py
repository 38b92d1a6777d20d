"""Seeded per-sample perturbations: jitter on the delay, packet loss (with optional bursts), duplication.

Every draw is a pure function of (seed, seq) (see ``_counter``), so a process sampling one packet at a time
and the batched runner sampling a whole run at once see exactly the same jitter, losses and duplicates.

Burst model (documented simple alternative to Gilbert-Elliott, chosen because it stays counter-based):
each seq s independently starts a burst with probability ``burst_probability``; a burst started at s has a
length L(s) >= 1 drawn geometric with mean ``burst_mean_length`` samples, truncated at
``burst_max_length``; seq k is lost if it is covered by a burst (s <= k < s + L(s)) or by the independent
per-sample loss of probability ``probability``. Long-run burst-loss fraction
1 - prod_{j >= 0} (1 - b q^j), q = 1 - 1/mean_length (about b * mean_length when that is small).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from qdelay_sitl.delay import _counter as C


def _check_prob(name: str, p: float) -> None:
    if not (math.isfinite(p) and 0.0 <= p <= 1.0):
        raise ValueError(f"{name} must be in [0, 1], got {p}")


def _check_seed(seed: int) -> None:
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")


@dataclass(frozen=True)
class UniformJitter:
    """Jitter j(seq) uniform on [offset_s - width_s/2, offset_s + width_s/2) [s]."""

    width_s: float
    seed: int = 0
    offset_s: float = 0.0
    _key: np.uint64 = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.width_s) and self.width_s >= 0.0):
            raise ValueError(f"width_s must be finite and >= 0, got {self.width_s}")
        if not math.isfinite(self.offset_s):
            raise ValueError(f"offset_s must be finite, got {self.offset_s}")
        _check_seed(self.seed)
        object.__setattr__(self, "_key", C.stream_key(self.seed, C.STREAM_JITTER_A))

    def offsets_s(self, seq: np.ndarray) -> np.ndarray:
        u = C.uniform01(self._key, C.as_seq(seq))
        return self.offset_s + self.width_s * (u - 0.5)

    @property
    def max_offset_s(self) -> float:
        return self.offset_s + 0.5 * self.width_s


@dataclass(frozen=True)
class GaussianJitter:
    """Jitter j(seq) = offset_s + sigma_s * z, z standard normal clipped to [-clip_sigma, clip_sigma] [s].

    The clip keeps ``max_delay_s`` finite (buffers are sized from it); at the default 4 sigma it touches
    0.006 % of samples.
    """

    sigma_s: float
    seed: int = 0
    offset_s: float = 0.0
    clip_sigma: float = 4.0
    _keys: tuple[np.uint64, np.uint64] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.sigma_s) and self.sigma_s >= 0.0):
            raise ValueError(f"sigma_s must be finite and >= 0, got {self.sigma_s}")
        if not math.isfinite(self.offset_s):
            raise ValueError(f"offset_s must be finite, got {self.offset_s}")
        if not (math.isfinite(self.clip_sigma) and self.clip_sigma > 0.0):
            raise ValueError(f"clip_sigma must be finite and > 0, got {self.clip_sigma}")
        _check_seed(self.seed)
        keys = (C.stream_key(self.seed, C.STREAM_JITTER_A), C.stream_key(self.seed, C.STREAM_JITTER_B))
        object.__setattr__(self, "_keys", keys)

    def offsets_s(self, seq: np.ndarray) -> np.ndarray:
        z = C.standard_normal(self._keys[0], self._keys[1], C.as_seq(seq))
        return self.offset_s + self.sigma_s * np.clip(z, -self.clip_sigma, self.clip_sigma)

    @property
    def max_offset_s(self) -> float:
        return self.offset_s + self.clip_sigma * self.sigma_s


Jitter = UniformJitter | GaussianJitter

# Above this many (seq x burst length) cells at once the scattered-seq path works in chunks.
_BURST_CHUNK_CELLS = 1 << 20


@dataclass(frozen=True)
class LossModel:
    """Packet loss: independent per-sample loss ``probability`` plus optional bursts (module docstring)."""

    probability: float = 0.0
    seed: int = 0
    burst_probability: float = 0.0
    burst_mean_length: float = 1.0
    burst_max_length: int | None = None  # default ceil(10 * burst_mean_length)
    _keys: tuple[np.uint64, np.uint64, np.uint64] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _check_prob("probability", self.probability)
        _check_prob("burst_probability", self.burst_probability)
        _check_seed(self.seed)
        if not (math.isfinite(self.burst_mean_length) and self.burst_mean_length >= 1.0):
            raise ValueError(f"burst_mean_length must be >= 1 sample, got {self.burst_mean_length}")
        if self.burst_max_length is None:
            object.__setattr__(self, "burst_max_length", int(math.ceil(10.0 * self.burst_mean_length)))
        n = self.burst_max_length
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
            raise ValueError(f"burst_max_length must be an integer >= 1, got {n!r}")
        keys = tuple(C.stream_key(self.seed, s) for s in (C.STREAM_LOSS, C.STREAM_BURST_START,
                                                          C.STREAM_BURST_LENGTH))
        object.__setattr__(self, "_keys", keys)

    def lost(self, seq: np.ndarray) -> np.ndarray:
        """Boolean array, True where sample ``seq`` is lost."""
        s = C.as_seq(seq)
        out = C.uniform01(self._keys[0], s) < self.probability
        if self.burst_probability > 0.0 and s.size:
            out |= self._in_burst(s)
        return out

    def _burst_end(self, start_seq: np.ndarray) -> np.ndarray:
        """Exclusive end s + L(s) of the burst starting at each seq, or -1 where no burst starts."""
        starts = C.uniform01(self._keys[1], start_seq) < self.burst_probability
        m = self.burst_mean_length
        if m <= 1.0:
            length = np.ones(start_seq.shape, dtype=np.int64)
        else:
            # geometric on {1, 2, ...} with P(L > k) = q**k, q = 1 - 1/m, by inversion
            u = C.uniform01_open0(self._keys[2], start_seq)
            length = 1 + np.floor(np.log(u) / math.log1p(-1.0 / m)).astype(np.int64)
        length = np.minimum(length, self.burst_max_length)
        return np.where(starts, start_seq + length, -1)

    def _in_burst(self, s: np.ndarray) -> np.ndarray:
        lmax = int(self.burst_max_length)
        flat = s.ravel()
        lo = max(int(flat.min()) - lmax + 1, 0)
        hi = int(flat.max())
        if hi - lo + 1 <= 4 * (flat.size + lmax):
            # dense: every possible burst start in [lo, hi] once, running max of the burst ends
            reach = np.maximum.accumulate(self._burst_end(np.arange(lo, hi + 1, dtype=np.int64)))
            return (reach[flat - lo] > flat).reshape(s.shape)
        # scattered seqs: look back lmax starts from each seq, in bounded chunks
        out = np.empty(flat.shape, dtype=bool)
        back = np.arange(lmax, dtype=np.int64)
        step = max(1, _BURST_CHUNK_CELLS // lmax)
        for i in range(0, flat.size, step):
            k = flat[i:i + step, None]
            cand = k - back[None, :]
            valid = cand >= 0
            ends = self._burst_end(np.where(valid, cand, 0))
            out[i:i + step] = np.any(valid & (ends > k), axis=1)
        return out.reshape(s.shape)


@dataclass(frozen=True)
class DuplicationModel:
    """Each sample is delivered twice with probability ``probability`` (independent per seq).

    Under the delay-line rule a duplicate never changes the applied value: the copy carries the same seq
    and value, so it is either the sample already applied or older than one already applied. Shells use
    ``duplicated(seq)`` to exercise the receivers' duplicate handling; ``schedule`` can ignore it.
    """

    probability: float = 0.0
    seed: int = 0
    _key: np.uint64 = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _check_prob("probability", self.probability)
        _check_seed(self.seed)
        object.__setattr__(self, "_key", C.stream_key(self.seed, C.STREAM_DUPLICATE))

    def duplicated(self, seq: np.ndarray) -> np.ndarray:
        return C.uniform01(self._key, C.as_seq(seq)) < self.probability
