"""A delay estimate that needs no cooperating plant: round trips over the delayed link, on one clock.

The outer-loop predictor needs the *loop* delay L(t): how old the state is when it reaches the controller
plus how long until the command sent now takes effect (``../shared/reference/control-notes.md``). That is a
round trip, whatever the split between the two directions, and a real link can measure it on the
gateway's own clock without the vehicle reporting which command is in force (PX4 and ArduPilot do not):
the gateway stamps a ping with its clock and sends it with a command; the vehicle answers it with the next
state sample (MAVLink's TIMESYNC / PING are answered this way); the answer's arrival minus the stamp is one
round-trip sample. Only its sender's clock is read, so clock offset and drift between the ends cancel.

The model (pure; the paper is silent on how h(t) would be measured, so these are our choices):
  - every ``ping_period_s`` the ping rides the command sent at that control step k: it crosses the
    command path with that command's delay h_c(k) and is lost when the command is;
  - the vehicle answers with the first state sample at or after the ping's arrival, which crosses the
    state path with that sample's delay h_s (and is lost when that sample is);
  - the estimate at time t is the median of the last ``window`` round trips that have returned by t
    (one late ping of a jittery link does not move it); before the first return there is none (NaN).
What it does when the delay varies faster than it can measure: the estimate at t describes pings sent
about one round trip (plus up to a ping period, plus the median's window) earlier, so it lags a varying
h(t) by roughly RTT + (window / 2 + 1/2) * ping_period_s; benchmarks/delay_estimate.py prints the error
against the true loop delay on the shipped profiles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qdelay_sitl.delay.schedule import ARRIVAL_TOL_S, schedule


@dataclass(frozen=True)
class RoundTripPings:
    """Where the round-trip samples of one run come from (all times [s] on the gateway's clock)."""

    ping_period_s: float = 0.1
    window: int = 3  # median of the last ``window`` returned round trips


def ping_returns(t_ctrl_s: np.ndarray, h_cmd_s: np.ndarray, lost_cmd: np.ndarray, h_state_s: np.ndarray,
                 lost_state: np.ndarray, ping_period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(return time [s], round trip [s]) of every ping that came back, in sending order.

    Args:
        t_ctrl_s: (K,) control-step times [s]; command k and state sample k are sent at t_ctrl_s[k].
        h_cmd_s, lost_cmd: (K,) command-path delay [s] and loss of command k.
        h_state_s, lost_state: (K,) state-path delay [s] and loss of state sample k.
        ping_period_s: one ping every this many seconds, on the command sent at that step.
    """
    t = np.asarray(t_ctrl_s, np.float64)
    dt = float(t[1] - t[0]) if t.size > 1 else 1.0
    every = max(1, int(round(ping_period_s / dt)))
    k_ping = np.arange(0, t.size, every)
    arrive = t[k_ping] + h_cmd_s[k_ping]
    # the answer rides the first state sample sent at or after the ping's arrival
    k_answer = np.searchsorted(t, arrive - ARRIVAL_TOL_S, side="left")
    ok = ~lost_cmd[k_ping] & (k_answer < t.size)
    k_answer = np.minimum(k_answer, t.size - 1)
    ok &= ~lost_state[k_answer]
    back = t[k_answer] + h_state_s[k_answer]
    return back[ok], (back - t[k_ping])[ok]


def estimate_at(t_s: np.ndarray, t_return_s: np.ndarray, rtt_s: np.ndarray, window: int) -> np.ndarray:
    """The estimate [s] at each time ``t_s``: the median of the last ``window`` round trips returned by
    then (returns in arrival order); NaN before the first."""
    order = np.argsort(t_return_s, kind="stable")
    back, rtt = t_return_s[order], rtt_s[order]
    n = np.searchsorted(back, np.asarray(t_s, np.float64) + ARRIVAL_TOL_S, side="right")
    out = np.full(np.shape(t_s), np.nan)
    if rtt.size == 0:
        return out
    w = max(1, int(window))
    # medians of every trailing window, computed once per return (a few per second)
    med = np.array([np.median(rtt[max(0, j + 1 - w):j + 1]) for j in range(rtt.size)])
    has = n > 0
    out[has] = med[n[has] - 1]
    return out


def true_loop_delay_s(t_ctrl_s: np.ndarray, h_cmd_s: np.ndarray, h_state_s: np.ndarray,
                      lost_state: np.ndarray) -> np.ndarray:
    """The loop delay L [s] at each control step: the age of the newest state sample the controller has
    (state path) plus the delay of the command it sends now (command path); NaN before any state arrived."""
    t = np.asarray(t_ctrl_s, np.float64)
    newest = schedule(t, h_state_s, lost_state, t)
    age = np.where(newest >= 0, t - t[np.maximum(newest, 0)], np.nan)
    return age + h_cmd_s


def told_round_trip_s(t_ctrl_s: np.ndarray, h_cmd_s: np.ndarray, lost_cmd: np.ndarray, pings: RoundTripPings,
                      h_state_s: np.ndarray | None = None, lost_state: np.ndarray | None = None) -> np.ndarray:
    """The round-trip estimate [s] a controller is told at each control step (NaN: none yet). Without a
    state path (eq (2): the input delayed only, ``delay/directions.py`` share 0) the answer returns
    undelayed; the runner passes its state path's delays and loss (``sim/links.py``)."""
    zero = np.zeros_like(np.asarray(h_cmd_s, np.float64))
    h_s = zero if h_state_s is None else h_state_s
    l_s = np.zeros(zero.shape, bool) if lost_state is None else lost_state
    back, rtt = ping_returns(t_ctrl_s, h_cmd_s, lost_cmd, h_s, l_s, pings.ping_period_s)
    return estimate_at(t_ctrl_s, back, rtt, pings.window)
