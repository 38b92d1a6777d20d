"""Helpers for tests that start real plant / gateway / relay subprocesses over real Zenoh sessions.

Every process gets its own free loopback ports; every wait is bounded; ``Procs`` kills whatever is left
in ``finally`` (SIGTERM, then SIGKILL after 10 s) so no test leaves a process behind.
"""

from __future__ import annotations

import re
import signal
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

from qdelay_sitl.config.toml_writer import toml_value  # one TOML writer for configs the tests derive
from qdelay_sitl.procutil import child_env

REPO = Path(__file__).resolve().parent.parent
PY = sys.executable
ZENOH = REPO / "qdelay_sitl" / "configs" / "zenoh"


def free_ports(n: int) -> list[int]:
    socks, ports = [], []
    for _ in range(n):
        s = socket.socket()
        s.bind(("127.0.0.1", 0))
        socks.append(s)
        ports.append(s.getsockname()[1])
    for s in socks:
        s.close()
    return ports


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10, check=check)


@contextmanager
def hosts_joined_to_this_one(names: list[str], octet: int):
    """Network namespaces ``names`` as separate hosts, each joined to this one by its own veth pair
    (``10.{octet}.{i+1}.1`` here, ``.2`` there; nothing between them). Yields ``[(ns, this host's address,
    its own address)]``; deletes them (and their veth ends) on exit. Skips, saying why, where ``ip`` or
    namespaces are not allowed."""
    import shutil

    import pytest

    if shutil.which("ip") is None:
        pytest.skip("no `ip` command: cannot create network namespaces")
    r = ip("netns", "add", names[0], check=False)
    if r.returncode != 0:
        print(f"SKIP reason: ip netns add failed: {r.stderr.strip()}")
        pytest.skip(f"network namespaces not allowed here: {r.stderr.strip()}")
    created, veths = [names[0]], [f"{n[:9]}v" for n in names]
    try:
        for i, (ns, veth) in enumerate(zip(names, veths, strict=True)):
            if i:
                ip("netns", "add", ns)
                created.append(ns)
            net = f"10.{octet}.{i + 1}"
            ip("link", "add", f"{veth}a", "type", "veth", "peer", "name", f"{veth}b")
            ip("link", "set", f"{veth}b", "netns", ns)
            ip("addr", "add", f"{net}.1/24", "dev", f"{veth}a")
            ip("link", "set", f"{veth}a", "up")
            ip("-n", ns, "addr", "add", f"{net}.2/24", "dev", f"{veth}b")
            ip("-n", ns, "link", "set", f"{veth}b", "up")
            ip("-n", ns, "link", "set", "lo", "up")
        yield [(ns, f"10.{octet}.{i + 1}.1", f"10.{octet}.{i + 1}.2") for i, ns in enumerate(names)]
    finally:
        for ns in created:
            ip("netns", "del", ns, check=False)
        for veth in veths:
            ip("link", "del", f"{veth}a", check=False)  # normally gone with its namespace


def write_sitl_config(path: Path, top: dict, overrides: dict, plant: dict, gateway: dict) -> Path:
    lines = [f"{k} = {toml_value(v)}" for k, v in top.items()]
    for name, table in (("overrides", overrides), ("plant", plant), ("gateway", gateway)):
        lines.append(f"[{name}]")
        lines += [f"{k} = {toml_value(v)}" for k, v in table.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


def loopback_config(tmp: Path, vehicle: str, overrides: dict, plant: dict | None = None,
                    gateway: dict | None = None, **top) -> Path:
    """A SITL config with plant and gateway peers on fresh loopback ports, logs in ``tmp``."""
    pp, gp = free_ports(2)
    plant_t = {"zenoh": ZENOH / "peer-plant.json5", "listen": [f"tcp/127.0.0.1:{pp}"],
               "connect": [f"tcp/127.0.0.1:{gp}"], "log": tmp / "plant.npz", **(plant or {})}
    gw_t = {"zenoh": ZENOH / "peer-gateway.json5", "listen": [f"tcp/127.0.0.1:{gp}"],
            "connect": [f"tcp/127.0.0.1:{pp}"], "log": tmp / "gateway.npz", **(gateway or {})}
    top = {"scenario": "table1/0", "vehicle_id": vehicle, **top}
    return write_sitl_config(tmp / "sitl.toml", top, overrides, plant_t, gw_t)


class Proc:
    def __init__(self, name: str, args: list[str], log_dir: Path, cwd: Path = REPO, prefix: list[str] | None = None):
        self.name = name
        self.log_path = log_dir / f"{name}.log"
        self._fh = open(self.log_path, "wb")  # noqa: SIM115 - closed in stop()
        env = child_env()  # unbuffered, and the process stops itself if this pytest is killed outright
        self.p = subprocess.Popen((prefix or []) + args, stdout=self._fh, stderr=subprocess.STDOUT, cwd=cwd,
                                  env=env)

    @property
    def text(self) -> str:
        return self.log_path.read_text(errors="replace")

    def wait_for(self, pattern: str, timeout: float) -> re.Match:
        deadline = time.monotonic() + timeout
        rx = re.compile(pattern)
        while time.monotonic() < deadline:
            m = rx.search(self.text)
            if m:
                return m
            if self.p.poll() is not None:
                m = rx.search(self.text)
                if m:
                    return m
                raise AssertionError(f"{self.name} exited ({self.p.returncode}) before /{pattern}/:\n{self.text}")
            time.sleep(0.02)
        raise AssertionError(f"{self.name}: no /{pattern}/ within {timeout} s:\n{self.text}")

    def wait_exit(self, timeout: float) -> int:
        try:
            return self.p.wait(timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"{self.name} still running after {timeout} s:\n{self.text}") from None

    def signal(self, sig: int) -> None:
        if self.p.poll() is None:
            self.p.send_signal(sig)

    def stop(self) -> None:
        """SIGTERM, SIGKILL 10 s later, reap: a teardown, not a test of how fast a process stops (test_sigterm
        bounds that). Loop pass B4 (two cores saturated by SCHED_FIFO SITLs beside it) saw a lockstep gateway
        still there 2 s after its SIGKILL: the 2 s waits here failed the test after its flight had ended (plant
        exit 0), before its trajectory was compared."""
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGTERM)
            try:
                self.p.wait(10.0)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(10.0)
        self._fh.close()


class Procs:
    """Context manager owning started processes; stops all of them on exit."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.all: list[Proc] = []

    def start(self, name: str, args: list[str], **kw) -> Proc:
        p = Proc(name, args, self.log_dir, **kw)
        self.all.append(p)
        return p

    def plant(self, config: Path, name: str = "plant", *extra: str, **kw) -> Proc:
        return self.start(name, [PY, "-m", "plant.process", "--config", str(config), *extra], **kw)

    def gateway(self, config: Path, name: str = "gateway", *extra: str, **kw) -> Proc:
        return self.start(name, [PY, "-m", "gateway.process", "--config", str(config), *extra], **kw)

    def __enter__(self) -> Procs:
        return self

    def __exit__(self, *exc) -> None:
        for p in reversed(self.all):
            p.stop()


def fly_lockstep_pair(tmp: Path, cfg: Path, timeout_s: float) -> tuple[dict, Proc, Proc]:
    """A lockstep flight of ``cfg`` between a real gateway and plant process: both exit cleanly (the plant
    within ``timeout_s``, the gateway on the plant's liveliness going); returns (the plant log's meta, plant,
    gateway). The logs are ``tmp/plant.npz`` and ``tmp/gateway.npz``."""
    import json

    import numpy as np

    with Procs(tmp) as procs:
        gw = procs.gateway(cfg)
        plant = procs.plant(cfg)
        assert plant.wait_exit(timeout_s) == 0, plant.text
        gw.wait_for("plant liveliness lost", 10)
        gw.stop()
        assert gw.p.returncode == 0, gw.text
    meta = json.loads(str(np.load(tmp / "plant.npz")["meta"]))
    assert meta["complete"] and meta["steps"] == 1000
    return meta, plant, gw


def client_args(endpoint: str) -> list[str]:
    """Process arguments making a plant or gateway a Zenoh client of the router at ``endpoint``."""
    return ["--zenoh", str(ZENOH / "client.json5"), "--connect", endpoint, "--listen", "none"]


class Routed:
    """A ``qdelay-sitl router`` on a free loopback port with plant + gateway pairs as its clients, all
    owned by ``procs`` (stopped on its exit). Every wait is bounded.

    ::

        with Procs(tmp_path) as procs:
            r = Routed(procs).start()
            plant, gw = r.pair(cfg)               # gateway first, then plant; both see each other
            ...
            r.restart_router("router2")           # same endpoint, after a SIGKILL of r.router
    """

    def __init__(self, procs: Procs, port: int | None = None) -> None:
        self.procs = procs
        self.endpoint = f"tcp/127.0.0.1:{port if port is not None else free_ports(1)[0]}"
        self.net = client_args(self.endpoint)
        self.router: Proc | None = None
        self.pairs: list[tuple[Proc, Proc]] = []

    @property
    def router_argv(self) -> list[str]:
        return [PY, "-m", "qdelay_sitl.cli", "router", "--listen", self.endpoint]

    def start(self, name: str = "router", timeout: float = 20.0) -> Routed:
        """Start the router and wait (``timeout`` [s]) for its ready line."""
        self.router = self.procs.start(name, self.router_argv)
        self.router.wait_for("router ready", timeout)
        return self

    def restart_router(self, name: str, timeout: float = 20.0) -> Proc:
        """Start a fresh router on the same endpoint (the old one must be gone) and wait until it is ready."""
        self.router = self.procs.start(name, self.router_argv)
        self.router.wait_for("router ready", timeout)
        return self.router

    def pair(self, config: Path, plant: str = "plant", gateway: str = "gateway", *extra: str,
             timeout: float = 30.0) -> tuple[Proc, Proc]:
        """Start a gateway, then a plant, both with ``config`` + ``extra`` as clients of the router, and wait
        (``timeout`` [s] each) until each has seen the other's liveliness token."""
        gw = self.procs.gateway(config, gateway, *self.net, *extra)
        pl = self.procs.plant(config, plant, *self.net, *extra)
        pl.wait_for(r"gateway alive", timeout)
        gw.wait_for(r"plant alive", timeout)
        self.pairs.append((pl, gw))
        return pl, gw

    def plant(self, config: Path, name: str, *extra: str) -> Proc:
        """Start (restart) one plant as a client of the router; no wait."""
        return self.procs.plant(config, name, *self.net, *extra)

    def gateway(self, config: Path, name: str, *extra: str) -> Proc:
        """Start (restart) one gateway as a client of the router; no wait."""
        return self.procs.gateway(config, name, *self.net, *extra)


def lockstep_at_the_flown_delay(scenario, controller: str, plant_log: Path, work_dir: Path):
    """The lockstep (in-process) flight a realtime flight should match: the scenario's constant injected
    delay plus, command by command, what the realtime loop added on top of it in that flight, replayed as
    a delay trace. Command k's delay is timed from its state's sim time k * dt, so the loop added: the
    lateness of state k's publication (``period_lateness_s``, one per control step), the command's age
    over the link (``ages_s``, one per command received, in arrival order: sequence order unless the
    link reordered), and the lateness of the physics tick that applied it (``delay_errors_s``: one per
    command applied, not per command, so only its mean is used). The replay applies commands on the
    control grid, as the runner does, where the realtime plant applies them at physics ticks: it is
    accurate to one control period. Lee at 0.2 s on table2/0.2 gains ~11 % x RMSE per 5 ms of extra
    delay and is convex in it, so neither the bare 0.2 s nor 0.2 s + the age p50 is the flight that was
    flown (CI 2026-12-21: realtime x 0.0762 m at age p50 5.3 ms, lockstep 0.0680 at 0.200 s; under load a
    TLS flight had age p50 2.0 ms, mean 10.2 ms, p99 86 ms). Returns (RunResult, mean total delay [s])."""
    from dataclasses import replace

    import numpy as np

    from qdelay_sitl.sim.runner import RunSpec, run_batch

    assert scenario.delay["kind"] == "constant", scenario.delay
    log = np.load(plant_log)
    k_steps = int(round(scenario.duration_s / scenario.control_dt_s))

    def per_step(a: np.ndarray) -> np.ndarray:  # to k_steps values, the flight's mean where it has none
        a = np.asarray(a, float)[:k_steps]
        a = np.where(np.isfinite(a), a, np.nanmean(a))
        return np.concatenate([a, np.full(k_steps - a.size, float(np.mean(a)))])

    late_tick = np.asarray(log["delay_errors_s"], float)
    added = (per_step(log["period_lateness_s"]).clip(min=0.0) + per_step(log["ages_s"])
             + max(0.0, float(np.mean(late_tick))))
    h = float(scenario.delay["delay_s"]) + added
    trace = Path(work_dir) / "flown_delay.csv"
    t = np.arange(h.size) * scenario.control_dt_s
    trace.write_text("t,h\n" + "".join(f"{a:.9f},{b:.9f}\n" for a, b in zip(t, h, strict=True)), encoding="utf-8")
    ref = run_batch([RunSpec(replace(scenario, delay={"kind": "trace", "path": str(trace)}), controller)])[0]
    return ref, float(np.mean(h))
