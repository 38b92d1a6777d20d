"""What the batched runner (``qdelay_sitl.sim.runner``) precomputes of each run's link, both directions:
which command is applied at each control step, which state sample the controller reads, and what it is
told of the delay (the echo's faults, or the round-trip estimate over the same two delayed paths).

A run with its delay on the command path only (``delay_state_share = 0``, eq (2), the default) reads the
current state: the runner's state arrays are then a stub it never reads (``StatePath.on`` 0), and the
run is what it was before the state path existed, bit for bit."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from qdelay_sitl.delay.directions import LinkDelays, state_seen
from qdelay_sitl.delay.round_trip import RoundTripPings, told_round_trip_s


@dataclass(frozen=True, eq=False)
class StatePath:
    """The state path of a batch of N runs over K control steps, as the kernel reads it.

    ``seen`` (N, K) index of the state sample the controller reads at step k (-1: none arrived yet), or
    (N, 1) when no run delays its state; ``on`` (N,) 1 where the run's state path is delayed (else the
    controller reads the current state and ``seen`` is not read); ``ring_len`` the published samples the
    kernel keeps (the longest state delay of the batch in steps, plus 3)."""

    seen: np.ndarray
    on: np.ndarray
    ring_len: int

    def arrays(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The kernel's in/out state of the path: (ring (N, ring_len, 14) published state + echo by step,
        held (N, 14) the sample the controller reads, info (N, 2) int64: ``on`` and the held index)."""
        info = np.zeros((n, 2), np.int64)
        info[:, 0] = self.on
        info[:, 1] = -1
        return np.zeros((n, self.ring_len, 14)), np.zeros((n, 14)), info


def state_path(t_ctrl_s: np.ndarray, links: list[LinkDelays], dtc: float) -> StatePath:
    """The batch's ``StatePath`` from each run's ``LinkDelays`` over the control steps ``t_ctrl_s`` [s]."""
    on = np.array([ln.state_delayed for ln in links], np.int64)
    if not on.any():
        return StatePath(np.zeros((len(links), 1), np.int64), on, 1)
    seen = np.array([state_seen(t_ctrl_s, ln.h_state_s, ln.lost_state) if o else np.arange(t_ctrl_s.size)
                     for ln, o in zip(links, on, strict=True)], np.int64)
    longest = max(float(np.max(ln.h_state_s)) for ln in links)
    return StatePath(seen, on, int(math.ceil(longest / dtc)) + 3)


def commands_unsent(links: list[LinkDelays], seen: StatePath) -> np.ndarray:
    """(N, K) True where command k is lost or never sent: a controller whose state path is delayed sends
    nothing until its first state sample has arrived (the plant holds its trim meanwhile)."""
    lost = np.array([ln.lost_cmd for ln in links], bool)
    for i, o in enumerate(seen.on):
        if o:
            lost[i] |= seen.seen[i] < 0
    return lost


def measurement_rows(meas: list, t_s: np.ndarray, dtc: float, links: list[LinkDelays]) -> np.ndarray:
    """(N, 2 + M) rows for the runner's ``_told``: M = 1 (a constant error) unless some run's error varies
    in time. A run told the round-trip estimate (``source = "round_trip"``) reads no echo: its row is scale
    0 and, per step, the faulted estimate itself (NaN before the first ping returned), its pings crossing
    the same command and state paths as the run's commands and states."""
    varying = any(m is not None and (m.noise_s > 0.0 or m.drift != 0.0 or m.source == "round_trip")
                  for m in meas)
    out = np.zeros((len(meas), 2 + (t_s.size if varying else 1)))
    k = t_s.size
    for i, m in enumerate(meas):
        if m is None:
            out[i, 1] = 1.0
            continue
        out[i, 0] = 1.0 if m.absent else 0.0
        out[i, 1] = m.scale
        out[i, 2:] = m.additive_s(t_s, dtc) if varying else m.bias_s + m.offset_s
        if m.source == "round_trip":
            ln = links[i]
            pings = RoundTripPings(m.ping_period_s, m.window)
            est = told_round_trip_s(t_s, ln.h_cmd_s[:k], np.asarray(ln.lost_cmd, bool)[:k], pings,
                                    ln.h_state_s[:k], np.asarray(ln.lost_state, bool)[:k])
            out[i, 1] = 0.0
            out[i, 2:] = m.scale * est + out[i, 2:]
    return out
