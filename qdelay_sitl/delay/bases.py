"""Deterministic base delay functions h(t) [s] of the send time t [s].

Times are float seconds since the run's epoch (t = 0 at the start), in sim time or wall time alike: a wall
time caller subtracts its start time first.

# paper_variable, our reconstruction of the paper's Figure 4 (Section 4.2; the paper gives no formula,
# only "varies from 0 s to 0.8 s with a mean of 0.4 s"):
#     h(t) = 0.4 s * (1 - cos(2*pi*t / T)),   T = 20 s by default (configurable as period_s)
# - range exactly [0, 0.8] s: h(0) = 0 (the link starts idle), h(T/2) = 0.8 s;
# - time-mean exactly 0.4 s over any integer number of periods (a 60 s run = 3 periods);
# - smooth, |dh/dt| <= 0.4 * 2*pi / T = 0.126 s/s at T = 20 s, so the base profile alone never makes
#   samples overtake each other (that needs dh/dt < -1); jitter on top may.
# What we chose (the paper leaves it open): the waveform (one raised cosine) and the period.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from qdelay_sitl.limits import MAX_DELAY_S
from qdelay_sitl.strict import ConfigError, read_text

PAPER_MEAN_S = 0.4  # Figure 4: mean 0.4 s
PAPER_MAX_S = 0.8  # Figure 4: 0 s .. 0.8 s
PAPER_DEFAULT_PERIOD_S = 20.0


def _times(t_s: np.ndarray | float) -> np.ndarray:
    t = np.asarray(t_s, dtype=np.float64)
    if not np.all(np.isfinite(t)):
        raise ValueError("send times must be finite")
    return t


@dataclass(frozen=True)
class ConstantDelay:
    """h(t) = delay_s for all t [s]."""

    delay_s: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.delay_s) and self.delay_s >= 0.0):
            raise ValueError(f"delay_s must be finite and >= 0, got {self.delay_s}")

    def h_s(self, t_s: np.ndarray | float) -> np.ndarray:
        return np.full(_times(t_s).shape, float(self.delay_s))

    @property
    def max_delay_s(self) -> float:
        return float(self.delay_s)


@dataclass(frozen=True)
class PaperVariableDelay:
    """Reconstruction of the paper's Figure 4 time-varying delay (Section 4.2).

    h(t) = 0.4 * (1 - cos(2 pi t / period_s))  [s]

    Range exactly [0, 0.8] s, h(0) = 0, time-mean exactly 0.4 s over an integer number of periods,
    |dh/dt| <= 0.8 pi / period_s (0.126 s/s at the default 20 s). The paper shows the curve only as a figure
    with those range and mean; the waveform and period are our choice.
    """

    period_s: float = PAPER_DEFAULT_PERIOD_S

    def __post_init__(self) -> None:
        if not (math.isfinite(self.period_s) and self.period_s > 0.0):
            raise ValueError(f"period_s must be finite and > 0, got {self.period_s}")

    def h_s(self, t_s: np.ndarray | float) -> np.ndarray:
        t = _times(t_s)
        return PAPER_MEAN_S * (1.0 - np.cos(2.0 * np.pi * t / self.period_s))

    @property
    def max_delay_s(self) -> float:
        return PAPER_MAX_S

    @property
    def max_rate(self) -> float:
        """Bound on |dh/dt| [s/s]."""
        return PAPER_MEAN_S * 2.0 * math.pi / self.period_s


@dataclass(frozen=True, eq=False)
class TraceDelay:
    """Delay read from a CSV trace: linear interpolation between knots, held constant before the first and
    after the last knot. Knot times strictly increasing, delays finite and >= 0.
    """

    t_knots_s: np.ndarray
    h_knots_s: np.ndarray
    source: str = field(default="<trace>")

    def __post_init__(self) -> None:
        t = np.asarray(self.t_knots_s, dtype=np.float64)
        h = np.asarray(self.h_knots_s, dtype=np.float64)
        if t.ndim != 1 or t.shape != h.shape or t.size == 0:
            raise ValueError("trace needs equal-length 1-D arrays with at least one knot")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(h))):
            raise ValueError("trace knots must be finite")
        if np.any(h < 0.0):
            raise ValueError("trace delays must be >= 0")
        if np.any(np.diff(t) <= 0.0):
            raise ValueError("trace times must be strictly increasing")
        t.setflags(write=False)
        h.setflags(write=False)
        object.__setattr__(self, "t_knots_s", t)
        object.__setattr__(self, "h_knots_s", h)

    def h_s(self, t_s: np.ndarray | float) -> np.ndarray:
        return np.interp(_times(t_s), self.t_knots_s, self.h_knots_s)

    @property
    def max_delay_s(self) -> float:
        return float(self.h_knots_s.max())

    @classmethod
    def from_csv(cls, path: Path | str) -> TraceDelay:
        """Read a trace: header line ``t,h``, then one ``t,h`` row per line [s]. Blank lines and lines
        starting with ``#`` are skipped. Raises ``ConfigError(file=path, key="line N", ...)`` on the first
        bad line.
        """
        return read_trace_csv(path)


def read_trace_csv(path: Path | str) -> TraceDelay:
    """Parse a ``t,h`` CSV trace (see ``TraceDelay.from_csv``)."""
    name = str(path)
    text = read_text(path, "trace", "file")
    ts: list[float] = []
    hs: list[float] = []
    header_seen = False
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        fields = [f.strip() for f in line.split(",")]
        if not header_seen:
            if fields != ["t", "h"]:
                raise ConfigError(name, f"line {lineno}", f"expected header 't,h', got {raw!r}")
            header_seen = True
            continue
        if len(fields) != 2:
            raise ConfigError(name, f"line {lineno}", f"expected 2 fields 't,h', got {len(fields)}: {raw!r}")
        try:
            t, h = float(fields[0]), float(fields[1])
        except ValueError:
            raise ConfigError(name, f"line {lineno}", f"not a number: {raw!r}") from None
        if not (math.isfinite(t) and math.isfinite(h)):
            raise ConfigError(name, f"line {lineno}", f"t and h must be finite, got {raw!r}")
        if h < 0.0:
            raise ConfigError(name, f"line {lineno}", f"delay h must be >= 0 s, got {h}")
        if h > MAX_DELAY_S:
            raise ConfigError(name, f"line {lineno}", f"delay h must be <= {MAX_DELAY_S:g} s, got {h}")
        if ts and t <= ts[-1]:
            raise ConfigError(name, f"line {lineno}", f"t must increase strictly, got {t} after {ts[-1]}")
        ts.append(t)
        hs.append(h)
    if not header_seen:
        raise ConfigError(name, "line 1", "empty trace: expected header 't,h' and at least one row")
    if not ts:
        raise ConfigError(name, "file", "trace has a header but no data rows")
    return TraceDelay(np.array(ts), np.array(hs), source=name)


BaseDelay = ConstantDelay | PaperVariableDelay | TraceDelay
