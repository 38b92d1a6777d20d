"""Online delay line for processes (plant side in sim time or wall time): push samples, pop the applied one.

Same rule as ``schedule`` (package docstring); equivalence is tested. Bounded memory: at most
``max_pending`` samples in flight (tail drop beyond, counted as ``overflow``) and a bounded window of
recently seen seqs for duplicate detection.
"""

from __future__ import annotations

import heapq
import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from qdelay_sitl.delay.profile import DelayProfile
from qdelay_sitl.delay.schedule import ARRIVAL_TOL_S
from qdelay_sitl.limits import DELAY_LINE_SLOTS


@dataclass
class DelayLineStats:
    """Counters of a ``DelayLine``. Every accepted sample ends as exactly one of applied / superseded /
    out_of_order, or is still pending: ``received == applied + superseded + out_of_order + pending``.

    Attributes:
        pushed: calls to ``push``.
        received: samples accepted into the line (not lost, not duplicate, not overflow).
        applied: samples that became the value returned by ``pop_applied``.
        superseded: arrived in order but replaced by a newer arrival before any ``pop_applied`` returned it.
        out_of_order: arrived after a newer sample had arrived, hence discarded (never applied).
        lost: dropped by the profile's injected loss.
        duplicated: a seq pushed again (the copy is dropped; it cannot change the applied value).
        overflow: dropped because ``max_pending`` samples were already in flight.
        pending: samples in flight now.
        last_seq: seq of the applied sample, -1 before any.
        last_delay_s: total delay of the applied sample, due time - send time [s] (measured transport plus
            injected), NaN before any.
        last_injected_delay_s: injected part of it [s], NaN before any.
    """

    pushed: int = 0
    received: int = 0
    applied: int = 0
    superseded: int = 0
    out_of_order: int = 0
    lost: int = 0
    duplicated: int = 0
    overflow: int = 0
    pending: int = 0
    last_seq: int = -1
    last_delay_s: float = math.nan
    last_injected_delay_s: float = math.nan


class DelayLine:
    """Zero-order hold on the newest arrived sample, with injected delay, loss and bounded memory.

    Args:
        profile: injected delay/loss; None = no injection (only the measured arrival times count).
        max_pending: most samples in flight at once; size it >= ``profile.max_delay_s`` x send rate plus
            the transport's share (default 4096 covers 0.8 s at 1 kHz five times over).
        seen_history: how many recent seqs are remembered for duplicate detection (default 4 x
            max_pending); an older duplicate is counted as out_of_order instead.
        tol_s: arrival tolerance [s], same as ``schedule``.

    All times are float seconds on the caller's clock (sim or wall); ``t_arrival_s`` and ``t_now_s`` must
    share one clock.
    """

    def __init__(
        self,
        profile: DelayProfile | None = None,
        *,
        max_pending: int = DELAY_LINE_SLOTS,
        seen_history: int | None = None,
        tol_s: float = ARRIVAL_TOL_S,
    ) -> None:
        if isinstance(max_pending, bool) or not isinstance(max_pending, int) or max_pending < 1:
            raise ValueError(f"max_pending must be an integer >= 1, got {max_pending!r}")
        history = 4 * max_pending if seen_history is None else seen_history
        if isinstance(history, bool) or not isinstance(history, int) or history < 1:
            raise ValueError(f"seen_history must be an integer >= 1, got {seen_history!r}")
        self.profile = profile
        self.max_pending = max_pending
        self.tol_s = float(tol_s)
        self.stats = DelayLineStats()
        # heap of (due_s, seq, t_send_s, injected_s, value); seq unique among pending, so never ties
        self._heap: list[tuple[float, int, float, float, Any]] = []
        self._pending_seqs: set[int] = set()
        self._seen: set[int] = set()
        self._seen_order: deque[int] = deque()
        self._seen_cap = history
        self._current: Any = None
        self._current_seq = -1  # newest arrived seq (the applied one after the next pop)
        self._fresh = False  # _current arrived since the last pop_applied
        self._current_meta = (math.nan, math.nan)  # (total delay, injected delay) of _current [s]

    @property
    def applied_seq(self) -> int:
        """Seq of the sample returned by the last ``pop_applied``, -1 before any."""
        return self.stats.last_seq

    def _remember(self, seq: int) -> None:
        self._seen.add(seq)
        self._seen_order.append(seq)
        if len(self._seen_order) > self._seen_cap:
            self._seen.discard(self._seen_order.popleft())

    def drop_lost(self, seq: int) -> bool:
        """Decide the profile's injected loss of ``seq`` now, when the sample reaches the receiver: a lost
        sample never arrives, so a caller that keeps an arrival watchdog asks this first and lets only kept
        samples refresh it. True: lost (counted in ``pushed`` and ``lost``, remembered as seen; do not push
        it). False: kept; push it with ``loss_drawn=True`` so the draw is not made twice."""
        if self.profile is None or not bool(self.profile.lost(np.array([int(seq)]))[0]):
            return False
        self.stats.pushed += 1
        self.stats.lost += 1
        self._remember(int(seq))
        return True

    def push(
        self, seq: int, t_send_s: float, value: Any, t_arrival_s: float | None = None, *, loss_drawn: bool = False
    ) -> bool:
        """Offer one sample. Returns True if it was accepted into the line (it may still be discarded later
        as out_of_order or superseded).

        Args:
            seq: sequence number (int >= 0), increasing with send order.
            t_send_s: send time [s] (the profile's h is evaluated here).
            value: the sample (any object; held, never copied).
            t_arrival_s: measured real arrival time [s]; the injected delay is added on top. Default
                ``t_send_s`` (no transport, e.g. the in-process runner).
            loss_drawn: ``drop_lost(seq)`` already kept this sample; skip the loss draw.

        Raises ValueError (line unchanged) for a negative/non-integer seq or non-finite times.
        """
        if isinstance(seq, bool) or not isinstance(seq, int | np.integer) or seq < 0:
            raise ValueError(f"seq must be an integer >= 0, got {seq!r}")
        seq = int(seq)
        t_send = float(t_send_s)
        t_arr = t_send if t_arrival_s is None else float(t_arrival_s)
        if not (math.isfinite(t_send) and math.isfinite(t_arr)):
            raise ValueError(f"times must be finite, got t_send_s={t_send_s!r}, t_arrival_s={t_arrival_s!r}")
        st = self.stats
        st.pushed += 1
        if seq in self._seen or seq in self._pending_seqs or seq == self._current_seq:
            st.duplicated += 1
            return False
        self._remember(seq)
        injected = 0.0
        if self.profile is not None:
            if not loss_drawn and bool(self.profile.lost(np.array([seq]))[0]):
                st.lost += 1
                return False
            injected = float(self.profile.delays_s(np.array([t_send]), np.array([seq]))[0])
        if len(self._heap) >= self.max_pending:
            st.overflow += 1
            return False
        st.received += 1
        if seq < self._current_seq:  # a newer sample has already arrived: this one can never apply
            st.out_of_order += 1
            return True
        heapq.heappush(self._heap, (t_arr + injected, seq, t_send, injected, value))
        self._pending_seqs.add(seq)
        st.pending = len(self._heap)
        return True

    def pop_applied(self, t_now_s: float) -> Any:
        """The value applied at ``t_now_s`` [s]: the newest (highest seq) sample arrived by then, held until
        a newer one arrives; None before anything arrived (the caller chooses the initial hold).
        """
        t = float(t_now_s)
        if math.isnan(t):
            raise ValueError("t_now_s must not be NaN")
        st = self.stats
        heap = self._heap
        limit = t + self.tol_s
        while heap and heap[0][0] <= limit:
            due, seq, t_send, injected, value = heapq.heappop(heap)
            self._pending_seqs.discard(seq)
            if seq < self._current_seq:
                st.out_of_order += 1
                continue
            if self._fresh:
                st.superseded += 1
            self._current = value
            self._current_seq = seq
            self._fresh = True
            self._current_meta = (due - t_send, injected)
        st.pending = len(heap)
        if self._fresh:
            self._fresh = False
            st.applied += 1
            st.last_seq = self._current_seq
            st.last_delay_s, st.last_injected_delay_s = self._current_meta
        return self._current
