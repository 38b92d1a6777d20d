"""Soak test (not in CI; prints, asserts nothing): one ground-station session in real time for N minutes.

The ``sitl`` scenario (plant + gateway as real processes, Zenoh peers on loopback, PX4 identity) with an
injected outer-loop delay with jitter and 5 % command loss; a pymavlink ground station (the pytest kit's
``MavlinkPilot``) takes off and then alternates a 20 s hover (Hold) with a 40 s pattern (two laps of a
2 m circle in Offboard, with a height wave) until the time is up, then lands. Printed:

* per minute: RSS of the plant and the gateway, the 1-minute load average; command age p50/p99 and missed
  control deadlines seen by a passive Zenoh peer (age = state k seen -> command k seen, i.e. the gateway's
  turnaround plus the hops; a missed deadline = state k seen more than one control period after its due
  time, the due times anchored at the earliest state); the plant's link counters (received, lost);
* at the end: RSS at start / end and the growth rate of each process, the load average seen per minute,
  the plant's own age p50/p99 and state-interval p99, the MAVLink totals against the .tlog: records
  counted in the file = received + sent;
* a GROWS flag for anything that keeps growing (RSS, age p99, missed deadlines, the adaptive gain k_hat_p
  of eq (15) per minute): the slope of a
  line through the per-minute values after the first minute against a limit (RSS 0.5 MB/min), with the
  last third above the first.

Usage: ``.venv/bin/python benchmarks/soak.py [--minutes 30] [--delay-ms 20] [--jitter-ms 10] [--loss 0.05]
[--out DIR]`` (``--out``: keep the processes' logs, flight logs and .tlog there; default a temp dir).
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
import tempfile
import threading
import time
from array import array
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from qdelay_sitl import wire  # noqa: E402
from qdelay_sitl.config.paths import config_file  # noqa: E402
from qdelay_sitl.testing import Sitl, SitlOptions  # noqa: E402
from qdelay_sitl.wire import keys
from qdelay_sitl.zenoh_session import close_quietly, open_session  # noqa: E402

HOVER_S = 20.0
PATTERN_S = 40.0
HEIGHT_M = 2.5
RADIUS_M = 2.0
RSS_SLOPE_MB_MIN = 0.5  # 30 MB an hour: more than that is a leak or an unbounded in-memory log
AGE_SLOPE_MS_MIN = 0.5
MISSED_SLOPE_PCT_MIN = 0.5
K_HAT_SLOPE_PER_MIN = 0.01  # the adaptive gain k_hat_p: +0.3 in 30 min is already a drift, not noise
_TOTALS = re.compile(r"MAVLink stopped: (\d+) messages received, (\d+) sent, .*?tlog (\d+|no) records")


def rss_kb(pid: int) -> int:
    """Resident set size of ``pid`` [kB] (0 if it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


class WireTap:
    """A passive Zenoh peer timing one vehicle's states and commands as they pass (monotonic clock)."""

    def __init__(self, endpoints, vehicle_id: str, split: str) -> None:
        self.vid, self.split = vehicle_id, split
        self.lock = threading.Lock()
        self.state_seq, self.state_rx = array("q"), array("d")  # first sighting of each state seq
        self.age_rx, self.age_s = array("d"), array("d")  # command k seen: when, and its age [s]
        self._pending: dict[int, float] = {}
        self._last_seq = -1
        self.session = open_session(config_file("zenoh/peer-plant.json5"), listen=[], connect=list(endpoints))
        self.session.declare_subscriber(keys.state(vehicle_id), self._on_state)
        self.session.declare_subscriber(keys.command(vehicle_id, split), self._on_command)

    def _on_state(self, sample) -> None:
        now = time.monotonic()
        seq = wire.decode(sample.payload).seq
        with self.lock:
            if seq <= self._last_seq:  # a re-sent state (handshake): keep the first sighting
                return
            self._last_seq = seq
            self.state_seq.append(seq)
            self.state_rx.append(now)
            self._pending[seq] = now
            if len(self._pending) > 4096:
                for s in sorted(self._pending)[:2048]:
                    del self._pending[s]

    def _on_command(self, sample) -> None:
        now = time.monotonic()
        seq = wire.decode(sample.payload).seq
        with self.lock:
            t0 = self._pending.pop(seq, None)
            if t0 is not None:
                self.age_rx.append(now)
                self.age_s.append(now - t0)

    def close(self) -> None:
        close_quietly(self.session)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        with self.lock:
            return (np.frombuffer(self.state_seq, np.int64).copy(), np.frombuffer(self.state_rx).copy(),
                    np.frombuffer(self.age_rx).copy(), np.frombuffer(self.age_s).copy())


def lateness_s(seq: np.ndarray, rx: np.ndarray, dtc: float) -> np.ndarray:
    """How late each state was seen against its due time ``seq * dtc`` on the plant's wall clock, anchored
    at the earliest state [s]; NaN for seq 0 (re-sent during the start handshake, it has no due time)."""
    out = np.full(seq.shape, math.nan)
    keep = seq > 0
    if keep.any():
        off = rx[keep] - seq[keep] * dtc
        out[keep] = off - off.min()
    return out


def count_tlog(path: Path) -> int:
    """MAVLink frames in a .tlog (8-byte big-endian timestamp + one frame each; v1 and v2, signed or not)."""
    b = path.read_bytes()
    i = n = 0
    while i + 10 <= len(b):
        magic, ln = b[i + 8], b[i + 9]
        if magic == 0xFD:
            size = 10 + ln + 2 + (13 if b[i + 10] & 1 else 0)
        elif magic == 0xFE:
            size = 6 + ln + 2
        else:
            raise ValueError(f"{path}: no MAVLink frame at byte {i + 8} (0x{magic:02x})")
        i += 8 + size
        n += 1
    return n


def adaptive_gain_report(gateway_log: Path) -> str:
    """The position loop's adaptive gain k_hat_p of eq (15) per minute (from the gateway's log) and its
    GROWS flag: a gain that keeps rising ends a long session (a 30 min soak of 2026-12-16 drifted 0.5 ->
    1.2 in 15 min, then ran away past the ~2.5 where this delay destabilises the loop)."""
    try:
        d = np.load(gateway_log)
        t, k = np.asarray(d["t_s"], float), np.asarray(d["k_hat_p"], float)
    except (OSError, KeyError, ValueError) as e:
        return f"adaptive gain k_hat_p: no gateway log ({e})"
    if t.size == 0:
        return "adaptive gain k_hat_p: empty gateway log"
    minute = (t // 60.0).astype(int)
    per_min = [float(np.mean(k[minute == m])) for m in range(int(minute.max()) + 1) if np.any(minute == m)]
    # a line fit over the run cannot tell a gain held at a projection bound (k_hat_max) from one still rising
    late = k[t >= t[0] + (t[-1] - t[0]) * 2.0 / 3.0]
    held = float(np.mean(late >= k.max() - 1e-9)) if late.size else 0.0
    bound = (f"\n  k_hat_p held at its largest value {k.max():.3g} for {held:.0%} of the last third: a projection "
             "bound (k_hat_max) holds it, the law alone would not" if held > 0.5 else "")
    return (f"adaptive gain k_hat_p per minute: {' '.join(f'{v:.3g}' for v in per_min)}\n  "
            + growth_flag(per_min, "k_hat_p", K_HAT_SLOPE_PER_MIN) + bound)


def growth_flag(values, label: str, slope_limit: float) -> str:
    """``GROWS`` when the per-minute ``values`` (minute 1, the warm-up, dropped) rise by more than
    ``slope_limit`` per minute on a least-squares line and the last third's mean is above the first
    third's; else ``flat``. A steady rise this small still ends a long session, so the slope decides."""
    v = np.asarray(values[1:], float)
    v = v[np.isfinite(v)]
    if v.size < 2:
        return f"{label}: too short to judge ({v.size} minutes after the first)"
    k = max(1, v.size // 3)
    first, last = float(v[:k].mean()), float(v[-k:].mean())
    slope = float(np.polyfit(np.arange(v.size), v, 1)[0])
    grows = slope > slope_limit and last > first
    return (f"{label}: first third {first:.3g}, last third {last:.3g}, slope {slope:+.3g}/min "
            f"(limit {slope_limit:g}) -> {'GROWS' if grows else 'flat'}")


def circle(t: float) -> tuple[float, float, float, float]:
    """Two laps of a 2 m circle from the hover point (0, 0, HEIGHT_M), with a +-0.5 m height wave (ENU)."""
    w = 2.0 * math.pi / (PATTERN_S / 2.0)
    return (RADIUS_M * math.sin(w * t), RADIUS_M * (1.0 - math.cos(w * t)), HEIGHT_M + 0.5 * math.sin(w * t), 0.0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--delay-ms", type=float, default=20.0, help="base outer-loop delay [ms]")
    ap.add_argument("--jitter-ms", type=float, default=10.0, help="uniform jitter width [ms]")
    ap.add_argument("--loss", type=float, default=0.05, help="command loss probability")
    ap.add_argument("--out", type=Path, help="keep logs here (default: a temporary directory)")
    a = ap.parse_args(argv)
    run_s = 60.0 * a.minutes
    tmp = None
    if a.out is None:
        tmp = tempfile.TemporaryDirectory(prefix="qdelay-soak-")
        out = Path(tmp.name)
    else:
        out = a.out.resolve()
        out.mkdir(parents=True, exist_ok=True)
    delay = {"kind": "constant", "delay_s": a.delay_ms / 1e3,
             "jitter": {"kind": "uniform", "width_s": a.jitter_ms / 1e3, "seed": 1},
             "loss": {"probability": a.loss, "seed": 2}}
    opts = SitlOptions(scenario="sitl", identity="px4", delay=delay)  # no end: runs until stopped
    print(f"soak: {a.minutes:g} min real time, sitl scenario, PX4 identity, outer-loop delay {a.delay_ms:g} ms "
          f"+ uniform jitter {a.jitter_ms:g} ms, loss {100 * a.loss:g} %; logs in {out}", flush=True)
    old_tlogs = set(out.glob("mavlink*.tlog"))  # an earlier session's in the same --out directory
    sitl = Sitl(opts, out)
    tap = None
    minutes: list[dict] = []
    rss0: dict[str, int] = {}
    rss1: dict[str, int] = {}
    pids: dict[str, int] = {}
    events: list[str] = []
    try:
        sitl.start()
        dtc = sitl.scenario.control_dt_s
        tap = WireTap(sitl.files.endpoints, opts.vehicle_id, sitl.config.split)
        pids = {"plant": sitl.plant.pid, "gateway": sitl.gateway.pid}
        rss0 = {k: rss_kb(p) for k, p in pids.items()}
        print("RSS at start: " + ", ".join(f"{k} {v / 1024:.1f} MB" for k, v in rss0.items()), flush=True)
        pilot = sitl.pilot
        sitl.arm()
        sitl.takeoff(HEIGHT_M)
        t_start = time.monotonic()
        next_minute = t_start + 60.0
        n_age = n_state = 0
        phase = 0

        def minute_report(now: float) -> None:
            nonlocal n_age, n_state
            seq, rx, age_rx, age = tap.arrays()
            late = lateness_s(seq, rx, dtc)
            late_min = late[n_state:]
            late_min = late_min[np.isfinite(late_min)]
            a_min = age[n_age:]
            n_age, n_state = len(age), len(seq)
            st = sitl.link_stats()
            row = {"minute": len(minutes) + 1, **{f"rss_{k}_kb": rss_kb(p) for k, p in pids.items()},
                   "age_p50_ms": 1e3 * float(np.percentile(a_min, 50)) if a_min.size else math.nan,
                   "age_p99_ms": 1e3 * float(np.percentile(a_min, 99)) if a_min.size else math.nan,
                   "missed": int(np.count_nonzero(late_min > dtc)), "states": int(late_min.size),
                   "late_max_ms": 1e3 * float(late_min.max()) if late_min.size else math.nan,
                   "received": st.received, "lost": st.lost, "load": os.getloadavg()[0]}
            minutes.append(row)
            print(f"minute {row['minute']:3d}: RSS plant {row['rss_plant_kb'] / 1024:6.1f} MB, gateway "
                  f"{row['rss_gateway_kb'] / 1024:6.1f} MB; command age p50 {row['age_p50_ms']:.2f} ms p99 "
                  f"{row['age_p99_ms']:.2f} ms; missed deadlines {row['missed']}/{row['states']} (latest "
                  f"{row['late_max_ms']:.1f} ms late); plant received {st.received}, lost {st.lost}; load "
                  f"{row['load']:.2f}", flush=True)

        while time.monotonic() - t_start < run_s:
            seg_end = min(time.monotonic() + (HOVER_S if phase % 2 == 0 else PATTERN_S), t_start + run_s)
            try:
                if not pilot.armed or sitl.truth().p_enu_m[2] < 1.0:
                    # a failsafe landed it (e.g. the state stalled past the gateway's state timeout on a
                    # loaded machine): as a pilot would, wait for the disarm, arm and take off again
                    events.append(f"{time.monotonic() - t_start:.0f} s: on the ground, re-arming and taking off")
                    print(f"EVENT {events[-1]}", flush=True)
                    if pilot.armed:
                        sitl.wait_landed(30.0)
                    sitl.arm()
                    sitl.takeoff(HEIGHT_M)
                if phase % 2 == 0:
                    if pilot.mode != "Hold":
                        pilot.set_mode("Hold")
                    while time.monotonic() < seg_end:
                        pilot.pump(min(1.0, seg_end - time.monotonic()))
                        if time.monotonic() >= next_minute:
                            minute_report(time.monotonic())
                            next_minute += 60.0
                else:
                    # the pattern in chunks of 1 s or less, so the minute reports keep their times
                    t_pat = 0.0
                    while time.monotonic() < seg_end:
                        chunk = min(1.0, seg_end - time.monotonic())
                        pilot.fly_trajectory(lambda t, t0=t_pat: circle(t0 + t), chunk)
                        t_pat += chunk
                        if time.monotonic() >= next_minute:
                            minute_report(time.monotonic())
                            next_minute += 60.0
            except AssertionError as e:  # a pilot step failed: say so, keep soaking in Hold
                events.append(f"{time.monotonic() - t_start:.0f} s: {type(e).__name__}: {str(e)[:300]}")
                print(f"EVENT {events[-1]}", flush=True)
            phase += 1
        if time.monotonic() >= next_minute - 1.0 or not minutes:
            minute_report(time.monotonic())
        rss1 = {k: rss_kb(p) for k, p in pids.items()}
        try:
            pilot.set_mode("Hold")
            sitl.land()
            sitl.wait_landed(60.0)
        except AssertionError as e:
            events.append(f"landing: {str(e)[:300]}")
    finally:
        if tap is not None:
            tap.close()
        sitl.stop()

    gw_text = sitl.gateway.text if sitl.gateway is not None else ""
    print("\n=== soak summary (" + f"{a.minutes:g} min) ===")
    print("RSS start -> end: " + "; ".join(
        f"{k} {rss0[k] / 1024:.1f} -> {rss1[k] / 1024:.1f} MB "
        f"({(rss1[k] - rss0[k]) / 1024 / max(a.minutes, 1e-9):+.2f} MB/min)" for k in pids if k in rss1))
    for k in pids:
        print("  " + growth_flag([m[f"rss_{k}_kb"] / 1024 for m in minutes], f"RSS {k} [MB]", RSS_SLOPE_MB_MIN))
    print("  " + growth_flag([m["age_p99_ms"] for m in minutes], "command age p99 [ms]", AGE_SLOPE_MS_MIN))
    print("  " + growth_flag([100 * m["missed"] / max(m["states"], 1) for m in minutes],
                             "missed deadlines [% of states]", MISSED_SLOPE_PCT_MIN))
    loads = [m["load"] for m in minutes]
    if loads:
        print(f"load average (1 min) during the run: min {min(loads):.2f}, median {float(np.median(loads)):.2f}, "
              f"max {max(loads):.2f} on {os.cpu_count()} CPUs")
    missed = sum(m["missed"] for m in minutes)
    states = sum(m["states"] for m in minutes)
    print(f"missed control deadlines (state seen > {1e3 * sitl.scenario.control_dt_s:.0f} ms after due): "
          f"{missed} of {states} ({100 * missed / max(states, 1):.3f} %)")
    try:
        fl = sitl.flight_log()
        meta = fl["meta"]
        iv = fl.get("state_intervals_s", np.array([]))
        print(f"plant: {meta['steps']} steps, age p50 {1e3 * meta['age_p50_s']:.2f} ms p99 "
              f"{1e3 * meta['age_p99_s']:.2f} ms, state interval p99 "
              f"{1e3 * float(np.percentile(iv, 99)) if iv.size else math.nan:.2f} ms, failsafe events "
              f"{meta['failsafe_events']}; link {meta['link']}")
    except AssertionError as e:
        print(f"plant flight log: {e}")
    m = _TOTALS.search(gw_text)
    tlogs = sorted(set(out.glob("mavlink*.tlog")) - old_tlogs)
    if m:
        rec, sent = int(m.group(1)), int(m.group(2))
        logged = None if m.group(3) == "no" else int(m.group(3))
        counted = sum(count_tlog(p) for p in tlogs)
        ok = logged == rec + sent == counted
        print(f"MAVLink: received {rec} + sent {sent} = {rec + sent}; gateway's tlog count {logged}; frames in "
              f"{', '.join(p.name for p in tlogs) or 'no tlog'}: {counted} -> {'match' if ok else 'MISMATCH'}")
    else:
        print("MAVLink totals not found in the gateway's log")
    print(adaptive_gain_report(out / "gateway.npz"))
    print(f"pilot events: {len(events)}" + "".join(f"\n  {e}" for e in events))
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
