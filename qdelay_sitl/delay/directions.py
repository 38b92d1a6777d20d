"""The two directions of the delayed link: the command path (eq (2)) and the state path (pure).

Eq (2) delays the control input only: u(t - h(t)). A real link delays both directions: the state the
controller reads was published h_s ago, and the command it sends now takes effect h_c later; the loop
delay the outer-loop predictor must cover is the sum, state age + command delay
(``delay/round_trip.py``). A scenario says which share of its injected delay rides the state path
(``delay_state_share``, ``config/scenarios.py``): 0 is eq (2) (all of h(t) on the command path, the
default), 1 puts all of it on the state path, 0.5 half on each.

Our choices (the paper has no state path): a share s of the profile's delay h(seq) rides the state path
and 1 - s the command path, each direction drawing its jitter and loss on its own sequence numbers (the
state path's are the command path's shifted by ``STATE_SEQ_OFFSET``, so the two are independent and
reruns identical); a direction that carries no delay (share 0 or 1) loses nothing either. The state
sample published at control step k is the state at t_k with the delay echo of that moment; at each
control step the controller reads the newest sample that has arrived (the delay-line rule of
``delay.schedule``: sample k arrives at t_k + h_s(k)) and holds it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qdelay_sitl.delay.profile import DelayProfile
from qdelay_sitl.delay.schedule import schedule

#: The state path's sequence numbers are the command path's plus this (a prime): its jitter and loss
#: draws are independent of the command path's.
STATE_SEQ_OFFSET = 10_000_019


@dataclass(frozen=True, eq=False)
class LinkDelays:
    """The delay [s] and loss of each sample sent at control step k, per direction (arrays (K,))."""

    h_cmd_s: np.ndarray
    lost_cmd: np.ndarray
    h_state_s: np.ndarray
    lost_state: np.ndarray

    @property
    def state_delayed(self) -> bool:
        """True when some state sample is delayed or lost (else the controller reads the current state)."""
        return bool(np.any(self.h_state_s > 0.0) or np.any(self.lost_state))


def link_delays(prof: DelayProfile, t_send_s: np.ndarray, seq: np.ndarray, state_share: float) -> LinkDelays:
    """Both directions' delays of the samples ``seq`` sent at ``t_send_s`` [s]: ``state_share`` of the
    profile's delay on the state path, the rest on the command path (module docstring). Share 0 gives the
    profile's own command delays and loss, bit for bit, and an undelayed, lossless state path."""
    if not 0.0 <= state_share <= 1.0:
        raise ValueError(f"state_share must be in [0, 1], got {state_share!r}")
    seq = np.asarray(seq, np.int64)
    none = np.zeros(seq.shape, bool)
    if state_share == 0.0:
        return LinkDelays(prof.delays_s(t_send_s, seq), prof.lost(seq), np.zeros(seq.shape), none)
    s_seq = seq + STATE_SEQ_OFFSET
    h_state = state_share * prof.delays_s(t_send_s, s_seq)
    if state_share == 1.0:
        return LinkDelays(np.zeros(seq.shape), none, h_state, prof.lost(s_seq))
    h_cmd = (1.0 - state_share) * prof.delays_s(t_send_s, seq)
    return LinkDelays(h_cmd, prof.lost(seq), h_state, prof.lost(s_seq))


def state_seen(t_ctrl_s: np.ndarray, h_state_s: np.ndarray, lost_state: np.ndarray) -> np.ndarray:
    """Index of the state sample the controller reads at each control step (-1: none has arrived yet):
    the newest sample k, published at t_ctrl_s[k], whose arrival t_ctrl_s[k] + h_state_s[k] is by then."""
    t = np.asarray(t_ctrl_s, np.float64)
    return schedule(t, h_state_s, lost_state, t)


class DirectionProfile:
    """One direction of ``link_delays`` as a profile a process's ``DelayLine`` reads sample by sample (the
    SITL plant's command line and state line): ``share`` of ``profile``'s delay, its jitter, loss and
    duplication drawn at ``seq + seq_offset``. Answers what ``link_delays`` answers for that direction, bit
    for bit (the same expressions), so lockstep processes fly the in-process run's state path."""

    def __init__(self, profile: DelayProfile, share: float, seq_offset: int = 0) -> None:
        self.profile = profile
        self.share = float(share)
        self.seq_offset = int(seq_offset)

    def delays_s(self, t_send_s, seq) -> np.ndarray:
        return self.share * self.profile.delays_s(t_send_s, np.asarray(seq, np.int64) + self.seq_offset)

    def lost(self, seq) -> np.ndarray:
        return self.profile.lost(np.asarray(seq, np.int64) + self.seq_offset)

    def duplicated(self, seq) -> np.ndarray:
        return self.profile.duplicated(np.asarray(seq, np.int64) + self.seq_offset)

    @property
    def max_delay_s(self) -> float:
        return self.share * float(self.profile.max_delay_s)

    def describe(self) -> str:
        return f"{self.share:g} x ({self.profile.describe()})"

    def __getattr__(self, name: str):
        return getattr(self.profile, name)


def direction_profiles(prof: DelayProfile | None, state_share: float):
    """(command path, state path) profiles of ``prof`` split as ``link_delays`` splits it (None: that
    direction carries no delay and loses nothing). Share 0 gives ``(prof, None)``: eq (2) as it was."""
    if not 0.0 <= state_share <= 1.0:
        raise ValueError(f"state_share must be in [0, 1], got {state_share!r}")
    if prof is None or state_share == 0.0:
        return prof, None
    state = DirectionProfile(prof, state_share, STATE_SEQ_OFFSET)
    return (None if state_share == 1.0 else DirectionProfile(prof, 1.0 - state_share)), state
