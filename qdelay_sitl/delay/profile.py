"""``DelayProfile``: a base delay h(t) composed with optional jitter, packet loss and duplication."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from qdelay_sitl.delay import _counter as C
from qdelay_sitl.delay.bases import (
    PAPER_DEFAULT_PERIOD_S,
    BaseDelay,
    ConstantDelay,
    PaperVariableDelay,
    TraceDelay,
)
from qdelay_sitl.delay.noise import DuplicationModel, GaussianJitter, Jitter, LossModel, UniformJitter


@dataclass(frozen=True, eq=False)
class DelayProfile:
    """Injected delay and loss of the control-input link, eq (2): the input applied at t is u(t - h).

    The delay is attached to each sample when it is sent: a sample with sequence number ``seq`` sent at
    ``t_send_s`` gets ``h = max(0, base.h_s(t_send_s) + jitter(seq))`` [s]. Deterministic given the
    configuration: jitter, loss and duplication depend only on (seed, seq).

    Attributes:
        base: deterministic h(t): ``ConstantDelay``, ``PaperVariableDelay`` or ``TraceDelay``.
        jitter: optional ``UniformJitter`` / ``GaussianJitter`` added per sample.
        loss: optional ``LossModel``.
        duplication: optional ``DuplicationModel``.
    """

    base: BaseDelay
    jitter: Jitter | None = None
    loss: LossModel | None = None
    duplication: DuplicationModel | None = None

    # -- convenience constructors -------------------------------------------------------------------
    @classmethod
    def constant(cls, delay_s: float, **extras: object) -> DelayProfile:
        return cls(ConstantDelay(float(delay_s)), **extras)

    @classmethod
    def paper_variable(cls, period_s: float = PAPER_DEFAULT_PERIOD_S, **extras: object) -> DelayProfile:
        return cls(PaperVariableDelay(float(period_s)), **extras)

    @classmethod
    def trace(cls, path: Path | str, **extras: object) -> DelayProfile:
        return cls(TraceDelay.from_csv(path), **extras)

    # -- the profile ------------------------------------------------------------------------------------
    def delays_s(self, t_send_s: np.ndarray | float, seq: np.ndarray | int) -> np.ndarray:
        """Injected delay h [s] of each sample sent at ``t_send_s`` [s] with sequence number ``seq``.

        Arguments broadcast against each other; the result has the broadcast shape, float64, >= 0.
        """
        t = np.asarray(t_send_s, dtype=np.float64)
        s = C.as_seq(seq)
        t, s = np.broadcast_arrays(t, s)
        h = self.base.h_s(t)
        if self.jitter is not None:
            h = np.maximum(h + self.jitter.offsets_s(s), 0.0)
        return h

    def lost(self, seq: np.ndarray | int) -> np.ndarray:
        """True where sample ``seq`` is lost (never arrives)."""
        if self.loss is None:
            return np.zeros(C.as_seq(seq).shape, dtype=bool)
        return self.loss.lost(seq)

    def duplicated(self, seq: np.ndarray | int) -> np.ndarray:
        """True where sample ``seq`` is delivered twice (see ``DuplicationModel``)."""
        if self.duplication is None:
            return np.zeros(C.as_seq(seq).shape, dtype=bool)
        return self.duplication.duplicated(seq)

    @property
    def max_delay_s(self) -> float:
        """Upper bound of ``delays_s`` over all t and seq [s] (size buffers from it)."""
        extra = 0.0 if self.jitter is None else self.jitter.max_offset_s
        return max(0.0, self.base.max_delay_s + extra)

    def to_csv(self, path: Path | str, t_s: np.ndarray) -> None:
        """Write ``t,h`` rows (header ``t,h``) for samples seq = 0..len(t_s)-1 sent at ``t_s`` [s].

        The file is a valid trace (readable back with ``TraceDelay.from_csv``) when ``t_s`` is strictly
        increasing. Lost samples are written with the delay they would have had.
        """
        t = np.asarray(t_s, dtype=np.float64).ravel()
        h = self.delays_s(t, np.arange(t.size, dtype=np.int64))
        rows = "".join(f"{ti:.17g},{hi:.17g}\n" for ti, hi in zip(t.tolist(), h.tolist(), strict=True))
        Path(path).write_text("t,h\n" + rows, encoding="utf-8")

    def describe(self) -> str:
        """One-line human description (for logs and report.md)."""
        parts = [repr(self.base) if not isinstance(self.base, TraceDelay) else f"trace({self.base.source})"]
        for extra in (self.jitter, self.loss, self.duplication):
            if extra is not None:
                parts.append(repr(extra))
        return " + ".join(parts)


__all__ = ["DelayProfile", "UniformJitter", "GaussianJitter", "LossModel", "DuplicationModel"]
