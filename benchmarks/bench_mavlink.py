"""MAVLink gateway figures (prints, asserts nothing):

1. setpoint-in -> motor-command-out latency inside the gateway: a client thread sends
   SET_POSITION_TARGET_LOCAL_NED over real UDP; the time from ``sendto`` to the rotor command computed
   from a Reference carrying that setpoint (``Controller.step`` in ``backend.apply``). Two drivers:
   ``event`` (the loop wakes on the socket and ticks at once) and ``tick`` (tick once per 250 Hz
   control tick, as a gateway loop driven by the plant's state does: adds up to one period).
2. ingest: a sender subprocess floods setpoints at a fixed rate while the 250 Hz control loop (tick +
   controller + plant step) runs in real time; prints messages handled per second and the control
   deadlines missed (a tick that ends later than its period after its due time).

Usage: ``.venv/bin/python benchmarks/bench_mavlink.py [--seconds 5] [--rates 1000,2000,4000,8000]``
"""

from __future__ import annotations

import argparse
import os
import select
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gateway.mavlink.config import MavlinkConfig  # noqa: E402
from gateway.mavlink.flight import Health, tick  # noqa: E402
from gateway.mavlink.modes import Identity, Mode  # noqa: E402
from gateway.mavlink.transport import mavlink as M  # noqa: E402
from gateway.mavlink.vehicle import MavlinkVehicle  # noqa: E402
from qdelay_sitl.testing.mavlink_backend import InProcessBackend  # noqa: E402

CONTROL_DT = 0.004
MASK_POS = 0b0000_1101_1111_1000  # position + yaw


def _airborne_vehicle(port: int):
    cfg = MavlinkConfig(identity=Identity.PX4, links=(f"udpout:127.0.0.1:{port}",), rates_hz={"HEARTBEAT": 1.0})
    cfg.rates_hz = {"HEARTBEAT": 1.0}
    backend = InProcessBackend(control_dt_s=CONTROL_DT)
    vehicle = MavlinkVehicle(cfg, backend.tuning)
    # hover at 2 m in Offboard, flown by the flight manager directly (no MAVLink needed for this part)
    fm = vehicle.manager
    ok = Health(True, True)
    t = 0.0
    fm.arm(t, backend.plant.x, ok)
    fm.takeoff(t, backend.plant.x, ok, 2.0)
    for _ in range(int(6.0 / CONTROL_DT)):
        t += CONTROL_DT
        backend.apply(tick.reference(fm.state, t, backend.plant.x, ok))
        backend.advance()
    return vehicle, backend, t


def _client_socket():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


LAT_SENDER = r"""
import os, socket, sys, time
os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as M
port, seconds = int(sys.argv[1]), float(sys.argv[2])
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
mav = M.MAVLink(None, 255, 190)
out = []
t_end = time.monotonic() + seconds
k = 0
while time.monotonic() < t_end:
    k += 1
    east = 1e-4 * (k % 1000)  # small steps about hover; the value identifies the setpoint
    buf = M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, 1, 0b1100_0000_0000, 0.0, east, -2.0, 0, 0, 0, 0, 0, 0, 1.5708, 0).pack(mav)
    t0 = time.monotonic()
    s.sendto(buf, ("127.0.0.1", port))
    out.append("%.6f %.9f" % (east, t0))
    time.sleep(0.02)  # 50 Hz, an offboard API's rate
print("\n".join(out))
"""


def latency(seconds: float, driver: str) -> np.ndarray:
    """Sender in a subprocess (no GIL sharing); both sides stamp with the system-wide monotonic clock."""
    cs = _client_socket()
    vehicle, backend, t_sim = _airborne_vehicle(cs.getsockname()[1])
    base = time.monotonic() - t_sim  # continue the manager's clock
    out_t: dict[float, float] = {}

    def tick() -> None:  # the vehicle's tick, then the controller on its reference
        ref = vehicle.tick(time.monotonic() - base, backend.status())
        backend.apply(ref)
        if ref is not None:
            key = round(float(ref.p_enu[0]), 6)
            if key not in out_t:
                out_t[key] = time.monotonic()

    vport = vehicle.links[0].sock.getsockname()[1]
    # one setpoint so that Offboard is accepted, then the measured stream
    mav = M.MAVLink(None, 255, 190)
    first = M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b1100_0000_0000, 0, 0, -2, 0, 0, 0, 0, 0, 0, 1.5708, 0
    )
    cs.sendto(first.pack(mav), ("127.0.0.1", vport))
    time.sleep(0.05)
    tick()
    vehicle.manager.set_mode(time.monotonic() - base, backend.plant.x, Mode.OFFBOARD)
    proc = subprocess.Popen([sys.executable, "-c", LAT_SENDER, str(vport), str(seconds)], stdout=subprocess.PIPE)
    next_t = time.monotonic()
    results: list[float] = []
    sent_log: list[tuple[float, float]] = []
    while proc.poll() is None:
        if driver == "event":
            select.select(vehicle.links, [], [], CONTROL_DT)
            tick()
        else:
            tick()
            next_t += CONTROL_DT
            time.sleep(max(0.0, next_t - time.monotonic()))
        backend.advance()
    for line in proc.communicate(timeout=10)[0].decode().split("\n"):
        if line.strip():
            key, t0 = line.split()
            sent_log.append((round(float(key), 6), float(t0)))
    for key, t0 in sent_log:  # keys repeat every 1000 setpoints (20 s): take the first output after t0
        t1 = out_t.get(key)
        if t1 is not None and t1 >= t0:
            results.append(t1 - t0)
    vehicle.close()
    cs.close()
    return np.array(results) * 1e3


SENDER = r"""
import os, socket, sys, time
os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as M
port, rate, seconds = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
mav = M.MAVLink(None, 255, 190)
bufs = [M.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0b110111111000, 0.0, 0.001 * (i % 100),
        -2.0, 0, 0, 0, 0, 0, 0, 0, 0).pack(mav) for i in range(256)]
batch = max(1, int(rate / 500))
t0 = time.monotonic(); n = 0
while time.monotonic() - t0 < seconds:
    for _ in range(batch):
        s.sendto(bufs[n % 256], ("127.0.0.1", port)); n += 1
    due = t0 + n / rate
    d = due - time.monotonic()
    if d > 0:
        time.sleep(d)
print(n)
"""


def ingest(rate: float, seconds: float) -> dict:
    cs = _client_socket()
    vehicle, backend, t_sim = _airborne_vehicle(cs.getsockname()[1])
    base = time.monotonic() - t_sim
    vehicle.manager.set_mode(0.0, backend.plant.x, Mode.HOLD)
    vport = vehicle.links[0].sock.getsockname()[1]
    cs.setblocking(False)
    proc = None
    if rate > 0:
        proc = subprocess.Popen(
            [sys.executable, "-c", SENDER, str(vport), str(rate), str(seconds)],
            stdout=subprocess.PIPE,
            env={**os.environ, "MAVLINK20": "1"},
        )
    rx0 = sum(lk.stats.rx_messages for lk in vehicle.links)
    misses = ticks = 0
    worst = 0.0
    next_t = time.monotonic()
    t_start = time.monotonic()
    while (
        proc.poll() is None if proc else time.monotonic() - t_start < seconds
    ) and time.monotonic() - t_start < seconds + 5:
        backend.apply(vehicle.tick(time.monotonic() - base, backend.status()))
        backend.advance()
        ticks += 1
        done = time.monotonic()
        late = done - next_t
        worst = max(worst, late)
        if late > CONTROL_DT:
            misses += 1
        next_t += CONTROL_DT
        if next_t < done - 1.0:
            next_t = done
        time.sleep(max(0.0, next_t - time.monotonic()))
        try:
            while cs.recv(65535):
                pass
        except BlockingIOError:
            pass
    elapsed = time.monotonic() - t_start
    sent = int(proc.communicate(timeout=10)[0] or 0) if proc else 0
    handled = sum(lk.stats.rx_messages for lk in vehicle.links) - rx0
    vehicle.close()
    cs.close()
    return {
        "rate": rate,
        "sent": sent,
        "handled_per_s": handled / elapsed,
        "ticks": ticks,
        "missed": misses,
        "worst_late_ms": worst * 1e3,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--rates", default="0,1000,2000,4000,8000", help="offered msg/s; 0 = idle baseline")
    args = ap.parse_args()
    for driver in ("event", "tick"):
        lat = latency(args.seconds, driver)
        if lat.size == 0:  # a figure, not a crash: no setpoint was seen to reach the motors in the window
            print(f"latency setpoint->motor [{driver:5s}]: n=0, no setpoint reached the motors in {args.seconds} s")
            continue
        print(
            f"latency setpoint->motor [{driver:5s}]: n={lat.size} p50={np.percentile(lat, 50):.3f} ms "
            f"p99={np.percentile(lat, 99):.3f} ms max={lat.max():.3f} ms"
        )
    for rate in (float(r) for r in args.rates.split(",")):
        r = ingest(rate, args.seconds)
        print(
            f"ingest {r['rate']:7.0f} msg/s offered: handled {r['handled_per_s']:7.0f} msg/s, "
            f"control ticks {r['ticks']}, missed deadlines {r['missed']} "
            f"({100 * r['missed'] / max(1, r['ticks']):.2f} %), worst lateness {r['worst_late_ms']:.2f} ms"
        )


if __name__ == "__main__":
    main()
