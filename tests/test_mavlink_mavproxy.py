"""MAVProxy (real subprocess, scripted through its console) flies the vehicle in ArduPilot identity:
``mode GUIDED``, ``arm throttle``, ``takeoff 2``, ``position 3 0 0`` (BODY_NED offset), ``mode LAND``."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

pytest.importorskip(
    "MAVProxy", reason="MAVProxy is installed without its GUI dependencies: pip install --no-deps mavproxy"
)

from gateway.mavlink.config import MavlinkConfig  # noqa: E402
from gateway.mavlink.modes import Identity, Mode  # noqa: E402
from gateway.mavlink.vehicle import MavlinkVehicle  # noqa: E402
from qdelay_sitl.testing.mavlink_backend import InProcessBackend, SimLoop  # noqa: E402

pytestmark = pytest.mark.timeout(150)


def _wait(cond, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def test_mavproxy_arms_takes_off_and_flies_to_a_position_in_ardupilot_identity(tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cfg = MavlinkConfig(identity=Identity.ARDUPILOT, links=(f"udpout:127.0.0.1:{port}",))
    backend = InProcessBackend()
    vehicle = MavlinkVehicle(cfg, backend.tuning)
    loop = SimLoop(vehicle, backend).start()
    out = open(tmp_path / "mavproxy.log", "wb")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "MAVProxy.mavproxy",
            f"--master=udpin:127.0.0.1:{port}",
            "--no-state",
            "--default-modules=param,mode,arm,cmdlong,wp,misc",
            f"--state-basedir={tmp_path}",
        ],  # fmt: skip
        stdin=subprocess.PIPE,
        stdout=out,
        stderr=subprocess.STDOUT,
        cwd=tmp_path,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
        start_new_session=True,
    )

    def say(line: str) -> None:
        proc.stdin.write((line + "\n").encode())
        proc.stdin.flush()

    fm = vehicle.manager
    try:
        _wait(lambda: vehicle.stats.polls > 0 and sum(lk.stats.rx_messages for lk in vehicle.links) > 0, 30, "MAVProxy")
        time.sleep(2.0)  # let it finish its start-up requests (parameters, streams)
        say("mode GUIDED")
        _wait(lambda: fm.mode == Mode.GUIDED, 10, "GUIDED")
        say("arm throttle")
        _wait(lambda: fm.armed, 10, "armed")
        say("takeoff 2")
        _wait(lambda: backend.plant.x[2] > 1.8, 20, "2 m")
        time.sleep(2.0)
        start = backend.plant.x[0:3].copy()
        say("position 3 0 0")  # 3 m forward (heading east at start) as BODY_NED, type_mask 3576
        target = start + np.array([3.0, 0.0, 0.0])
        _wait(lambda: np.linalg.norm(backend.plant.x[0:3] - target) < 0.3, 30, f"position {target}")
        say("mode LAND")
        _wait(lambda: not fm.armed, 30, "landed and disarmed")
        assert np.linalg.norm(backend.plant.x[0:2] - target[0:2]) < 0.5
        assert vehicle.stats.by_command.get(400) and vehicle.stats.by_command.get(22)
        assert vehicle.stats.acks == vehicle.stats.commands
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(timeout=3)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=3)
        out.close()
        loop.stop()
        vehicle.close()
