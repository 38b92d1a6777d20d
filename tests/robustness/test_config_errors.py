"""Config errors fail at start: the real console scripts ``qdelay-plant --config``, ``qdelay-gateway --config``
and ``qdelay-sitl run`` exit non-zero before doing anything, with a message naming the file and the key.
Cases: missing file, unknown key, wrong type, out-of-range value (in the SITL config and in the scenario
it points at)."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest
from _proc_helpers import REPO, loopback_config

from ._rob import write_scenario

pytestmark = pytest.mark.timeout(30)
BIN = Path(sys.executable).parent


def _script(name: str) -> str:
    p = BIN / name
    assert p.is_file(), f"console script {name} not installed in {BIN} (pip install -e '.[test]')"
    return str(p)


# (case, where the error is, SITL-config / scenario edit, key that must be named, words of the message)
SITL_CASES = [
    ("unknown_key", "sitl", {"plant": {"watchdg_s": 0.1}}, "plant.watchdg_s", "unknown key"),
    ("wrong_type", "sitl", {"plant": {"watchdog_s": "fast"}}, "plant.watchdog_s", "expected a number"),
    ("out_of_range", "sitl", {"plant": {"watchdog_s": -1.0}}, "plant.watchdog_s", "must be >"),
    ("gateway_wrong_type", "sitl", {"gateway": {"listen": "tcp/127.0.0.1:1"}}, "gateway.listen",
     "expected a list"),
    ("scenario_out_of_range", "scenario", {"loss": {"probability": 1.5}}, "delay.loss.probability",
     "must be <= 1"),
    ("scenario_unknown_key", "scenario", {"jiter": {"kind": "uniform", "width_s": 0.01}}, "delay.jiter",
     "unknown key"),
]


def _broken_sitl(tmp_path: Path, where: str, edit: dict) -> tuple[Path, Path]:
    """A SITL config (and its scenario) with one error; returns (config, the file that holds the error)."""
    delay = {"kind": "constant", "delay_s": 0.0, **(edit if where == "scenario" else {})}
    scen = write_scenario(tmp_path, delay, duration_s=1.0)
    plant = dict(edit.get("plant", {})) if where == "sitl" else {}
    gateway = dict(edit.get("gateway", {})) if where == "sitl" else {}
    cfg = loopback_config(tmp_path, "rob_cfg", {}, plant=plant, gateway=gateway, scenario=scen)
    return cfg, (cfg if where == "sitl" else scen)


def _run(argv: list[str], cwd: Path) -> tuple[int, str, float]:
    t0 = time.monotonic()
    r = subprocess.run(argv, capture_output=True, text=True, timeout=25, cwd=cwd)
    return r.returncode, r.stdout + r.stderr, time.monotonic() - t0


def _assert_fails_naming(code: int, text: str, file: Path, key: str | None, words: str) -> None:
    assert code != 0, text
    assert "Traceback" not in text, text  # a clear message, not a crash
    assert str(file) in text, f"file {file} not named:\n{text}"
    if key is not None:
        assert f": {key}:" in text, f"key {key} not named:\n{text}"
    assert words in text, text


@pytest.mark.parametrize("prog", ["qdelay-plant", "qdelay-gateway"])
@pytest.mark.parametrize("case,where,edit,key,words", SITL_CASES, ids=[c[0] for c in SITL_CASES])
def test_given_broken_sitl_config_when_process_starts_then_fails_at_start_naming_file_and_key(
        tmp_path, prog, case, where, edit, key, words, record):
    cfg, holder = _broken_sitl(tmp_path, where, edit)
    code, text, wall = _run([_script(prog), "--config", str(cfg)], tmp_path)
    print(f"{prog} {case}: exit {code} in {wall:.2f} s: {text.strip().splitlines()[-1]}")
    _assert_fails_naming(code, text, holder, key, words)
    assert code == 2  # the documented exit code of a bad configuration
    assert "opening zenoh session" not in text and not (tmp_path / "plant.npz").exists()  # nothing started
    record("config_error", program=prog, case=case, exit_code=code, message=text.strip().splitlines()[-1])


@pytest.mark.parametrize("prog", ["qdelay-plant", "qdelay-gateway"])
def test_given_missing_config_file_when_process_starts_then_fails_naming_the_file(tmp_path, prog, record):
    missing = tmp_path / "nope.toml"
    code, text, _ = _run([_script(prog), "--config", str(missing)], tmp_path)
    _assert_fails_naming(code, text, missing, None, "file not found")
    assert code == 2
    record("config_error", program=prog, case="missing_file", exit_code=code,
           message=text.strip().splitlines()[-1])


RUN_CASES = [
    ("missing_file", None, None, "no such scenario"),
    ("unknown_key", "duraton_s = 5.0", "duraton_s", "unknown key"),
    ("wrong_type", 'duration_s = "long"', "duration_s", "expected a number"),
    ("out_of_range", "[metrics]\ndivergence_bound_m = -1.0", "metrics.divergence_bound_m", "must be >"),
]


@pytest.mark.parametrize("case,extra,key,words", RUN_CASES, ids=[c[0] for c in RUN_CASES])
def test_given_broken_scenario_when_sitl_run_then_fails_at_start_naming_file_and_key(
        tmp_path, case, extra, key, words, record):
    scen = tmp_path / "broken.toml"
    if extra is not None:
        base = REPO / "qdelay_sitl" / "configs" / "scenarios" / "paper_base.toml"
        scen.write_text(f'include = "{base}"\n{extra}\n')
    out = tmp_path / "out"
    code, text, wall = _run([_script("qdelay-sitl"), "run", str(scen), "--out", str(out)], tmp_path)
    print(f"qdelay-sitl run {case}: exit {code} in {wall:.2f} s: {text.strip().splitlines()[-1]}")
    _assert_fails_naming(code, text, scen, key, words)
    assert not out.exists()  # nothing written
    record("config_error", program="qdelay-sitl run", case=case, exit_code=code,
           message=text.strip().splitlines()[-1])
