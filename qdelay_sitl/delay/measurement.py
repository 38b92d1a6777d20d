"""Faults of the delay a measured-delay controller is told (a scenario's ``[delay_measurement]`` table).

The plant echoes with every state sample the age of the command in force (``control/predictor.py``); a
controller fed that echo is a *measured-delay* controller. A real link measures its delay with errors, so
a scenario can fault what the controller is told, never the delay itself::

    [delay_measurement]
    scale = 1.0          # told = scale * echo + ... (0.5: RTT/2 with all of the delay on the command path)
    bias_s = 0.0         # a constant error of the measurement [s]
    offset_s = 0.0       # a clock offset between the two ends [s] (adds to the echo like a bias)
    drift = 0.0          # clock drift [s/s]: the error grows by drift * t
    noise_s = 0.0        # gaussian noise, standard deviation [s], drawn every noise_hold_s and held
    noise_hold_s = 0.0   # 0: a new draw every control step
    seed = 0             # of the noise (a pure function of seed and step: reruns are identical)
    absent = false       # true: the controller is told nothing (no echo ever arrives)
    source = "echo"      # "round_trip": told the gateway's own round-trip estimate instead of the echo
    ping_period_s = 0.1  # round_trip: one ping every this many seconds (``delay/round_trip.py``)
    window = 3           # round_trip: the median of the last this many returned round trips

With ``source = "round_trip"`` the controller reads no echo: it is told the round-trip estimate of
``delay/round_trip.py`` (pings over the same delayed link, on the gateway's clock), and the error keys
(scale, bias, noise...) apply to that estimate as they would to the echo. In-process runs (``run``,
``reproduce``, ``margin``, ``sweep``) only: the gateway process refuses it with a config error until it
pings over Zenoh.

The told value is clipped at 0 (a measured age is never negative). Controllers told no delay (the
unknown-delay headline, the baselines) read none of it: their results do not change with this table.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qdelay_sitl.delay import _counter as C
from qdelay_sitl.strict import Section

KINDS = ("scale", "bias_s", "noise_s", "offset_s", "drift")
SOURCES = ("echo", "round_trip")


@dataclass(frozen=True)
class DelayMeasurement:
    """How the delay echo a controller is told differs from the true one (module docstring)."""

    scale: float = 1.0
    bias_s: float = 0.0
    offset_s: float = 0.0
    drift: float = 0.0
    noise_s: float = 0.0
    noise_hold_s: float = 0.0
    seed: int = 0
    absent: bool = False
    source: str = "echo"
    ping_period_s: float = 0.1
    window: int = 3

    @property
    def exact(self) -> bool:
        """True when the controller is told the echo as it is."""
        return self == DelayMeasurement()

    def additive_s(self, t_s: np.ndarray | float, control_dt_s: float) -> np.ndarray:
        """The additive error [s] at times ``t_s`` [s] from the run's start: bias + offset + drift t + noise.
        The noise is a pure function of (seed, t // hold) (counter-based, ``delay._counter``), so a process
        drawing one step at a time gets what the batched runner gets for the whole run."""
        t = np.asarray(t_s, dtype=float)
        add = np.full(t.shape, self.bias_s + self.offset_s) + self.drift * t
        if self.noise_s > 0.0:
            hold = self.noise_hold_s if self.noise_hold_s > 0.0 else control_dt_s
            j = np.floor(t / hold + 1e-9).astype(np.int64)
            ka, kb = C.stream_key(self.seed, C.STREAM_MEASUREMENT_A), C.stream_key(self.seed, C.STREAM_MEASUREMENT_B)
            add = add + self.noise_s * C.standard_normal(ka, kb, C.as_seq(np.maximum(j, 0)))
        return add

    def told_s(self, echo_s: float, additive_s: float) -> float:
        """What the controller is told for one echo [s] (negative echo: none yet; absent: always none)."""
        if self.absent or echo_s < 0.0:
            return -1.0
        return max(0.0, self.scale * echo_s + additive_s)


def delay_measurement_from_section(sec: Section) -> DelayMeasurement | None:
    """Parse a ``[delay_measurement]`` table (every key checked; an unknown key names file and key)."""
    if not sec.data:
        sec.done()
        return None
    m = DelayMeasurement(
        scale=sec.number("scale", 1.0, min=0.0),
        bias_s=sec.number("bias_s", 0.0),
        offset_s=sec.number("offset_s", 0.0),
        drift=sec.number("drift", 0.0, min=-0.1, max=0.1),
        noise_s=sec.number("noise_s", 0.0, min=0.0),
        noise_hold_s=sec.number("noise_hold_s", 0.0, min=0.0),
        seed=sec.integer("seed", 0, min=0),
        absent=sec.boolean("absent", False),
        source=sec.string("source", "echo", choices=SOURCES),
        ping_period_s=sec.number("ping_period_s", 0.1, min=1e-4, max=60.0),
        window=sec.integer("window", 3, min=1, max=1000),
    )
    sec.done()
    return m
