"""Ground truth and link statistics of a running SITL, watched from the test process: a third Zenoh peer
that connects to the plant's and the gateway's loopback endpoints and subscribes to the vehicle's
``state`` (the plant's true state, ENU / FLU) and ``link`` keys, and to both liveliness tokens. It only
listens, it never publishes, so the flight is the same with or without it.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from qdelay_sitl import wire
from qdelay_sitl.wire import keys
from qdelay_sitl.zenoh_session import close_quietly, open_session


@dataclass(frozen=True)
class Truth:
    """One true state of the plant at sim time ``t_s`` [s]."""

    t_s: float
    seq: int
    p_enu_m: np.ndarray
    v_enu_m_s: np.ndarray
    q_wxyz: np.ndarray  # body FLU -> world ENU
    w_flu_rad_s: np.ndarray

    @classmethod
    def from_state(cls, seq: int, t_s: float, x: np.ndarray) -> Truth:
        x = np.asarray(x, float)
        return cls(float(t_s), int(seq), x[0:3].copy(), x[3:6].copy(), x[6:10].copy(), x[10:13].copy())


class Observer:
    """Passive Zenoh peer on one vehicle's keys; use as a context manager (the session is closed on exit).

    Args:
        zenoh_config: peer JSON5 (its connect retries let the observer open before the processes listen).
        connect: the plant's and gateway's listen endpoints.
        vehicle_id: key chunk of ``qdelay/<vehicle_id>/...``.
        max_samples: states kept (oldest dropped beyond it; 250 Hz x 1 h fits the default).
        auth: ``qdelay_sitl.zenoh_security.ClientAuth`` for a secured router (an ``<name>.observer`` user).
    """

    def __init__(self, zenoh_config, connect: Sequence[str], vehicle_id: str, max_samples: int = 1_000_000,
                 auth=None) -> None:
        self.zenoh_config, self.connect, self.vehicle_id = zenoh_config, list(connect), vehicle_id
        self.auth = auth  # a ClientAuth: log in to a secured router as a read-only observer
        self.max_samples = max_samples
        self._vh = wire.vehicle_hash(vehicle_id)
        self._lock = threading.RLock()  # re-entered by predicates of wait()
        self._cv = threading.Condition(self._lock)
        self._t: list[float] = []
        self._seq: list[int] = []
        self._x: list[np.ndarray] = []
        self._latest: Truth | None = None
        self._link: wire.LinkStats | None = None
        self._link_t_s = math.nan
        self._alive = {"plant": False, "gateway": False}
        self.decode_errors = 0
        self.session = None

    # ---- Zenoh callbacks ---------------------------------------------------------------------------
    def _decode(self, sample, kind: wire.Kind) -> wire.Message | None:
        """``sample``'s message of ``kind`` from this vehicle, or None (counted in ``decode_errors``)."""
        try:
            return wire.decode(sample.payload, expect_kind=kind, expect_vehicle=self._vh)
        except wire.WireError:
            with self._lock:
                self.decode_errors += 1
            return None

    def _on_state(self, sample) -> None:
        if (m := self._decode(sample, wire.Kind.STATE)) is None:
            return
        with self._cv:
            self._t.append(m.t_s)
            self._seq.append(m.seq)
            self._x.append(m.values)
            if len(self._t) > self.max_samples:
                drop = len(self._t) - self.max_samples
                del self._t[:drop], self._seq[:drop], self._x[:drop]
            self._latest = None  # built lazily from the arrays
            self._cv.notify_all()

    def _on_link(self, sample) -> None:
        if (m := self._decode(sample, wire.Kind.LINK)) is None:
            return
        with self._cv:
            self._link, self._link_t_s = m.link, m.t_s
            self._cv.notify_all()

    def _on_alive(self, role: str):
        def cb(sample) -> None:
            import zenoh

            with self._cv:
                self._alive[role] = sample.kind == zenoh.SampleKind.PUT
                self._cv.notify_all()

        return cb

    # ---- lifecycle -----------------------------------------------------------------------------------
    def open(self) -> Observer:
        import zenoh

        self.session = open_session(self.zenoh_config, listen=[], connect=self.connect, auth=self.auth)
        s, v = self.session, self.vehicle_id
        s.declare_subscriber(keys.state(v), zenoh.handlers.Callback(self._on_state))
        s.declare_subscriber(keys.link(v), zenoh.handlers.Callback(self._on_link))
        for role in ("plant", "gateway"):
            s.liveliness().declare_subscriber(keys.alive(v, role), zenoh.handlers.Callback(self._on_alive(role)),
                                              history=True)
        return self

    def close(self) -> None:
        close_quietly(self.session)
        self.session = None

    def __enter__(self) -> Observer:
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- queries -------------------------------------------------------------------------------------
    def alive(self, role: str) -> bool:
        with self._lock:
            return self._alive[role]

    def wait(self, predicate, timeout_s: float) -> bool:
        """Wait (bounded) until ``predicate(self)`` holds; called with the lock held."""
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while not predicate(self):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cv.wait(min(left, 0.1))
            return True

    def latest(self) -> Truth | None:
        """The newest true state received, or None."""
        with self._lock:
            if not self._t:
                return None
            if self._latest is None:
                self._latest = Truth.from_state(self._seq[-1], self._t[-1], self._x[-1])
            return self._latest

    @property
    def count(self) -> int:
        with self._lock:
            return len(self._t)

    def history(self) -> tuple[np.ndarray, np.ndarray]:
        """All states received so far: ``(t_s (K,), x (K, 13))`` in sim-time order of arrival."""
        with self._lock:
            t = np.asarray(self._t, float)
            x = np.asarray(self._x, float).reshape(-1, 13)
        return t, x

    def link(self) -> tuple[wire.LinkStats | None, float]:
        """The newest link statistics and the sim time [s] they were published at."""
        with self._lock:
            return self._link, self._link_t_s
