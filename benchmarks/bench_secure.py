"""What securing the Zenoh link costs (issue 13): state->command round trip of the two-process SITL
through a ``qdelay-sitl router``, open vs user+password (with the generated ACL) vs mutual TLS +
user+password, and the peer-to-peer link without a router for reference. Prints; never asserts.

RTT = the plant's "age" of each command: from publishing state k to receiving the command that
answers it (plant/link.py ``AgeStats``), in lockstep (so every step is one round trip), as
bench_processes.py measures it; its ``fly`` is reused with the router's endpoint and logins.

Usage: .venv/bin/python benchmarks/bench_secure.py [--repeats 3] [--lockstep-s 20]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _proc_helpers import PY, Procs  # noqa: E402
from bench_processes import fly  # noqa: E402

from qdelay_sitl.testing.secure import secure_network  # noqa: E402

VEHICLE = "bench"


def fly_via_router(tmp: Path, security: str, duration: float) -> dict:
    """One lockstep flight with plant and gateway as clients of a router secured as ``security``."""
    net = secure_network(tmp / "secrets", [VEHICLE], security)
    with Procs(tmp) as procs:
        router = procs.start("router", [PY, "-m", "qdelay_sitl.cli", "router", *net.router_args])
        router.wait_for("router ready", 30)
        return fly(tmp, "lockstep", duration, 0.0, "lee", plant=net.process_table(f"{VEHICLE}.plant"),
                   gateway=net.process_table(f"{VEHICLE}.gateway"), vehicle=VEHICLE)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--lockstep-s", type=float, default=20.0)
    a = ap.parse_args()
    kinds = ("peer", "open", "usrpwd", "tls")
    rows: dict[str, list[dict]] = {k: [] for k in kinds}
    for i in range(a.repeats):  # interleaved, so slow phases of a shared machine hit every kind
        for k in kinds:
            with tempfile.TemporaryDirectory() as d:
                if k == "peer":
                    rows[k].append(fly(Path(d), "lockstep", a.lockstep_s, 0.0, "lee", vehicle=VEHICLE))
                else:
                    rows[k].append(fly_via_router(Path(d), k, a.lockstep_s))
        print(f"run {i + 1}/{a.repeats}: " + ", ".join(f"{k} p50 {1e3 * rows[k][-1]['age_p50_s']:.3f} ms"
                                                  for k in kinds), file=sys.stderr)

    def med(k, key, scale=1e3):
        return statistics.median(r[key] * scale for r in rows[k])

    base = med("open", "age_p50_s")
    print(f"state->command RTT, lockstep 250 Hz / 1 kHz, {a.lockstep_s:.0f} s sim, lee, median of {a.repeats}:")
    labels = {"peer": "peer to peer (no router)", "open": "router, open", "usrpwd": "router, user+password+ACL",
              "tls": "router, mutual TLS+user+password+ACL"}
    for k in kinds:
        print(f"  {labels[k]:<38} p50 {med(k, 'age_p50_s'):.3f} ms  p99 {med(k, 'age_p99_s'):.3f} ms  "
              f"(p50 x{med(k, 'age_p50_s') / base:.2f} of open router)  real-time factor "
              f"{med(k, 'realtime_factor', 1.0):.1f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
