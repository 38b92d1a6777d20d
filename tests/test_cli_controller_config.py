"""``--controller-config NAME|PATH`` on ``run``, ``fly`` and the process command lines; ``--payload-kg``."""

import argparse
import json
import subprocess
import sys

import pytest

from qdelay_sitl.config.scenarios import CONFIG_DIR, resolve_controller_config
from qdelay_sitl.config.sitl import cli_overrides
from qdelay_sitl.console.settings import load_sitl_config
from qdelay_sitl.strict import ConfigError


def test_given_a_name_then_it_resolves_in_configs_controllers_and_a_path_resolves_as_is(tmp_path):
    assert resolve_controller_config("paper") == (CONFIG_DIR / "controllers" / "paper.toml").resolve()
    own = tmp_path / "mine.toml"
    own.write_text('kind = "adaptive"\n')
    assert resolve_controller_config(str(own)) == own.resolve()


def test_given_an_unknown_name_then_a_clear_error_lists_the_names():
    with pytest.raises(ConfigError, match="robust"):
        resolve_controller_config("no-such-set")


def test_given_controller_config_and_payload_on_a_process_command_line_then_both_reach_the_scenario():
    args = argparse.Namespace(controller_config="paper", payload_kg=0.7)
    cfg, scen = load_sitl_config(CONFIG_DIR / "sitl" / "gcs.toml", extra=cli_overrides(args, "plant"))
    assert scen.controller.source == str(resolve_controller_config("paper"))
    assert scen.payload_kg == 0.7 and scen.vehicle.mass_kg == pytest.approx(1.9)
    assert scen.controller.m_hat_kg == 1.0  # the payload stays unknown to the controller


def test_given_a_negative_payload_then_the_process_config_is_refused():
    with pytest.raises(ConfigError, match="payload"):
        cli_overrides(argparse.Namespace(payload_kg=-1.0), "plant")


@pytest.mark.timeout(300)
def test_given_run_with_the_paper_set_then_it_flies_the_papers_literal_gains(tmp_path):
    out = subprocess.run([sys.executable, "-m", "qdelay_sitl.cli", "run", "table1/0.3", "--duration", "1",
                          "--controller-config", "paper", "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=280)
    assert out.returncode == 0, out.stderr[-2000:]
    doc = json.loads((tmp_path / "results.json").read_text())
    assert len(doc["runs"]) == 1 and doc["runs"][0]["scenario"] == "table1/0.3"
    head = subprocess.run([sys.executable, "-m", "qdelay_sitl.cli", "run", "table1/0.3", "--duration", "1",
                           "--out", str(tmp_path / "h")], capture_output=True, text=True, timeout=280)
    assert head.returncode == 0, head.stderr[-2000:]
    head_doc = json.loads((tmp_path / "h" / "results.json").read_text())
    assert head_doc["runs"][0]["rmse_m"] != doc["runs"][0]["rmse_m"]  # another parameter set flew
    bad = subprocess.run([sys.executable, "-m", "qdelay_sitl.cli", "run", "table1/0.3", "--duration", "1",
                          "--controller-config", "nope", "--out", str(tmp_path / "x")],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "no such controller config" in bad.stderr


@pytest.mark.parametrize("argv, table", [
    (["--delay", "0.4"], {"kind": "constant", "delay_s": 0.4}),
    (["--delay", "variable", "--jitter", "0.01", "--loss", "0.05"],
     {"kind": "paper_variable", "jitter": {"kind": "gaussian", "sigma_s": 0.01}, "loss": {"probability": 0.05}}),
])
def test_given_delay_options_on_up_then_both_processes_fly_that_delay(argv, table):
    from qdelay_sitl.cli import build_parser
    from qdelay_sitl.commands.up import children

    args = build_parser().parse_args(["up", "--payload-kg", "0.7", "--controller-config", "unknown_delay", *argv])
    specs = children(args)
    assert [s.argv[s.argv.index("--delay") + 1] for s in specs if "--delay" in s.argv] == [argv[1]] * 2
    proc = argparse.Namespace(controller_config=None, payload_kg=0.7, delay=argv[1],
                              jitter=float(argv[3]) if "--jitter" in argv else None,
                              loss=float(argv[5]) if "--loss" in argv else None)
    cfg, scen = load_sitl_config(CONFIG_DIR / "sitl" / "gcs.toml", extra=cli_overrides(proc, "plant"))
    assert scen.delay == table and scen.payload_kg == 0.7


def test_given_a_delay_trace_or_a_bad_delay_then_it_is_read_or_refused(tmp_path):
    trace = tmp_path / "t.csv"
    trace.write_text("t,h\n0,0.1\n10,0.5\n")
    proc = argparse.Namespace(delay=str(trace), jitter=None, loss=None)
    _, scen = load_sitl_config(CONFIG_DIR / "sitl" / "gcs.toml", extra=cli_overrides(proc, "plant"))
    assert scen.delay == {"kind": "trace", "path": str(trace.resolve())}
    for bad in (argparse.Namespace(delay="fast", jitter=None, loss=None),
                argparse.Namespace(delay=None, jitter=0.01, loss=None),
                argparse.Namespace(delay="-1", jitter=None, loss=None)):
        with pytest.raises(ConfigError, match="--delay|--jitter"):
            cli_overrides(bad, "plant")
    with pytest.raises(ConfigError, match="probability"):
        load_sitl_config(CONFIG_DIR / "sitl" / "gcs.toml", extra=cli_overrides(
            argparse.Namespace(delay="0.2", jitter=None, loss=1.5), "plant"))
