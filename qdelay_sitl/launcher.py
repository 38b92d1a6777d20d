"""Start child processes, prefix their output, stop them all on a signal or when one ends (issue 3).

Rules: children run in their own sessions (the launcher forwards signals itself, so one Ctrl-C is one
orderly shutdown); on SIGINT/SIGTERM every child gets SIGTERM and, if still alive ``grace_s`` later,
SIGKILL (``STOP_GRACE_S``); when the *primary* child (the plant) exits 0 the others are stopped
and the launcher exits 0; when any child exits non-zero the others are stopped and the launcher exits 1.
"""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass

from qdelay_sitl.procutil import child_env

#: How long a child has after SIGTERM before SIGKILL [s]: a quiet stop takes well under 1 s; a starved child
#: still writes its log (a SIGKILL loses the flight). ``qdelay-sitl up --help`` quotes it.
STOP_GRACE_S = 5.0


@dataclass
class ChildSpec:
    name: str
    argv: list[str]
    primary: bool = False


class Launcher:
    def __init__(self, children: list[ChildSpec], out=None, grace_s: float = STOP_GRACE_S) -> None:
        self.specs = children
        self.out = out if out is not None else sys.stdout
        self.grace_s = grace_s
        self.procs: dict[str, subprocess.Popen] = {}
        self._threads: list[threading.Thread] = []
        self._write_lock = threading.Lock()
        self.width = max(len(c.name) for c in children)

    def say(self, name: str, line: str) -> None:
        with self._write_lock:
            self.out.write(f"[{name:<{self.width}}] {line}\n")
            self.out.flush()

    def _pump(self, name: str, stream) -> None:
        for raw in iter(stream.readline, b""):
            self.say(name, raw.decode("utf-8", errors="replace").rstrip("\n"))
        stream.close()

    def start(self) -> None:
        env = child_env()  # a child stops itself if this launcher is killed outright
        for c in self.specs:
            p = subprocess.Popen(c.argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env,
                                 start_new_session=True)
            self.procs[c.name] = p
            t = threading.Thread(target=self._pump, args=(c.name, p.stdout), daemon=True)
            t.start()
            self._threads.append(t)
            self.say("up", f"started {c.name} (pid {p.pid}): {' '.join(c.argv)}")

    def stop_all(self) -> None:
        """SIGTERM every live child, SIGKILL what is left after ``grace_s``, reap all."""
        live = [(n, p) for n, p in self.procs.items() if p.poll() is None]
        for _, p in live:
            p.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + self.grace_s
        for n, p in live:
            try:
                p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self.say("up", f"{n} did not stop within {self.grace_s} s: killing it")
                p.kill()
                p.wait(1.0)
        for t in self._threads:
            t.join(0.5)

    def run(self, stop: threading.Event) -> int:
        """Start everything and supervise until a signal (``stop``) or a child's exit; returns the exit code."""
        self.start()
        primary = {c.name for c in self.specs if c.primary}
        code = 0
        try:
            while not stop.wait(0.05):
                done = [(n, p.returncode) for n, p in self.procs.items() if p.poll() is not None]
                failed = [(n, rc) for n, rc in done if rc != 0]
                if failed:
                    for n, rc in failed:
                        self.say("up", f"{n} failed with exit code {rc}: stopping the others")
                    code = 1
                    break
                if any(n in primary for n, _ in done):
                    self.say("up", "flight finished: stopping the others")
                    break
            else:
                self.say("up", "signal received: stopping children")
        finally:
            self.stop_all()
        bad = [(n, p.returncode) for n, p in self.procs.items() if p.returncode not in (0, -signal.SIGKILL)]
        if code == 0 and bad:
            for n, rc in bad:
                self.say("up", f"{n} exited with {rc}")
            code = 1
        return code


def free_ports(n: int) -> list[int]:
    """``n`` distinct TCP ports free on 127.0.0.1 right now (bound together, then released): the children's
    Zenoh endpoints and routers."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket()
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()
