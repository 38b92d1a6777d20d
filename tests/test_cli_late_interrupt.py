"""A Ctrl-C that arrives after a command has finished, while the interpreter tears down, ends the process with
the command's exit code and no traceback (``cli._late_interrupts_exit``; found by the hostile-arguments test,
whose SIGINT at 10 s met a ``reproduce --quick`` that had just written its results)."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap

import pytest

pytestmark = pytest.mark.timeout(120)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_given_a_finished_command_when_a_signal_comes_during_the_exit_then_its_code_and_no_traceback(tmp_path, sig):
    out = tmp_path / "out"
    script = textwrap.dedent(f"""
        import atexit, os, sys, time
        from qdelay_sitl.cli import main

        def late():  # the signal lands while the interpreter exits, after the results were written
            os.kill(os.getpid(), {int(sig)})
            time.sleep(2.0)
            print("teardown went on after the signal", flush=True)

        atexit.register(late)
        sys.argv = ["qdelay-sitl", "run", "table2/0", "--duration", "0.02", "--out", {str(out)!r}]
        sys.exit(main())
    """)
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=100)
    text = r.stdout + r.stderr
    assert r.returncode == 0, text
    assert "Traceback" not in text and "teardown went on" not in text, text
    assert (out / "results.json").exists()
