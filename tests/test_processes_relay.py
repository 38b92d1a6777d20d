"""``qdelay-sitl relay`` as a real subprocess delays an arbitrary key by the configured profile (measured)."""

from __future__ import annotations

import struct
import threading
import time

import numpy as np
import pytest
import zenoh
from _proc_helpers import PY, Procs, free_ports

from qdelay_sitl.zenoh_session import session

pytestmark = pytest.mark.timeout(60)


def test_given_relay_with_50ms_profile_when_samples_cross_then_each_arrives_50ms_later(tmp_path):
    pin, pout = free_ports(2)
    prof = tmp_path / "prof.toml"
    prof.write_text('[delay]\nkind = "constant"\ndelay_s = 0.05\n')
    got: list[tuple[str, float, int]] = []
    lock = threading.Lock()

    def on_sample(s):
        now = time.monotonic()
        sent, i = struct.unpack("<dI", s.payload.to_bytes())
        with lock:
            got.append((str(s.key_expr), now - sent, i))

    with Procs(tmp_path) as procs:
        relay = procs.start("relay", [PY, "-m", "qdelay_sitl.cli", "relay", "--key", "demo/**",
                                      "--in-mode", "peer", "--in-listen", f"tcp/127.0.0.1:{pin}",
                                      "--out-mode", "peer", "--out-listen", f"tcp/127.0.0.1:{pout}",
                                      "--profile", str(prof)])
        relay.wait_for("relay ready", 30)
        with session(None, mode="peer", listen=[], connect=[f"tcp/127.0.0.1:{pin}"]) as src, \
                session(None, mode="peer", listen=[], connect=[f"tcp/127.0.0.1:{pout}"]) as dst:
            dst.declare_subscriber("demo/**", on_sample)
            direct: list = []
            src.declare_subscriber("demo/**", lambda s: direct.append(1))  # src never hears dst directly
            time.sleep(0.5)
            pub = src.declare_publisher("demo/a/b", congestion_control=zenoh.CongestionControl.BLOCK)
            for i in range(200):
                pub.put(struct.pack("<dI", time.monotonic(), i))
                time.sleep(0.005)
            time.sleep(0.3)
        relay.signal(2)
        assert relay.wait_exit(5) == 0, relay.text
    assert "received=200 forwarded=200" in relay.text
    with lock:
        keys_, delays, idx = zip(*got, strict=True)
    assert set(keys_) == {"demo/a/b"} and sorted(idx) == list(range(200))
    d = np.array(delays)
    print(f"relay delay p50 {1e3 * np.median(d):.2f} ms p99 {1e3 * np.percentile(d, 99):.2f} ms")
    assert np.all(d >= 0.05)  # never early
    assert abs(np.median(d) - 0.05) < 0.01  # the configured profile, measured end to end


def test_given_bad_profile_when_relay_starts_then_exits_2_naming_the_key(tmp_path):
    prof = tmp_path / "bad.toml"
    prof.write_text('[delay]\nkind = "constant"\ndelay_s = -1.0\n')
    with Procs(tmp_path) as procs:
        relay = procs.start("relay", [PY, "-m", "qdelay_sitl.cli", "relay", "--key", "x/**",
                                      "--profile", str(prof)])
        assert relay.wait_exit(30) == 2
    assert "delay.delay_s" in relay.text
