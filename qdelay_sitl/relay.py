"""A standalone delay relay between two Zenoh sessions, for any key expression (issue 3).

Every sample received on the *input* session under ``key_expr`` is re-published on the *output* session
after the injected delay of a ``DelayProfile`` (wall time; sample ``seq`` = arrival counter, sent at
``t`` = seconds since the relay started), dropped if the profile loses it, sent twice if it duplicates
it. Each sample keeps its payload, encoding and attachment; the key can be remapped
(``from_prefix`` -> ``to_prefix``) so input and output may also share one Zenoh network without the
relay hearing itself.

Scheduling: a heap of due times served by one thread that sleeps on a condition variable until the
earliest one is due (measured error in ``bench_processes.py``). Samples with equal due times keep their
arrival order.
"""

from __future__ import annotations

import heapq
import logging
import threading
import time
from dataclasses import dataclass

import zenoh

from qdelay_sitl.delay.profile import DelayProfile

log = logging.getLogger(__name__)


@dataclass
class RelayStats:
    received: int = 0
    forwarded: int = 0
    lost: int = 0
    duplicated: int = 0
    late_max_s: float = 0.0  # worst lateness of a forward vs its due time [s]


class DelayRelay:
    """Delays ``key_expr`` from ``inp`` to ``out`` (both open sessions, owned by the caller)."""

    def __init__(
        self,
        inp: zenoh.Session,
        out: zenoh.Session,
        key_expr: str,
        profile: DelayProfile,
        from_prefix: str | None = None,
        to_prefix: str | None = None,
    ) -> None:
        if (from_prefix is None) != (to_prefix is None):
            raise ValueError("give both from_prefix and to_prefix, or neither")
        self.inp, self.out = inp, out
        self.key_expr = key_expr
        self._profile = profile
        self._from, self._to = from_prefix, to_prefix
        self.stats = RelayStats()
        self._heap: list = []
        self._count = 0
        self._cv = threading.Condition()
        self._stop = False
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self._serve, name="relay", daemon=True)
        self._thread.start()
        self._sub = inp.declare_subscriber(key_expr, zenoh.handlers.Callback(self._on_sample, indirect=False))
        log.info("relaying %s with %s", key_expr, profile.describe())

    def set_profile(self, profile: DelayProfile) -> None:
        """Change the injected delay for samples arriving from now on."""
        with self._cv:
            self._profile = profile
        log.info("relay profile now %s", profile.describe())

    def _map_key(self, key: str) -> str:
        if self._from is None:
            return key
        if key.startswith(self._from):
            return self._to + key[len(self._from):]
        return key

    def _on_sample(self, sample: zenoh.Sample) -> None:
        now = time.monotonic()
        with self._cv:
            seq = self._count
            self._count += 1
            self.stats.received += 1
            prof = self._profile
            if bool(prof.lost(seq)):
                self.stats.lost += 1
                return
            h = float(prof.delays_s(now - self._t0, seq))
            item = (
                now + h,
                seq,
                self._map_key(str(sample.key_expr)),
                sample.payload.to_bytes(),
                sample.encoding,
                None if sample.attachment is None else sample.attachment.to_bytes(),
            )
            heapq.heappush(self._heap, item)
            if bool(prof.duplicated(seq)):
                self.stats.duplicated += 1
                heapq.heappush(self._heap, item)
            self._cv.notify()

    def _serve(self) -> None:
        while True:
            with self._cv:
                while not self._stop and (not self._heap or self._heap[0][0] > time.monotonic()):
                    timeout = None if not self._heap else self._heap[0][0] - time.monotonic()
                    self._cv.wait(timeout)
                if self._stop:
                    return
                due, _, key, payload, encoding, attachment = heapq.heappop(self._heap)
            try:
                self.out.put(key, payload, encoding=encoding, attachment=attachment,
                             congestion_control=zenoh.CongestionControl.BLOCK)
            except Exception as e:  # session closing under us
                log.warning("relay put on %s failed: %s", key, e)
                continue
            late = time.monotonic() - due
            with self._cv:
                self.stats.forwarded += 1
                self.stats.late_max_s = max(self.stats.late_max_s, late)

    def close(self) -> None:
        """Stop forwarding (pending samples are dropped) and undeclare the subscriber."""
        try:
            self._sub.undeclare()
        except Exception:  # pragma: no cover - session already closed
            pass
        with self._cv:
            self._stop = True
            self._cv.notify()
        self._thread.join(timeout=1.0)
