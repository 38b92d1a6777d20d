"""Helpers for tests that start real plant / gateway / relay subprocesses over real Zenoh sessions.

Every process gets its own free loopback ports; every wait is bounded; ``Procs`` kills whatever is left
in ``finally`` (SIGTERM, then SIGKILL after 2 s) so no test leaves a process behind.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from qdelay_sitl.config.toml_writer import toml_value  # one TOML writer for configs the tests derive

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
        env = dict(os.environ, PYTHONUNBUFFERED="1")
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
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGTERM)
            try:
                self.p.wait(2.0)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(2.0)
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
