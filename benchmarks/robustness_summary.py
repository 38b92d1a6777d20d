"""Run the robustness suite (``tests/robustness``) and print its figures: link-fault cases flown, crashes,
NaN/Inf commands, messages lost / duplicated / reordered against the configured profiles, fault detection
and resync times, SIGTERM exit times, config-error exits, and the MAVLink side (frames fuzzed and flooded
against a live gateway, offboard-loss and geofence failsafes, signing rejections, tlog vs counted messages).

    .venv/bin/python benchmarks/robustness_summary.py              # run the suite, then summarise
    .venv/bin/python benchmarks/robustness_summary.py --from DIR   # summarise JSONs a run wrote to DIR

Each test writes one JSON of what it measured to ``$QDELAY_ROBUSTNESS_RESULTS`` (see
``tests/robustness/conftest.py``); this script only reads them back, so every figure is one a test measured
and asserted on. Times are wall-clock on a shared machine: read them as orders of magnitude.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def run_suite(out: Path, pytest_args: list[str]) -> tuple[int, str]:
    env = dict(os.environ, QDELAY_ROBUSTNESS_RESULTS=str(out))
    cmd = [sys.executable, "-m", "pytest", "tests/robustness", "-q", "-p", "no:cacheprovider", *pytest_args]
    print("running:", " ".join(cmd), flush=True)
    r = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True)
    tail = [ln for ln in r.stdout.splitlines() if re.search(r"\d+ (passed|failed|error)", ln)]
    return r.returncode, (tail[-1] if tail else r.stdout[-2000:])


def _ms(v: float) -> str:
    return f"{1e3 * v:7.1f} ms"


def summarise(docs: list[dict]) -> int:
    by = {}
    for d in docs:
        by.setdefault(d["category"], []).append(d)
    link = sorted(by.get("link_fault", []), key=lambda d: (d["mode"], d["case"]))
    crashes = sum(d["crashed"] for d in link)
    nan = sum(d["nonfinite"] for d in link)
    print(f"\n== link faults through the delay machinery: {len(link)} cases flown "
          f"({sum(d['mode'] == 'lockstep' for d in link)} lockstep, {sum(d['mode'] == 'realtime' for d in link)} "
          f"realtime)")
    print(f"   crashes: {crashes}    NaN/Inf commands+states+log values: {nan}    "
          f"commands checked on the wire: {sum(d['wire_commands'] for d in link)}    "
          f"lost on the transport: {sum(d['transport_lost'] for d in link)}")
    print(f"   {'case':<24}{'mode':<10}{'recv':>6}{'lost':>6}{'exp':>6}{'dup':>6}{'exp':>6}{'ooo':>6}{'exp':>6}"
          f"  outcome")
    for d in link:
        lk, ex, o = d["link"], d["expected"], d["outcome"]
        outcome = ("bounded" if o["bounded"] else
                   f"stopped at step {o['stopped_at_step']} (divergence bound)" if o["stopped_at_step"] >= 0 else
                   f"failsafe x{o['failsafe_events']}")
        print(f"   {d['case']:<24}{d['mode']:<10}{lk['received']:>6}{lk['lost']:>6}{ex.get('lost', '-'):>6}"
              f"{lk['duplicated']:>6}{ex.get('duplicated', '-'):>6}{lk['out_of_order']:>6}"
              f"{ex.get('out_of_order', '-'):>6}  {outcome}, max error {o['max_error_m']:.2f} m")
    faults = by.get("process_fault", [])
    if faults:
        print(f"\n== process faults: {len(faults)}")
        for d in faults:
            extra = "".join(f", {k} {_ms(d[k]).strip()}" for k in ("liveliness_s", "gateway_detect_s",
                                                                   "plant_detect_s") if k in d)
            print(f"   {d['fault']:<40} detected by {d['detector']} in {_ms(d['detect_s'])}{extra}; "
                  f"failsafe: {d['failsafe']}; resynced {d['resync_s']:.2f} s after restart")
    terms = by.get("sigterm", [])
    if terms:
        print(f"\n== SIGTERM mid-flight: {len(terms)}")
        for d in terms:
            t = d.get("plant_exit_s", d.get("launcher_exit_s"))
            gw = f", gateway {_ms(d['gateway_exit_s']).strip()}" if "gateway_exit_s" in d else ""
            print(f"   {d['how']:<28} exit codes {d['exit_codes']} after {_ms(t).strip()}{gw}; flight log "
                  f"{d['plant_steps']} steps, gateway log {d['gateway_records']} records")
    cfgs = by.get("config_error", [])
    if cfgs:
        codes = sorted({d["exit_code"] for d in cfgs})
        print(f"\n== config errors: {len(cfgs)} cases, exit codes {codes}, every message names file and key")
        progs = sorted({d["program"] for d in cfgs})
        for p in progs:
            print(f"   {p:<16} {', '.join(sorted(d['case'] for d in cfgs if d['program'] == p))}")
    fuzz = by.get("mavlink_fuzz", [])
    mav_bad = 0
    for d in fuzz:
        g = d["gateway"]
        mav_bad += d["crashes"] + d["nonfinite_commands"]
        print(f"\n== MAVLink fuzz against a live gateway: {d['frames_fuzzed']} frames fuzzed "
              f"({', '.join(f'{k} {v}' for k, v in d['by_category'].items())}), then a flood of "
              f"{d['flood_sent']} in {d['flood_s']:.1f} s")
        print(f"   crashes: {d['crashes']}    NaN/Inf commands: {d['nonfinite_commands']} of "
              f"{d['commands_checked']} on the wire    heartbeat largest gap {d['heartbeat_max_gap_s']:.2f} s "
              f"({d['heartbeats_during_flood']} during the flood)    RSS {d['rss_kb'][0] / 1024:.1f} -> "
              f"{d['rss_kb'][2] / 1024:.1f} MB")
        print(f"   gateway counted: {g['received']} received, {g['malformed']} malformed, {g['unknown_ids']} "
              f"unknown ids, {d['acks']} acks (one per command addressed to it)")
    for d in by.get("mavlink_failsafe", []):
        mav_bad += d["nonfinite_commands"]
        print(f"\n== GCS loss in Offboard -> Hold after {_ms(d['offboard_loss_s']).strip()} (COM_OF_LOSS_T "
              f"{d['com_of_loss_t_s']} s); geofence breach detected in {_ms(d['fence_detect_s']).strip()} -> "
              f"{d['fence_action']}, disarmed at home {d['rtl_to_disarmed_s']:.1f} s later")
    for d in by.get("mavlink_signing", []):
        mav_bad += d["nonfinite_commands"] + (d["unsigned_sent"] + d["wrong_key_sent"] - d["rejected"])
        print(f"\n== signing required: {d['unsigned_sent']} unsigned + {d['wrong_key_sent']} wrong-key messages, "
              f"{d['rejected']} rejected and counted; the signed GCS flew to {d['signed_flight_alt_m']:.2f} m "
              f"and landed")
    for d in by.get("mavlink_sigterm", []):
        print(f"\n== SIGTERM mid-flight with MAVLink: exit codes {d['exit_codes']} after "
              f"{_ms(d['exit_s']).strip()}; tlog {d['tlog_records']} messages = {d['gateway_received']} "
              f"received + {d['gateway_sent']} sent; flight log {d['plant_steps']} steps")
    det = [d["detect_s"] for d in faults]
    if det:
        print(f"\nfault detection: median {_ms(statistics.median(det)).strip()}, worst {_ms(max(det)).strip()}")
    return crashes + nan + mav_bad


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--from", dest="src", type=Path, help="read the JSONs of an earlier run instead of running")
    ap.add_argument("pytest_args", nargs="*", help="extra pytest arguments (e.g. -k link)")
    args = ap.parse_args()
    code = 0
    if args.src is None:
        tmp = Path(tempfile.mkdtemp(prefix="robustness_"))
        code, line = run_suite(tmp, args.pytest_args)
        print(f"pytest: {line} (exit {code}); results in {tmp}")
        src = tmp
    else:
        src = args.src
    docs = [json.loads(p.read_text()) for p in sorted(src.glob("*.json"))]
    if not docs:
        print(f"no results in {src}")
        return 1
    bad = summarise(docs)
    return 1 if (code or bad) else 0


if __name__ == "__main__":
    sys.exit(main())
