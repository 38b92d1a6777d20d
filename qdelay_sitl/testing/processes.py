"""Child processes of the pytest kit: each in its own process group (session), output to a log file,
every wait bounded, and a stop that always ends with nothing left (SIGTERM to the group, SIGKILL to the
group after a grace period, then reap).
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

from qdelay_sitl.procutil import child_env


class ProcessError(AssertionError):
    """A child exited or did not say what it should have; the message carries its log tail."""


def tail(text: str, lines: int = 40) -> str:
    return "\n".join(text.splitlines()[-lines:])


class Child:
    """One child process in its own session; ``argv`` runs with this interpreter's environment."""

    def __init__(self, name: str, argv: list[str], log_path: Path, cwd: Path | None = None) -> None:
        self.name = name
        self.argv = list(argv)
        self.log_path = Path(log_path)
        self._fh = open(self.log_path, "wb")  # noqa: SIM115 - closed in stop()
        env = child_env()  # a child stops itself if this process is killed outright (procutil)
        self.p = subprocess.Popen(self.argv, stdout=self._fh, stderr=subprocess.STDOUT, cwd=cwd, env=env,
                                  start_new_session=True)
        self.pid = self.p.pid
        self.pgid = self.p.pid  # start_new_session: the child leads its own group

    @property
    def text(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def alive(self) -> bool:
        return self.p.poll() is None

    @property
    def returncode(self) -> int | None:
        return self.p.poll()

    def wait_for(self, pattern: str, timeout_s: float) -> re.Match:
        """Wait until the log matches ``pattern``; ``ProcessError`` if the child exits first or time runs out."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        while True:
            m = rx.search(self.text)
            if m:
                return m
            if not self.alive():
                m = rx.search(self.text)
                if m:
                    return m
                raise ProcessError(f"{self.name} exited with code {self.p.returncode} before /{pattern}/:\n"
                                   f"{tail(self.text)}")
            if time.monotonic() >= deadline:
                raise ProcessError(f"{self.name}: no /{pattern}/ within {timeout_s} s:\n{tail(self.text)}")
            time.sleep(0.02)

    def wait_exit(self, timeout_s: float) -> int:
        try:
            return self.p.wait(timeout_s)
        except subprocess.TimeoutExpired:
            raise ProcessError(f"{self.name} still running after {timeout_s} s:\n{tail(self.text)}") from None

    def _killpg(self, sig: int) -> None:
        try:
            os.killpg(self.pgid, sig)
        except (ProcessLookupError, PermissionError):
            pass

    def stop(self, grace_s: float = 3.0) -> int | None:
        """SIGTERM the group (the processes flush their logs on it), SIGKILL it after ``grace_s``, reap.
        Idempotent. Returns the exit code (negative: killed by that signal)."""
        if self.alive():
            self._killpg(signal.SIGTERM)
            try:
                self.p.wait(grace_s)
            except subprocess.TimeoutExpired:
                pass
        # anything of the group still around (the leader gone or not) gets SIGKILL
        self._killpg(signal.SIGKILL)
        try:
            self.p.wait(5.0)
        except subprocess.TimeoutExpired:  # pragma: no cover - a process that survives SIGKILL
            pass
        if not self._fh.closed:
            self._fh.close()
        return self.p.returncode


def python_module(module: str, *args: str) -> list[str]:
    return [sys.executable, "-m", module, *args]


def group_members(pgid: int) -> list[int]:
    """PIDs whose process group is ``pgid`` (Linux ``/proc``); empty elsewhere."""
    out = []
    proc = Path("/proc")
    if not proc.is_dir():
        return out
    for d in proc.iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        # pid (comm) state ppid pgrp ...: comm may hold spaces, so split after the last ')'
        fields = stat[stat.rfind(")") + 2:].split()
        if len(fields) > 2 and int(fields[2]) == pgid and fields[0] != "Z":
            out.append(int(d.name))
    return out
