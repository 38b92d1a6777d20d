"""Pure bookkeeping of the plant's command link: sequence tracking, arrival watchdog, age statistics.

No clock and no I/O: callers pass times in. Used by ``plant/process.py`` in both lockstep (sim time
for delays, wall time for the watchdog) and realtime (wall time throughout).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

import numpy as np

from qdelay_sitl.spill import CHUNK_ROWS, SpillColumn

# Age histogram bin edges [s]: 0 .. 10 ms in 0.1 ms steps, .. 100 ms in 1 ms, .. 2 s in 10 ms, then open.
# Fine enough that the live percentiles (``histogram_percentile``) are within one bin of the exact ones.
AGE_BIN_EDGES_S = np.concatenate(
    [np.arange(100) * 1e-4, 0.01 + np.arange(90) * 1e-3, 0.1 + np.arange(191) * 1e-2, [math.inf]]
)


@dataclass
class CommandTracker:
    """Classifies command arrivals by sequence number (= the state seq they answer).

    ``arrived(seq)`` returns True if the command is new and newest (use it), False if it is a duplicate or
    older than one already received (drop it: a newer input is never replaced by an older one).
    Lost = sequence numbers skipped; a skipped one that arrives later is re-counted as out of order.
    """

    highest: int = -1
    received: int = 0
    lost: int = 0
    duplicated: int = 0
    out_of_order: int = 0
    _recent: set = field(default_factory=set)
    _window: int = 4096

    def arrived(self, seq: int) -> bool:
        if seq in self._recent:
            self.duplicated += 1
            return False
        self._recent.add(seq)
        if len(self._recent) > 2 * self._window:
            floor = self.highest - self._window
            self._recent = {s for s in self._recent if s >= floor}
        if seq < self.highest:
            self.out_of_order += 1
            self.lost = max(0, self.lost - 1)
            return False
        if self.highest >= 0:
            self.lost += seq - self.highest - 1
        self.highest = seq
        self.received += 1
        return True


@dataclass
class Watchdog:
    """Command watchdog on *arrival* time (not application time, so long injected delays never trip it).

    The link is judged on what it owes: a command answers a state, so the silence runs from the first state
    sent after the last arrival (or from ``arm(now)``), and ``expired(now)`` is True once it passed
    ``timeout_s``. Time in which the plant itself sent nothing is not the link's: where two states ``sent``
    with a ``period_s`` (realtime) are more than two periods apart, the plant was not running (a host stall:
    hypervisor steal, the scheduler), no state left it for the gateway to answer, and its own arrivals were
    stamped late, so that gap less one period is excused (``excused_s``). Before, a 0.7 s stall of the plant
    counted as 0.7 s of link silence in its catch-up steps and cut the rotors of a healthy link. A gateway
    that stops answering while the plant sends on time trips it as before (no gap to excuse).
    """

    timeout_s: float
    last_arrival_s: float = math.nan
    owed_since_s: float = math.nan  # the first state sent since the last arrival [s], NaN: none owed
    excused_s: float = 0.0  # the plant's own send gaps since ``owed_since_s`` [s]
    _last_sent_s: float = math.nan

    def arm(self, now_s: float) -> None:
        self.last_arrival_s = self.owed_since_s = now_s
        self.excused_s = 0.0
        self._last_sent_s = math.nan

    def arrived(self, now_s: float) -> None:
        self.last_arrival_s = now_s
        self.owed_since_s = math.nan
        self.excused_s = 0.0

    def owe_nothing(self) -> None:
        """The plant sent nothing (its state line delivered no sample yet): no answer is owed until it does."""
        self.owed_since_s = math.nan
        self.excused_s = 0.0
        self._last_sent_s = math.nan

    def sent(self, now_s: float, period_s: float | None = None) -> None:
        """A state went out at ``now_s``; ``period_s``: the period states are due at (realtime), None: no
        schedule (lockstep re-sends), no gap excused."""
        if math.isnan(self.owed_since_s):
            self.owed_since_s, self.excused_s = now_s, 0.0
        elif period_s is not None and math.isfinite(self._last_sent_s):
            gap = now_s - self._last_sent_s
            if gap > 2.0 * period_s:
                self.excused_s += gap - period_s
        self._last_sent_s = now_s

    def silence_s(self, now_s: float) -> float:
        """The link's silence at ``now_s`` [s]: since the first state owed, less the plant's own gaps."""
        if math.isnan(self.owed_since_s):
            return 0.0
        return now_s - self.owed_since_s - self.excused_s

    def expired(self, now_s: float) -> bool:
        return self.silence_s(now_s) > self.timeout_s


def histogram_percentile(counts: np.ndarray, edges: np.ndarray, q: float) -> float:
    """The ``q``-th percentile [s] of samples counted in the bins ``[edges[i], edges[i+1])``, linear
    within the bin (the open last bin answers its lower edge); NaN if nothing is counted. Exact to one
    bin with ``AGE_BIN_EDGES_S``: 0.1 ms below 10 ms, 1 ms below 100 ms, 10 ms below 2 s."""
    n = int(counts.sum())
    if n == 0:
        return math.nan
    rank = q / 100.0 * n
    cum = np.cumsum(counts)
    i = min(int(np.searchsorted(cum, rank, side="left")), len(counts) - 1)
    lo, hi = float(edges[i]), float(edges[i + 1])
    if not math.isfinite(hi) or counts[i] == 0:
        return lo
    below = float(cum[i] - counts[i])
    return lo + (hi - lo) * min(1.0, max(0.0, (rank - below) / float(counts[i])))


class AgeStats:
    """State-to-command age: wall time from sending state ``seq`` to the arrival of command ``seq``.

    Bounded memory for a session of any length: the live percentiles come from the fixed histogram
    ``counts`` (``histogram_percentile``); every age is also kept for the flight log in a ``SpillColumn``
    (one chunk in memory, the rest on disk), whose exact percentiles the end-of-flight report uses."""

    def __init__(self, chunk_rows: int = CHUNK_ROWS) -> None:
        self._sent: dict[int, float] = {}
        self.counts = np.zeros(len(AGE_BIN_EDGES_S) - 1, dtype=np.int64)
        self._edges = AGE_BIN_EDGES_S.tolist()  # bisect on a list: no numpy call per sample
        self._samples = SpillColumn(float, chunk_rows=chunk_rows)
        self.last_s = math.nan

    def sent(self, seq: int, now_s: float) -> None:
        """State ``seq`` sent at ``now_s`` (first send counts; resends keep the first time)."""
        self._sent.setdefault(seq, now_s)
        if len(self._sent) > 4096:
            for s in sorted(self._sent)[:2048]:
                del self._sent[s]

    def answered(self, seq: int, now_s: float) -> float:
        """Command for ``seq`` arrived at ``now_s``; returns the age [s] (NaN if the state is unknown)."""
        t0 = self._sent.pop(seq, None)
        if t0 is None:
            return math.nan
        age = now_s - t0
        self.last_s = age
        self.counts[bisect.bisect_right(self._edges, age) - 1] += 1
        self._samples.append(age)
        return age

    @property
    def column(self) -> SpillColumn:
        """Every age [s] in arrival order (for ``save_npz``)."""
        return self._samples

    @property
    def samples(self) -> np.ndarray:
        """Every age [s] in arrival order, loaded whole (end of flight)."""
        return self._samples.to_array()

    def percentile(self, q: float) -> float:
        """Live percentile [s] of the ages so far, from the histogram (cost independent of the length)."""
        return histogram_percentile(self.counts, AGE_BIN_EDGES_S, q)
