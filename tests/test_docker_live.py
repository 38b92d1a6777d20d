"""docker/docker-compose.yml on a real Docker engine: build the images, fly the ``gcs`` profile from the host
with the project's MAVLink pilot (arm, take off to 2.5 m, hold, land, disarm) and then with MAVSDK (arm,
take off to 3 m, land; ground truth over Zenoh and read back from the plant's log on the host), run the
``delay-0.2`` profile to its end (``up --exit-code-from``) with its result on the host, refuse an out folder
nobody may write at once (exit 2, the error naming it), start every other profile and check it flies with
no failsafe at its start, bring everything down and leave no container (and no dockerd this test started).
The out folder is the invoking user's, as a clone's is (root here, mode 0755): nothing prepares it for the
image's user but the image's own entrypoint (docker/entrypoint.py).

Engine: one that answers already, or Debian's ``dockerd`` started here when we are root
(``docker/offline/engine.sh``) and stopped at the end. Images: ``QDELAY_BASE_IMAGE`` /
``QDELAY_ROUTER_IMAGE`` from the environment, else the offline ones of ``docker/offline/build-images.sh``
(``make docker-images``) when present, else the public ones when the engine has them. Without an engine or
images the test skips and says why; with ``QDELAY_SITL_REQUIRE_DOCKER=1`` (CI, ``.ci/run``) it fails instead.
The containers on the compose network are the project's own test hosts; nothing is sent anywhere else.
Prints the image sizes and the time from ``up`` to the first MAVLink command accepted.
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import re
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parent.parent
COMPOSE_FILE = REPO / "docker" / "docker-compose.yml"
ENGINE = REPO / "docker" / "offline" / "engine.sh"
PROJECT = "qdelay-sitl-livetest"  # not the user's own stack's name (its containers stay untouched)
IMAGE = "qdelay-sitl:0.1.0"
OFFLINE = {"QDELAY_BASE_IMAGE": "qdelay-sitl/base:bookworm-py3.11", "QDELAY_ROUTER_IMAGE": "qdelay-sitl/zenohd:1.10.2"}
PUBLIC = {"QDELAY_BASE_IMAGE": "python:3.11-slim", "QDELAY_ROUTER_IMAGE": "eclipse/zenoh:1.10.2"}
TAKEOFF_M = 2.5
START_WINDOW_S = 10.0  # after 'plant up': the handshake, the first commands, arming

pytestmark = pytest.mark.timeout(1500)


def _unavailable(reason: str):
    if os.environ.get("QDELAY_SITL_REQUIRE_DOCKER") == "1":
        pytest.fail(f"QDELAY_SITL_REQUIRE_DOCKER=1 but {reason}")
    pytest.skip(reason)


def _docker(*args: str, timeout: float = 60, check: bool = True) -> subprocess.CompletedProcess:
    out = subprocess.run(["docker", *args], capture_output=True, text=True, timeout=timeout)
    if check and out.returncode != 0:
        raise AssertionError(f"docker {' '.join(args)}: {out.stderr.strip()}")
    return out


def _engine_answers() -> bool:
    return shutil.which("docker") is not None and subprocess.run(
        ["docker", "info"], capture_output=True, timeout=30).returncode == 0


def _dockerd_pid() -> int | None:
    cache = Path(os.environ.get("QDELAY_SITL_CACHE", Path.home() / ".cache" / "qdelay-sitl"))
    pidfile = cache / "engine" / "dockerd.pid"
    return int(pidfile.read_text()) if pidfile.exists() else None


@pytest.fixture(scope="module")
def engine():
    """A Docker engine for this module; the dockerd started here is stopped (and checked gone) at the end."""
    started = None
    if not _engine_answers():
        if shutil.which("dockerd") is None:
            _unavailable("no Docker engine answers and no dockerd is installed (Debian: apt-get install docker.io)")
        if os.geteuid() != 0:
            _unavailable("no Docker engine answers and starting dockerd needs root")
        out = subprocess.run([str(ENGINE), "start"], capture_output=True, text=True, timeout=60)
        if out.returncode != 0:
            _unavailable(f"dockerd could not be started: {out.stderr.strip()}")
        started = _dockerd_pid()
        print(f"\n[docker] {out.stdout.strip()}")
    yield
    if started is not None:
        out = subprocess.run([str(ENGINE), "stop"], capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stderr
        assert not Path(f"/proc/{started}").exists(), f"dockerd {started} still running"
        print(f"[docker] {out.stdout.strip()}")


@pytest.fixture(scope="module")
def compose_bin() -> Path:
    spec = importlib.util.find_spec("compose")
    if spec is None or not spec.submodule_search_locations:
        pytest.fail("compose-go is not installed: .venv/bin/pip install -e '.[test]'")
    return Path(next(iter(spec.submodule_search_locations))) / "docker-compose"


def _has_image(name: str) -> bool:
    return _docker("image", "inspect", name, check=False).returncode == 0


@pytest.fixture(scope="module")
def images(engine) -> dict[str, str]:
    env = {k: os.environ[k] for k in PUBLIC if os.environ.get(k)}
    if len(env) == len(PUBLIC):
        chosen = env
    elif all(_has_image(v) for v in OFFLINE.values()):
        chosen = dict(OFFLINE)
    elif all(_has_image(v) for v in PUBLIC.values()):
        chosen = dict(PUBLIC)
    else:
        _unavailable("neither the offline images (make docker-images) nor python:3.11-slim and "
                     "eclipse/zenoh:1.10.2 are in the engine (or set QDELAY_BASE_IMAGE, QDELAY_ROUTER_IMAGE)")
    missing = [v for v in chosen.values() if not _has_image(v)]
    if missing:
        _unavailable(f"images not in the engine: {missing}")
    return chosen


def _state(st, service: str) -> str:
    """The service's container status (created, running, exited...), '' while it has none."""
    cid = st("--profile", "*", "ps", "-aq", service).stdout.split()
    return _docker("inspect", "-f", "{{.State.Status}}", cid[0]).stdout.strip() if cid else ""


class Stack:
    """``docker compose -p PROJECT -f docker/docker-compose.yml`` with the chosen images and ``out``."""

    def __init__(self, exe: Path, images: dict[str, str], out: Path) -> None:
        self.exe, self.out = exe, out
        self.env = {**{k: v for k, v in os.environ.items() if not k.startswith("COMPOSE_")}, **images,
                    "QDELAY_SITL_OUT": str(out)}

    def __call__(self, *args: str, timeout: float = 120, check: bool = True) -> subprocess.CompletedProcess:
        out = subprocess.run([str(self.exe), "-p", PROJECT, "-f", str(COMPOSE_FILE), *args], capture_output=True,
                             text=True, timeout=timeout, env=self.env)
        if check and out.returncode != 0:
            raise AssertionError(f"compose {' '.join(args)} -> {out.returncode}: {out.stderr[-3000:]}")
        return out

    def containers(self) -> list[str]:
        return _docker("ps", "-aq", "--filter", f"label=com.docker.compose.project={PROJECT}").stdout.split()

    def exit_code(self, service: str) -> int:
        cid = self("--profile", "*", "ps", "-aq", service).stdout.split()
        assert len(cid) == 1, f"{service}: containers {cid}"
        return int(_docker("inspect", "-f", "{{.State.ExitCode}}", cid[0]).stdout)

    def down(self) -> None:
        """The one command that stops every service whatever profile started it (README)."""
        self("--profile", "*", "down", "--timeout", "10", timeout=120)
        assert self.containers() == [], "containers left after down"


@pytest.fixture(scope="module")
def stack(engine, images, compose_bin, tmp_path_factory):
    # the out folder as a fresh clone has it: the invoking user's (root here, CI's case), mode 0755; nothing is
    # prepared for the image's user (the entrypoint does that: docker/entrypoint.py)
    out = tmp_path_factory.mktemp("docker-out")
    out.chmod(0o755)
    st = Stack(compose_bin, images, out)
    st.down()  # a previous, interrupted run's leftovers
    t0 = time.monotonic()
    st("--profile", "gcs", "--profile", "delay-0.2", "build", timeout=1200)
    built_s = time.monotonic() - t0
    size = {name: int(_docker("image", "inspect", "-f", "{{.Size}}", name).stdout) / 1e6
            for name in (IMAGE, images["QDELAY_ROUTER_IMAGE"])}
    print(f"\n[docker] images {images}; build {built_s:.1f} s; sizes "
          + ", ".join(f"{k} {v:.0f} MB" for k, v in size.items()))
    yield st
    st.down()


def _logs(stack: Stack) -> str:
    return stack("--profile", "*", "logs", "--no-color", timeout=60).stdout


def _stop_and_check_exit_codes(stack: Stack, services: list[str]) -> str:
    logs_before = _logs(stack)
    stack("--profile", "*", "stop", "--timeout", "10", timeout=120)
    codes = {s: stack.exit_code(s) for s in ["router", *services]}
    assert codes == {s: 0 for s in codes}, f"exit codes after stop: {codes}\n{_logs(stack)[-4000:]}"
    _no_kernel_compiled_at_run_time(stack, services)
    return _logs(stack) or logs_before


def _no_kernel_compiled_at_run_time(stack: Stack, services: list[str]) -> None:
    """The image's numba cache served every kernel: the containers added nothing to it."""
    for svc in services:
        cid = stack("--profile", "*", "ps", "-aq", svc).stdout.split()[0]
        added = [ln for ln in _docker("diff", cid).stdout.splitlines() if "/.cache/numba/" in ln]
        assert not added, f"{svc} compiled kernels at run time (cold cache):\n" + "\n".join(added[:10])


def _clock_s(line: str, after: str) -> float | None:
    """Seconds of day of a process log line (``HH:MM:SS.mmm <role> ...`` after compose's prefix)."""
    m = re.search(r"\|\s+(\d\d):(\d\d):(\d\d\.\d+) " + after, line)
    return None if m is None else int(m[1]) * 3600 + int(m[2]) * 60 + float(m[3])


def _no_failsafe_at_start(logs: str, plant: str, vehicles: int = 1) -> None:
    """No failsafe in the first START_WINDOW_S after the plant is up (the cold-start defect: a kernel
    compiling or a clock started before the first command), and no process failure at all. Later
    failsafes are printed: on a loaded machine a 250 Hz real-time loop can miss its 0.25 s watchdog."""
    lines = [ln for ln in logs.splitlines() if ln.startswith(plant)]
    failed = [ln for ln in logs.splitlines() if " failed" in ln or "Traceback" in ln]
    assert not failed, "a process failed:\n" + "\n".join(failed[:10])
    # a fleet's plant prefixes each vehicle's lines with its id (``uav2: plant up ...``)
    up = [t for t in (_clock_s(ln, r"plant INFO (?:uav\d+: )?plant up") for ln in lines) if t is not None]
    assert len(up) == vehicles, f"{plant}: expected {vehicles} 'plant up' line(s), got {len(up)}"
    fs = [(t, ln) for ln in lines if (t := _clock_s(ln, r"plant ERROR (?:uav\d+: )?FAILSAFE")) is not None]
    early = [ln for t, ln in fs if t - up[0] < START_WINDOW_S]
    if early:
        context = [ln for ln in logs.splitlines() if (t := _clock_s(ln, r"\w+ ")) is not None
                   and early and abs(t - _clock_s(early[0], r"plant")) < 1.5]
        raise AssertionError(f"failsafe within {START_WINDOW_S} s of the start:\n" + "\n".join(early)
                             + "\n-- the logs around the first one:\n" + "\n".join(context))
    print(f"[docker] {plant}: no failsafe in the first {START_WINDOW_S:.0f} s; "
          f"{len(fs)} later (machine load)" + "".join(f"\n    {ln}" for _, ln in fs[:5]))


def test_given_the_gcs_profile_when_flown_from_the_host_then_it_takes_off_holds_lands_and_disarms(stack):
    from pymavlink import mavutil

    from qdelay_sitl.config.paths import config_file
    from qdelay_sitl.testing.pilot import MavlinkPilot
    from qdelay_sitl.testing.tracking import CommandedPath
    from qdelay_sitl.testing.truth import Observer

    t_up = time.monotonic()
    stack("--profile", "gcs", "up", "-d", "--wait", timeout=300)
    healthy_s = time.monotonic() - t_up
    try:
        with Observer(config_file("zenoh/client.json5"), ["tcp/127.0.0.1:7447"], "uav1") as obs:
            conn = mavutil.mavlink_connection("udpout:127.0.0.1:14550", source_system=255, dialect="common")
            try:
                conn.mav.heartbeat_send(6, 8, 0, 0, 4)  # GCS heartbeat: the gateway learns where we are
                assert conn.wait_heartbeat(timeout=20) is not None, "no HEARTBEAT from the gateway"
                pilot = MavlinkPilot(conn, "px4", obs.latest, CommandedPath())
                pilot.arm(timeout_s=20)
                first_cmd_s = time.monotonic() - t_up
                print(f"\n[docker] gcs: up -> healthy {healthy_s:.1f} s, up -> first command accepted "
                      f"(arm) {first_cmd_s:.1f} s")
                pilot.takeoff(TAKEOFF_M, timeout_s=40, tolerance_m=0.1)
                t_hold = time.monotonic()
                heights = []
                while time.monotonic() - t_hold < 5.0:  # hold: PX4's Hold mode keeps the height
                    pilot.pump(0.1)
                    heights.append(obs.latest().p_enu_m[2])
                assert max(abs(h - TAKEOFF_M) for h in heights) < 0.1, \
                    f"hold left {TAKEOFF_M} +- 0.1 m: {min(heights):.3f}..{max(heights):.3f}"
                pilot.land()
                pilot.wait_landed(timeout_s=60, disarmed=True)
                assert obs.latest().p_enu_m[2] < 0.05
            finally:
                conn.close()
            _fly_with_mavsdk(obs)
        logs = _stop_and_check_exit_codes(stack, ["plant-gcs", "gateway-gcs"])
    finally:
        stack.down()
    _no_failsafe_at_start(logs, "plant-gcs")
    # ground truth read back on the host from the plant's log (the out folder is mounted)
    gcs = stack.out / "gcs"
    log = np.load(gcs / "plant.npz")
    z = log["p_enu_m"][:, 2]
    z = z[np.isfinite(z)]
    row_s = float(np.median(np.diff(log["step"]))) * 0.004  # docker-gcs: 4 ms control steps
    held = np.abs(z - TAKEOFF_M) < 0.1 + 0.05  # the pilot's hold at 2.5 m, then MAVSDK's climb towards 3 m
    assert held.sum() * row_s > 4.0, f"logged {held.sum() * row_s:.1f} s near {TAKEOFF_M} m"
    assert abs(z[-1]) < 0.05, f"logged final height {z[-1]:.3f} m"
    assert z.max() > MAVSDK_TAKEOFF_M - 0.2, "the MAVSDK flight is not in the ground truth"
    tlogs = list(gcs.glob("mavlink*.tlog"))
    assert len(tlogs) == 1 and tlogs[0].stat().st_size > 0 and (gcs / "gateway.npz").exists()
    _written_by_the_runtime_user(stack.out, gcs)


def _written_by_the_runtime_user(out: Path, folder: Path) -> None:
    """What the containers wrote belongs to the out folder's owner, or to uid 1000 when root owns it (and
    others may enter it): the entrypoint's rule (docker/entrypoint.py)."""
    st = out.stat()
    want = st.st_uid if st.st_uid != 0 else 1000
    owners = {p.name: p.stat().st_uid for p in [folder, *folder.iterdir()]}
    assert set(owners.values()) == {want}, f"owner of the out folder {st.st_uid}: files {owners}"


MAVSDK_TAKEOFF_M = 3.0


def _fly_with_mavsdk(obs) -> None:
    """MAVSDK-Python (its bundled mavsdk_server) on the host through the published 14540: connects, arms,
    takes off to MIS_TAKEOFF_ALT (set to 3 m by PARAM_SET), lands, disarms; heights from the ground truth."""
    import asyncio

    mavsdk = pytest.importorskip("mavsdk")
    from _async_helpers import first_matching

    async def fly() -> float:
        drone = mavsdk.System(port=_free_tcp_port())
        await drone.connect(system_address="udpout://127.0.0.1:14540")  # the gateway listens in the container
        await first_matching(drone.core.connection_state(), lambda c: c.is_connected, 30.0)
        await first_matching(drone.telemetry.health(), lambda h: h.is_armable and h.is_global_position_ok, 30.0)
        await drone.action.set_takeoff_altitude(MAVSDK_TAKEOFF_M)
        await drone.action.arm()
        await drone.action.takeoff()
        await first_matching(drone.telemetry.position(), lambda q: q.relative_altitude_m > MAVSDK_TAKEOFF_M - 0.2,
                             40.0)
        top = obs.latest().p_enu_m[2]
        await drone.action.land()
        await first_matching(drone.telemetry.armed(), lambda a: not a, 60.0)
        drone._stop_mavsdk_server()
        return top

    top = asyncio.run(asyncio.wait_for(fly(), 180))
    assert abs(top - MAVSDK_TAKEOFF_M) < 0.3, f"MAVSDK takeoff reached {top:.2f} m"
    assert obs.latest().p_enu_m[2] < 0.05
    print(f"[docker] gcs: MAVSDK flew to {top:.2f} m and landed")


def _free_tcp_port() -> int:
    import socket

    with socket.socket() as sk:
        sk.bind(("127.0.0.1", 0))
        return sk.getsockname()[1]


def test_given_the_delay_0_2_profile_when_run_to_its_end_then_the_gateway_writes_a_bounded_result(stack):
    t_up = time.monotonic()
    # the README's command: attached, the stack stops when the gateway exits, whose code compose returns
    run = stack("--profile", "delay-0.2", "up", "--exit-code-from", "gateway-delay-0.2", timeout=400, check=False)
    try:
        code = run.returncode  # 60 s of sim time, on the wall clock
        print(f"\n[docker] delay-0.2: up -> gateway exited {time.monotonic() - t_up:.1f} s (code {code})")
        logs = _logs(stack)
        assert code == 0, logs[-4000:] + run.stderr[-2000:]
        assert stack.exit_code("gateway-delay-0.2") == 0, logs[-4000:]
        assert stack.exit_code("plant-delay-0.2") == 0, logs[-4000:]
        stack("--profile", "*", "stop", "--timeout", "10", timeout=120)
        assert stack.exit_code("router") == 0, "zenohd did not exit cleanly on its stop signal"
        _no_kernel_compiled_at_run_time(stack, ["plant-delay-0.2", "gateway-delay-0.2"])
    finally:
        stack.down()
    _no_failsafe_at_start(logs, "plant-delay-0.2")
    assert "table2/0.2" in logs and "bounded" in logs, logs[-2000:]
    out = stack.out / "delay-0.2"
    runs = json.loads((out / "results.json").read_text())["runs"]
    assert len(runs) == 1 and runs[0]["diverged"] is False, runs
    assert runs[0]["scenario"] == "table2/0.2"
    rmse = runs[0]["rmse_m"]
    assert all(math.isfinite(v) and 0 < v < 1.0 for v in rmse), rmse
    meta = json.loads(str(np.load(out / "plant.npz")["meta"]))
    assert meta["complete"], meta
    _written_by_the_runtime_user(stack.out, out)


def test_given_an_out_folder_nobody_may_write_when_a_profile_starts_then_it_stops_at_once_saying_why(
        stack, tmp_path):
    """chmod a-w on the out folder (its owner's choice, which the root entrypoint honours): the plant and the
    gateway exit 2 before anything flies (the time each ran is printed), the error names the host folder and
    the fix."""
    locked = tmp_path / "locked-out"
    locked.mkdir()
    locked.chmod(0o555)
    st = Stack(stack.exe, {k: stack.env[k] for k in PUBLIC}, locked)
    t0 = time.monotonic()
    # detached, each container left to exit on its own: `up --exit-code-from` aborts the stack as soon as
    # one service exits, so the plant's exit 2 stopped a gateway still importing (exit 143, full suite
    # 2026-12-21 under load) before it could refuse the folder itself
    st("--profile", "delay-0.2", "up", "-d", timeout=300, check=False)
    try:
        services = ("plant-delay-0.2", "gateway-delay-0.2")
        deadline = time.monotonic() + 180.0
        while time.monotonic() < deadline and not all(_state(st, svc) == "exited" for svc in services):
            time.sleep(0.5)
        logs = _logs(st)
        for svc in services:
            assert st.exit_code(svc) == 2, logs[-3000:]
            cid = st("--profile", "*", "ps", "-aq", svc).stdout.split()[0]
            started, finished = (_docker("inspect", "-f", f"{{{{.State.{k}}}}}", cid).stdout.strip()
                                 for k in ("StartedAt", "FinishedAt"))
            ran_s = _iso_s(finished) - _iso_s(started)
            print(f"[docker] {svc}: unwritable out folder -> exit 2 after {ran_s:.2f} s in the container")
        assert "cannot write the output folder /opt/qdelay-sitl/out/delay-0.2" in logs, logs[-3000:]
        assert str(locked) in logs and "Fix:" in logs and "plant up" not in logs, logs[-3000:]
        assert list(locked.iterdir()) == []
    finally:
        st.down()
        locked.chmod(0o755)
    print(f"[docker] unwritable out folder: up -> both services exited within {time.monotonic() - t0:.1f} s")


def _iso_s(stamp: str) -> float:
    """Seconds of a Docker RFC 3339 time (nanoseconds cut to microseconds)."""
    from datetime import datetime

    m = re.match(r"(.*T\d\d:\d\d:\d\d)(?:\.(\d+))?Z", stamp)
    assert m, stamp
    return datetime.fromisoformat(m[1]).timestamp() + (float("0." + m[2]) if m[2] else 0.0)


FLEET_VEHICLES = 4  # the fleet profile's --vehicles
OTHER_PROFILES = ["gcs-delay-0.2", "gcs-delay-variable", "delay-0", "delay-0.4", "delay-variable", "fleet"]


@pytest.mark.parametrize("profile", OTHER_PROFILES)
def test_given_any_other_profile_when_started_then_it_flies_with_no_failsafe_at_start(stack, profile):
    """Every shipped profile starts without a failsafe: the plant comes up, commands flow (the realtime
    plant's clock only runs once the gateway's first command has arrived, so sim time advancing on the
    wire means commanded steps), the state stays finite, and every service exits 0 on stop."""
    from qdelay_sitl.config.paths import config_file
    from qdelay_sitl.testing.truth import Observer

    # profile delay-0's services are the compose file's plain ``plant`` / ``gateway``
    plant, gateway = ("plant", "gateway") if profile == "delay-0" else (f"plant-{profile}", f"gateway-{profile}")
    t_up = time.monotonic()
    stack("--profile", profile, "up", "-d", timeout=300)
    watched = f"uav{FLEET_VEHICLES}" if profile == "fleet" else "uav1"  # a fleet: its last vehicle flies too
    try:
        with Observer(config_file("zenoh/client.json5"), ["tcp/127.0.0.1:7447"], watched) as obs:
            deadline = time.monotonic() + 120
            while "plant up" not in stack("--profile", profile, "logs", "--no-color", plant, timeout=60).stdout:
                assert time.monotonic() < deadline, f"{plant} never logged 'plant up':\n{_logs(stack)[-3000:]}"
                time.sleep(0.5)
            t_plant_up = time.monotonic()
            first = None
            while time.monotonic() - t_plant_up < START_WINDOW_S + 1.0:
                time.sleep(0.2)
                s = obs.latest()
                if s is not None and first is None:
                    first = s
                    print(f"\n[docker] {profile}: up -> first state sample {time.monotonic() - t_up:.1f} s")
            last = obs.latest()
            assert first is not None and last is not None, f"{profile}: no state on the wire"
            advanced = last.t_s - first.t_s
            assert advanced > 0.5 * START_WINDOW_S, f"{profile}: sim time advanced only {advanced:.2f} s"
            assert np.all(np.isfinite(last.p_enu_m)), last
        logs = _stop_and_check_exit_codes(stack, [plant, gateway])
    finally:
        stack.down()
    _no_failsafe_at_start(logs, plant, vehicles=FLEET_VEHICLES if profile == "fleet" else 1)
