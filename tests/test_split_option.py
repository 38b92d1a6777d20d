"""``--split full|outer`` (issue 22): where the injected delay acts, asked for on the command line of ``up``,
``fly`` and the processes. It overrides the scenario's ``delay_on``; where that changes the placement and no
controller is named, the split's own controller flies (the scenario's was tuned for the other placement); a
SITL config that pins the other placement is one clear error naming its key, before anything starts."""

from __future__ import annotations

import argparse
import json
import subprocess
from pathlib import Path

import pytest
from _proc_helpers import PY, REPO, loopback_config

from qdelay_sitl.config.paths import config_file
from qdelay_sitl.config.sitl import load_sitl_config
from qdelay_sitl.control.params import load_controller_config
from qdelay_sitl.delay.site import SPLIT_CONTROLLER
from qdelay_sitl.strict import ConfigError

SITL_SCENARIO = REPO / "qdelay_sitl" / "configs" / "scenarios" / "sitl.toml"


def _gcs(tmp: Path, **top) -> Path:
    return loopback_config(tmp, "uav1", {"sim": {"control_dt_s": 0.004}}, scenario=str(SITL_SCENARIO),
                           mode="realtime", **top)


def _told(scen) -> str:
    return Path(scen.controller.source).stem


def test_given_split_full_and_no_controller_then_the_motor_commands_are_delayed_and_the_full_split_controller_flies(
        tmp_path):
    cfg, scen = load_sitl_config(_gcs(tmp_path), split="full")
    assert cfg.split == "full" and scen.delay_on == "all"
    assert _told(scen) == SPLIT_CONTROLLER["full"] == "measured_full"
    assert scen.controller == load_controller_config(config_file("controllers/measured_full.toml"))
    assert scen.controller.delay_info == "measured"
    plain, plain_scen = load_sitl_config(_gcs(tmp_path))  # without --split: the scenario's outer split
    assert plain.split == "outer" and plain_scen.delay_on == "position" and _told(plain_scen) == "unknown_delay"


def test_given_split_full_and_a_named_controller_then_that_controller_flies(tmp_path):
    ctrl = str(config_file("controllers/unknown_delay_full.toml"))
    cfg, scen = load_sitl_config(_gcs(tmp_path), split="full", extra={"overrides": {"controller": ctrl}})
    assert scen.delay_on == "all" and _told(scen) == "unknown_delay_full" and scen.controller.delay_info == "bound"


def test_given_a_scenario_already_on_the_asked_split_then_its_own_controller_is_kept(tmp_path):
    scen_path = tmp_path / "mine.toml"
    scen_path.write_text(f'include = "{SITL_SCENARIO}"\nname = "mine"\ndelay_on = "all"\n'
                         f'controller = "{config_file("controllers/robust.toml")}"\n')
    cfg, scen = load_sitl_config(loopback_config(tmp_path, "uav1", {}, scenario=str(scen_path), mode="realtime"),
                                 split="full")
    assert cfg.split == "full" and scen.delay_on == "all" and _told(scen) == "robust"


@pytest.mark.parametrize(("top", "overrides", "key"), [
    ({"split": "outer"}, {}, "split"),
    ({}, {"delay_on": "position"}, "overrides.delay_on"),
])
def test_given_a_sitl_config_pinning_the_other_split_then_split_full_is_an_error_naming_its_key(
        tmp_path, top, overrides, key):
    path = loopback_config(tmp_path, "uav1", overrides, scenario=str(SITL_SCENARIO), mode="realtime", **top)
    with pytest.raises(ConfigError) as e:
        load_sitl_config(path, split="full")
    assert e.value.key == key and "--split full" in str(e.value)


def test_given_up_split_full_with_a_config_pinning_outer_then_it_exits_2_naming_the_key_and_starts_nothing(
        tmp_path):
    path = _gcs(tmp_path, split="outer")
    r = subprocess.run([PY, "-m", "qdelay_sitl.cli", "up", "--config", str(path), "--split", "full"],
                       capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "split" in r.stderr and "--split full" in r.stderr and "started" not in r.stdout + r.stderr


def test_given_fly_split_full_then_the_written_sitl_config_flies_the_motor_path_with_the_full_split_controller(
        tmp_path):
    from qdelay_sitl.commands.fly import derived_config
    from qdelay_sitl.strict import load_toml

    args = argparse.Namespace(config=None, name="table2/0.2", mode="lockstep", controller=None, duration=2.0,
                              control_dt=None, controller_config=None, payload_kg=None, delay=None, jitter=None,
                              loss=None, split="full")
    written = load_toml(derived_config(args, tmp_path))
    assert written["split"] == "full" and written["overrides"]["delay_on"] == "all"
    assert Path(written["overrides"]["controller"]).name == "measured_full.toml"
    cfg, scen = load_sitl_config(tmp_path / "sitl.toml")  # as the processes read it: no --split needed
    assert cfg.split == "full" and scen.delay_on == "all" and _told(scen) == "measured_full"


def test_given_fly_split_full_then_both_processes_fly_the_motor_path_and_say_what_the_controller_was_told(tmp_path):
    out = tmp_path / "out"
    r = subprocess.run([PY, "-m", "qdelay_sitl.cli", "fly", "table2/0.2", "--split", "full", "--duration", "2",
                        "--out", str(out), "--no-plots"], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "split full, gains measured_full.toml (told: measured)" in r.stderr, r.stderr[-3000:]
    assert "(measured_full.toml, told: measured) lockstep split=full" in r.stdout, r.stdout
    (run,) = json.loads((out / "results.json").read_text())["runs"]
    assert run["delay_on"] == "all" and not run["diverged"]


def test_given_up_split_full_for_a_fleet_then_both_processes_get_it_and_every_vehicle_flies_the_full_split(tmp_path):
    from qdelay_sitl.cli import build_parser
    from qdelay_sitl.commands.up import check_configs, children
    from qdelay_sitl.console.settings import load_fleet

    args = build_parser("up").parse_args(["up", "--config", str(_gcs(tmp_path)), "--vehicles", "4", "--split", "full",
                                          "--delay", "0.2"])
    specs = children(args)
    for spec in specs:
        if spec.name in ("plant", "gateway"):
            assert spec.argv[spec.argv.index("--split") + 1] == "full", spec.argv
    check_configs(specs)  # as up checks them before starting anything
    fleet = load_fleet(_gcs(tmp_path), 4, split="full")
    assert [c.vehicle_id for c, _ in fleet] == ["uav1", "uav2", "uav3", "uav4"]
    assert all(c.split == "full" and s.delay_on == "all" and _told(s) == "measured_full" for c, s in fleet)
