"""SITL configs as the tools that start both processes need them (``up``'s pre-flight check, ``fly``, the
testing kit, ``docker/warm_kernels.py``): the shared loader's result (``qdelay_sitl.config.sitl`` /
``qdelay_sitl.config.fleet``) with both process tables read by their own packages (``cfg.plant``,
``cfg.gateway``), so a bad key of either is one ``ConfigError`` before anything starts."""

from __future__ import annotations

from pathlib import Path

from gateway.settings import check_gateway_files, with_gateway_settings
from plant.settings import check_plant_files, with_plant_settings
from qdelay_sitl.config import fleet as _fleet
from qdelay_sitl.config import sitl as _sitl
from qdelay_sitl.config.sitl import SitlConfig


def with_settings(cfg: SitlConfig) -> SitlConfig:
    """``cfg`` with ``cfg.plant`` and ``cfg.gateway`` read (``ConfigError`` naming ``plant.<key>`` /
    ``gateway.<key>``)."""
    return with_gateway_settings(with_plant_settings(cfg))


def load_sitl_config(path: str | Path | None = None, **kwargs) -> tuple[SitlConfig, object]:
    """``qdelay_sitl.config.sitl.load_sitl_config`` with both process tables read (``with_settings``)."""
    cfg, scen = _sitl.load_sitl_config(path, **kwargs)
    return with_settings(cfg), scen


def load_fleet(config: str | Path | None = None, vehicles: int | None = None, **kwargs) -> list:
    """``qdelay_sitl.config.fleet.load_fleet`` with both process tables of every vehicle read."""
    return [(with_settings(cfg), scen) for cfg, scen in _fleet.load_fleet(config, vehicles, **kwargs)]


def check_no_conflict(cfg: SitlConfig) -> None:
    """The files both process tables name exist (``ConfigError`` naming the key)."""
    check_plant_files(cfg)
    check_gateway_files(cfg)
