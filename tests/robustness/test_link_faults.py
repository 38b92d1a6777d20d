"""Link faults injected through the delay machinery (the scenario's ``[delay]`` table, applied by the plant's
delay line) with real plant and gateway processes over Zenoh, lockstep and realtime.

Every flight: the vehicle stays bounded, or the plant stops / enters its failsafe and records it; no NaN/Inf
in any command or state on the wire (a passive third peer parses every sample's bytes) nor in the flight
log; the lost / duplicated / out-of-order counts of the plant's link statistics agree with the configured
profile -- exactly in lockstep (the profile's draws are a pure function of (seed, seq), and reordering
follows from the due times alone), within a binomial bound in realtime.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

import numpy as np
import pytest
from _proc_helpers import Procs

from qdelay_sitl.delay import ARRIVAL_TOL_S, profile_from_config

from ._rob import Monitor, binomial_ok, flight_config, flight_outcome, load_flight_log, write_scenario

pytestmark = pytest.mark.timeout(30)

# A 2 s delay spike: rise over 0.3 s, hold, then a queue flush that falls faster than time (dh/dt < -1):
# samples sent on the plateau are overtaken by later ones and must be discarded as out_of_order.
SPIKE_FLUSH = "t,h\n0.0,0.02\n2.0,0.02\n2.3,2.0\n2.8,2.0\n2.9,0.02\n60.0,0.02\n"
# The same peak, drained slowly (dh/dt = -0.99): nothing overtakes, so 2 s old commands are applied.
SPIKE_DRAIN = "t,h\n0.0,0.02\n2.0,0.02\n2.3,2.0\n2.5,2.0\n4.48,0.02\n60.0,0.02\n"


@dataclass
class Case:
    name: str
    delay: dict
    mode: str = "lockstep"
    controller: str = "lowgain"  # survives lossy motor-command links; robust.toml does not (burst_loss)
    duration_s: float = 8.0
    trace: str | None = None
    may_leave_bound: bool = False  # the flight may stop at the divergence bound (it must say so)
    expect: set = field(default_factory=set)  # counters that must be > 0


CONST = {"kind": "constant", "delay_s": 0.02}
CASES = [
    Case("loss10_dup20", {**CONST, "loss": {"probability": 0.1, "seed": 11},
                          "duplication": {"probability": 0.2, "seed": 12}}, expect={"lost", "duplicated"}),
    Case("loss50", {**CONST, "loss": {"probability": 0.5, "seed": 13}}, expect={"lost"}),
    Case("burst_loss", {**CONST, "loss": {"probability": 0.02, "seed": 14,
                                          "burst": {"probability": 0.01, "mean_length": 20.0}}},
         expect={"lost"}),
    Case("jitter_reorder", {"kind": "uniform_jitter", "base": {"kind": "constant", "delay_s": 0.03},
                            "width_s": 0.05, "seed": 15}, expect={"out_of_order"}),
    Case("spike2s_flush", {"kind": "trace", "path": "trace.csv"}, trace=SPIKE_FLUSH, expect={"out_of_order"}),
    Case("spike2s_drain_paper", {"kind": "trace", "path": "trace.csv"}, trace=SPIKE_DRAIN, controller="paper",
         may_leave_bound=True),
    Case("rt_loss20_dup10_jitter", {"kind": "uniform_jitter", "base": {"kind": "constant", "delay_s": 0.02},
                                    "width_s": 0.02, "seed": 16, "loss": {"probability": 0.2, "seed": 17},
                                    "duplication": {"probability": 0.1, "seed": 18}},
         mode="realtime", duration_s=5.0, expect={"lost", "duplicated", "out_of_order"}),
    Case("rt_spike2s_flush", {"kind": "trace", "path": "trace.csv"}, mode="realtime", duration_s=5.0,
         trace=SPIKE_FLUSH, expect={"out_of_order"}),
    Case("rt_burst_loss_long", {**CONST, "loss": {"probability": 0.0, "seed": 19,
                                                  "burst": {"probability": 0.004, "mean_length": 100.0}}},
         mode="realtime", duration_s=5.0, expect={"lost"}),
]


def _expected_lockstep(profile, n: int, dtc: float) -> dict:
    """What the plant's delay line must count for commands 0..n-1 sent (and arriving) at k dtc plus the
    injected delay, popped at each step: lost from the profile's draws, duplicates among the kept ones,
    and out_of_order from the due times alone (a kept sample is overtaken iff a later kept one is due
    strictly earlier; only samples due by the last step are resolved)."""
    seq = np.arange(n)
    lost = profile.lost(seq)
    dup = profile.duplicated(seq) & ~lost
    due = seq * dtc + profile.delays_s(seq * dtc, seq)
    kept = np.flatnonzero(~lost)
    d = due[kept]
    later_min = np.minimum.accumulate(d[::-1])[::-1]
    later_min = np.concatenate([later_min[1:], [math.inf]])
    ooo = (d > later_min) & (d <= (n - 1) * dtc + ARRIVAL_TOL_S)
    return {"lost": int(lost.sum()), "duplicated": int(dup.sum()), "out_of_order": int(ooo.sum())}


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_given_link_fault_profile_when_flown_then_bounded_or_failsafe_no_nan_and_counts_match(
        tmp_path, case, record):
    if case.trace is not None:
        (tmp_path / "trace.csv").write_text(case.trace)
    scen = write_scenario(tmp_path, case.delay, duration_s=case.duration_s, controller=case.controller)
    vehicle = f"rob_{case.name}"
    cfg = flight_config(tmp_path, vehicle, scen, case.mode, plant={"link_rate_hz": 20.0})
    with Procs(tmp_path) as procs, Monitor(cfg, vehicle) as mon:
        gw = procs.gateway(cfg)
        plant = procs.plant(cfg)
        code = plant.wait_exit(25)
        gw.stop()
    assert code == 0, plant.text
    assert "Traceback" not in plant.text + gw.text
    log = load_flight_log(tmp_path / "plant.npz")
    out = flight_outcome(log, scen)
    link = log.link
    c = mon.c
    print(f"{case.name}: {out}; link {link}; wire: {c.commands} commands ({c.commands_nonfinite} non-finite), "
          f"{c.states} states ({c.states_nonfinite} non-finite)")

    # no NaN/Inf anywhere: on the wire, in the log
    assert c.commands > 0 and c.states > 0
    assert c.commands_nonfinite == 0 and c.states_nonfinite == 0
    assert out["log_nonfinite"] == 0
    assert link["decode_errors"] == 0

    # bounded, or in failsafe (the rule: "stays bounded or enters its failsafe"; a realtime run on a
    # starved machine can trip the command watchdog, and with failsafe = "cut" the vehicle then falls out of
    # the bound), or the plant recorded why not
    if out["stopped_at_step"] >= 0:
        assert case.may_leave_bound or out["failsafe_events"] > 0, f"left the divergence bound: {out}"
        if out["failsafe_events"] > 0:
            assert "FAILSAFE" in plant.text
        assert re.search(rf"flight \w+: {out['stopped_at_step'] + 1}/{out['k_steps']} steps", plant.text)
    elif out["failsafe_events"]:
        assert "FAILSAFE" in plant.text
    else:
        assert out["bounded"] and out["complete"] and out["steps"] == out["k_steps"], out

    # the link counters against the configured profile
    profile = profile_from_config(case.delay, tmp_path, source=scen)
    n = link["received"]
    figures = {"received": n, "lost": link["lost"], "duplicated": link["duplicated"],
               "out_of_order": link["out_of_order"], "late": link["late"], "applied": link["applied"]}
    for k in case.expect:
        assert figures[k] > 0, f"{k} never happened: {figures}"
    if case.mode == "lockstep":
        dtc = 0.004
        assert n == out["steps"], (n, out)  # one command per step, none skipped on the transport
        exp = _expected_lockstep(profile, n, dtc)
        assert link["lost"] == exp["lost"], (figures, exp)
        assert link["out_of_order"] == exp["out_of_order"], (figures, exp)
        # on top of the injected copies, the plant counts a duplicate for every command answering a
        # state it re-sent (resend_s = 50 ms without an answer: while routes form at start, or whenever a
        # loaded machine keeps the gateway from answering in time); at most one per re-send, which the
        # plant counts
        resent = log.meta["states_resent"]
        figures["states_resent"] = resent
        assert exp["duplicated"] <= link["duplicated"] <= exp["duplicated"] + resent, (figures, exp)
    else:
        exp = {}
        lp = case.delay.get("loss", {})
        p = lp.get("probability", 0.0)
        if "burst" not in lp:
            ok, bound = binomial_ok(link["lost"], n, p)
            assert ok, f"lost {link['lost']} of {n}, expected {n * p:.0f} +- {bound:.0f}"
        dp = case.delay.get("duplication", {}).get("probability", 0.0)
        if dp:
            kept = n - link["lost"]
            ok, bound = binomial_ok(link["duplicated"], kept, dp)
            assert ok, f"duplicated {link['duplicated']} of {kept}, expected {kept * dp:.0f} +- {bound:.0f}"
        # the same draws as the profile's when no command went missing on the transport
        seq = np.arange(n)
        exp["lost"] = int(profile.lost(seq).sum())
        assert link["lost"] == exp["lost"], (figures, exp)
    record("link_fault", case=case.name, mode=case.mode, controller=case.controller, delay=case.delay,
           outcome=out, link=figures, expected=exp, transport_lost=link["lost"] - exp["lost"],
           wire_commands=c.commands, wire_states=c.states,
           nonfinite=c.commands_nonfinite + c.states_nonfinite + out["log_nonfinite"],
           crashed=code != 0)


def _longest_loss_run(lost: np.ndarray) -> tuple[int, int]:
    """(start seq, length) of the longest run of consecutive lost commands."""
    best, run_start = (0, 0), -1
    for i, is_lost in enumerate(np.append(lost, False)):
        if is_lost and run_start < 0:
            run_start = i
        elif not is_lost and run_start >= 0:
            best = max(best, (run_start, i - run_start), key=lambda r: r[1])
            run_start = -1
    return best


WATCHDOG_S = 0.5  # above any scheduling stall a loaded 2-core machine shows, below the long burst


@pytest.mark.parametrize(
    "loss",
    [
        {"probability": 0.3, "seed": 7},  # many short losses: the longest run is a few commands
        {"probability": 0.0, "seed": 64, "burst": {"probability": 0.001, "mean_length": 150.0}},  # one long burst
    ],
    ids=["short_losses", "long_burst"],
)
def test_given_realtime_injected_loss_when_a_burst_outlasts_the_watchdog_then_failsafe_trips_else_not(
        tmp_path, loss):
    # given: a realtime flight whose commands the plant loses by the profile's draws
    delay = {**CONST, "loss": loss}
    scen = write_scenario(tmp_path, delay, duration_s=5.0)
    vehicle = f"rob_loss_watchdog_{loss['seed']}"
    cfg = flight_config(tmp_path, vehicle, scen, "realtime", plant={"watchdog_s": WATCHDOG_S})
    dtc = 0.004
    profile = profile_from_config(delay, tmp_path, source=scen)
    start, length = _longest_loss_run(profile.lost(np.arange(int(5.0 / dtc))))
    expect_trip = length * dtc > WATCHDOG_S + 0.05
    assert expect_trip or length * dtc < WATCHDOG_S / 4  # the two cases are far from the boundary
    # when: flown over real processes
    with Procs(tmp_path) as procs:
        gw = procs.gateway(cfg)
        plant = procs.plant(cfg)
        code = plant.wait_exit(25)
        gw.stop()
    assert code == 0 and "Traceback" not in plant.text + gw.text, plant.text
    # then: a lost command never arrived, so only a burst longer than the watchdog trips the failsafe
    gaps = [float(g) for g in re.findall(r"FAILSAFE: no command for ([0-9.]+) s", plant.text)]
    print(f"loss {loss}: longest run {length} commands ({length * dtc:.3f} s from t = {start * dtc:.2f} s); "
          f"failsafe gaps {gaps}")
    if expect_trip:
        # tripped once, during the burst (how far past the watchdog depends on the loop's scheduling: up to
        # 0.17 s late was seen on a loaded machine)
        assert len(gaps) == 1 and WATCHDOG_S < gaps[0] <= length * dtc + 0.05, gaps
        assert "commands resumed" in plant.text  # and the link came back when the burst ended
    else:
        assert gaps == [], plant.text
