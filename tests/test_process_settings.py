"""Each process reads its own table of a SITL config (docs/architecture.md, "Process settings"): the shared
loader keeps [plant] / [gateway] raw, the process's settings module checks every key, the tools check both."""

from __future__ import annotations

from pathlib import Path

import pytest

from gateway.settings import gateway_settings
from plant.settings import plant_settings
from qdelay_sitl.config import sitl as core
from qdelay_sitl.console import settings as tools
from qdelay_sitl.strict import ConfigError

BASE = """
scenario = "table1/0"
[overrides]
duration_s = 1.0
[plant]
log = "OUT/plant.npz"
{plant}
[gateway]
log = "OUT/gateway.npz"
{gateway}
"""


def _config(tmp_path: Path, plant: str = "", gateway: str = "") -> Path:
    p = tmp_path / "sitl.toml"
    p.write_text(BASE.format(plant=plant, gateway=gateway).replace("OUT", str(tmp_path / "out")))
    return p


def test_given_an_unknown_plant_key_then_the_plant_and_the_tools_refuse_it_and_the_gateway_reads_its_own(tmp_path):
    path = _config(tmp_path, plant="watchdog = 0.3")  # a typo of watchdog_s
    cfg, _ = core.load_sitl_config(path)
    assert cfg.plant is None and cfg.tables["plant"]["watchdog"] == 0.3  # kept raw by the shared loader
    with pytest.raises(ConfigError, match=r"plant\.watchdog: unknown key"):
        plant_settings(cfg)
    with pytest.raises(ConfigError, match=r"plant\.watchdog: unknown key"):
        tools.load_sitl_config(path)
    assert gateway_settings(cfg).log == tmp_path / "out" / "gateway.npz"


def test_given_a_bad_gateway_value_then_the_gateway_names_it_and_the_plant_reads_its_own(tmp_path):
    cfg, _ = core.load_sitl_config(_config(tmp_path, gateway="mavlink_links = []"))
    with pytest.raises(ConfigError, match=r"gateway\.mavlink_links: expected at least one link"):
        gateway_settings(cfg)
    assert plant_settings(cfg).watchdog_s == 0.25


def test_given_no_tlog_then_the_gateway_puts_it_beside_the_plant_log(tmp_path):
    cfg, _ = tools.load_sitl_config(_config(tmp_path))
    assert cfg.gateway.mavlink_tlog == tmp_path / "out" / "mavlink.tlog"
    cfg, _ = tools.load_sitl_config(_config(tmp_path, gateway=f'mavlink_tlog = "{tmp_path / "x.tlog"}"'))
    assert cfg.gateway.mavlink_tlog == tmp_path / "x.tlog"
