"""Config lookup (``qdelay_sitl.config.paths``): shipped configs are package data found by name from any
working directory; ``$QDELAY_SITL_CONFIG_DIR`` and ``./configs`` overlay them file by file, in that order;
a TOML of one's own can build on a shipped one by name; and every console script answers a config it
cannot find with exit 2 and the file or name, never a traceback."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from qdelay_sitl.config import paths as config_paths
from qdelay_sitl.config.scenarios import load_scenario, paper_scenario_names
from qdelay_sitl.console.settings import load_sitl_config
from qdelay_sitl.control.params import load_controller_config
from qdelay_sitl.strict import ConfigError

pytestmark = pytest.mark.timeout(120)
SHIPPED = Path(__file__).resolve().parent.parent / "qdelay_sitl" / "configs"
BIN = Path(sys.executable).parent


@pytest.fixture
def elsewhere(tmp_path, monkeypatch):
    """An empty working directory of one's own, no $QDELAY_SITL_CONFIG_DIR."""
    d = tmp_path / "project"
    d.mkdir()
    monkeypatch.chdir(d)
    monkeypatch.delenv(config_paths.ENV_VAR, raising=False)
    return d


def _scenario(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


# ------------------------------------------------------------------------------------------ the shipped set
def test_shipped_configs_are_the_package_data_directory():
    assert config_paths.shipped_dir() == SHIPPED.resolve()


@pytest.mark.parametrize("name", [*paper_scenario_names(), "sitl", "sitl_delay_0.2", "sitl_delay_variable"])
def test_given_no_local_configs_when_a_shipped_scenario_is_named_then_it_loads_from_the_package(elsewhere, name):
    s = load_scenario(name)
    assert s.source.resolve() == SHIPPED / "scenarios" / f"{name}.toml"
    assert s.name == name


@pytest.mark.parametrize("name", ["default", "gcs", "docker", "docker-gcs"])
def test_given_no_local_configs_when_a_shipped_sitl_config_is_named_then_it_loads_with_its_zenoh_files(
        elsewhere, name):
    cfg, _ = load_sitl_config(name)
    assert cfg.source.resolve() == SHIPPED / "sitl" / f"{name}.toml"
    assert cfg.plant.zenoh.is_file() and SHIPPED in cfg.plant.zenoh.resolve().parents
    assert load_sitl_config(None)[0].source.name == "default.toml"


# ------------------------------------------------------------------------------------------ override order
def test_given_env_dir_and_local_configs_when_a_name_is_looked_up_then_env_wins_then_local_then_shipped(
        elsewhere, tmp_path, monkeypatch):
    row = '[delay]\nkind = "constant"\ndelay_s = 0.0\n'
    env = tmp_path / "env-configs"
    _scenario(env / "scenarios" / "table1" / "0.toml", f'include = "../paper_base.toml"\nduration_s = 3.0\n{row}')
    _scenario(elsewhere / "configs" / "scenarios" / "table1" / "0.toml",
              f'include = "../paper_base.toml"\nduration_s = 4.0\n{row}')
    monkeypatch.setenv(config_paths.ENV_VAR, str(env))
    assert load_scenario("table1/0").duration_s == 3.0
    monkeypatch.delenv(config_paths.ENV_VAR)
    assert load_scenario("table1/0").duration_s == 4.0
    shutil.rmtree(elsewhere / "configs")
    assert load_scenario("table1/0").duration_s == 60.0  # the shipped row


def test_given_a_local_base_file_when_a_shipped_row_includes_it_then_the_local_one_counts(elsewhere):
    """Layers overlay file by file: a shipped row's relative ``include`` finds the local paper_base.toml."""
    text = (SHIPPED / "scenarios" / "paper_base.toml").read_text(encoding="utf-8")
    assert "\nduration_s = 60.0" in text, "paper_base no longer sets duration_s: update the test"
    _scenario(elsewhere / "configs" / "scenarios" / "paper_base.toml",
              text.replace("\nduration_s = 60.0", "\nduration_s = 7.0"))
    s = load_scenario("table2/0.2")
    assert s.duration_s == 7.0
    assert s.source.resolve() == SHIPPED / "scenarios" / "table2" / "0.2.toml"
    assert s.controller == load_scenario("table2/0.2").controller  # the rest still the shipped files'


def test_given_a_local_file_when_its_relative_reference_is_not_local_then_the_shipped_file_is_used(elsewhere):
    _scenario(elsewhere / "configs" / "scenarios" / "mine.toml",
              'include = "table2/0.2.toml"\ncontroller = "../controllers/robust.toml"\nduration_s = 2.0\n'
              'model = "nominal"\n')  # table2 rows fly the exact model; this one the controller file
    s = load_scenario("mine")
    assert s.duration_s == 2.0 and s.delay == {"kind": "constant", "delay_s": 0.2}
    assert s.controller == load_controller_config(SHIPPED / "controllers" / "robust.toml")
    assert "mine" in config_paths.names("scenarios") and "table2/0.2" in config_paths.names("scenarios")


def test_given_env_var_not_a_directory_when_looking_up_then_config_error_names_the_variable(
        elsewhere, monkeypatch):
    monkeypatch.setenv(config_paths.ENV_VAR, str(elsewhere / "nope"))
    with pytest.raises(ConfigError, match=r"QDELAY_SITL_CONFIG_DIR=.*nope: <root>: not a directory"):
        load_scenario("table1/0")


# ------------------------------------------------------------------------------------------ own TOML files
def test_given_own_scenario_outside_any_layer_when_it_includes_shipped_names_then_it_loads(elsewhere):
    own = _scenario(elsewhere / "tests" / "windy.toml", """
include = "table2/0.2"          # a shipped scenario by name
controller = "robust"           # a shipped controller by name
vehicle = "paper"               # a shipped vehicle by name
name = "windy"
payload_kg = 0.3
disturbance = "paper"
model = "nominal"               # the controller file's m_hat (table2 rows fly the plant's own model)
""")
    s = load_scenario(str(own))
    base = load_scenario("table2/0.2")
    assert s.name == "windy" and s.payload_kg == 0.3 and s.disturbance == "paper"
    assert s.delay == base.delay and s.trajectory == base.trajectory
    assert s.controller == load_controller_config(SHIPPED / "controllers" / "robust.toml")
    assert s.vehicle.mass_kg == pytest.approx(base.vehicle.mass_kg + 0.3)


@pytest.mark.parametrize("key, value, words", [
    ("include", "table9/0", "no such scenario (names: "),
    ("controller", "fastest", "no such controller (names: "),
    ("vehicle", "heavy.toml", "heavy.toml"),
])
def test_given_own_scenario_naming_a_missing_config_then_the_error_names_file_key_and_value(
        elsewhere, key, value, words):
    base = "" if key == "include" else 'include = "table1/0"\n'
    own = _scenario(elsewhere / "bad.toml", f'{base}{key} = "{value}"\n')
    with pytest.raises(ConfigError) as e:
        load_scenario(str(own))
    assert e.value.file == str(own.resolve()) or e.value.file.endswith("heavy.toml")
    assert words in str(e.value) and value in str(e.value)
    if key != "vehicle":
        assert e.value.key == key


# ------------------------------------------------------------------------------------------ console scripts
def _script(name: str) -> str:
    p = BIN / name
    assert p.is_file(), f"console script {name} not installed in {BIN} (pip install -e '.[test]')"
    return str(p)


CASES = [  # (id, argv, env overrides, local files {path: text}, words that must be in the error)
    ("run-unknown-name", ["qdelay-sitl", "run", "table9/0", "--out", "o"], {}, {},
     ["table9/0", "no such scenario (names: ", "table1/0"]),
    ("run-missing-path", ["qdelay-sitl", "run", "mine.toml", "--out", "o"], {}, {},
     ["mine.toml", "no such scenario (file not found)"]),
    ("reproduce-missing-include", ["qdelay-sitl", "reproduce", "--quick", "--out", "o"], {},
     {"configs/scenarios/table1/0.toml": 'include = "../base_we_forgot.toml"\n'},
     ["configs/scenarios/table1/0.toml", "base_we_forgot.toml", "file not found"]),
    ("reproduce-env-not-a-dir", ["qdelay-sitl", "reproduce", "--quick", "--out", "o"],
     {"QDELAY_SITL_CONFIG_DIR": "/nonexistent/qdelay-configs"}, {},
     ["QDELAY_SITL_CONFIG_DIR=/nonexistent/qdelay-configs", "not a directory"]),
    ("fly-unknown-name", ["qdelay-sitl", "fly", "table9/0", "--out", "o"], {}, {}, ["table9/0", "no such scenario"]),
    ("up-unknown-config", ["qdelay-sitl", "up", "--config", "gsc"], {}, {},
     ["gsc", "no such SITL config (names: ", "gcs"]),
    ("up-unknown-scenario", ["qdelay-sitl", "up", "--scenario", "stil"], {}, {}, ["stil", "no such scenario"]),
    ("router-missing-file", ["qdelay-sitl", "router", "--config", "router.json5"], {}, {},
     ["router.json5", "not found"]),
    ("plant-unknown-config", ["qdelay-plant", "--config", "defualt"], {}, {}, ["defualt", "no such SITL config"]),
    ("gateway-unknown-scenario", ["qdelay-gateway", "--scenario", "table9/0"], {}, {},
     ["table9/0", "no such scenario"]),
]


@pytest.mark.parametrize("argv, env, files, words", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_given_a_config_that_cannot_be_found_when_a_console_script_starts_then_exit_2_naming_it(
        tmp_path, argv, env, files, words):
    import os

    cwd = tmp_path / "project"
    cwd.mkdir()
    for rel, text in files.items():
        _scenario(cwd / rel, text)
    full_env = {k: v for k, v in os.environ.items() if k != config_paths.ENV_VAR} | env
    r = subprocess.run([_script(argv[0]), *argv[1:]], cwd=cwd, env=full_env, capture_output=True, text=True,
                       timeout=60)
    text = r.stdout + r.stderr
    assert r.returncode == 2, text
    assert "Traceback" not in text, text
    for w in words:
        assert w in text, f"{w!r} not in:\n{text}"
    assert not (cwd / "o").exists(), "a failed start wrote output"
    assert "started plant" not in text and "opening zenoh session" not in text, "something started"
