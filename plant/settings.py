"""The plant process's settings: the ``[plant]`` table of a SITL config (``qdelay_sitl.config.sitl``; keys in
its docstring), every key checked (``ConfigError`` naming ``plant.<key>``).

The shared loader keeps the table raw (``cfg.tables["plant"]``); the plant process, and the tools that start
it (``qdelay_sitl.console.settings``), read it here into ``cfg.plant``."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

from qdelay_sitl.config.process_table import check_session_files, client_auth, endpoints, path_key, section
from qdelay_sitl.config.sitl import SitlConfig
from qdelay_sitl.zenoh_security import ClientAuth


@dataclass(frozen=True)
class PlantSettings:
    zenoh: Path | None
    listen: tuple[str, ...] | None
    connect: tuple[str, ...] | None
    watchdog_s: float  # command watchdog on arrival time, wall clock [s]; own stalls excused (link.Watchdog)
    failsafe: str  # "cut" | "hover"
    resend_s: float  # lockstep: re-send the state after this long without a command [s]
    link_rate_hz: float  # link statistics publication rate (wall clock) [Hz]
    delay_path: str  # "command" | "state" | "both"
    state_delay: dict | None
    log: Path | None
    exit_when_done: bool
    auth: ClientAuth | None = None


def plant_settings(cfg: SitlConfig) -> PlantSettings:
    """``cfg``'s ``[plant]`` table, every key checked.

    Raises:
        ConfigError: naming ``plant.<key>``.
    """
    from qdelay_sitl.delay import profile_from_config

    p, base = section(cfg, "plant"), cfg.base
    plant = PlantSettings(
        zenoh=path_key(p, "zenoh", base, layered=True),
        listen=endpoints(p, "listen"),
        connect=endpoints(p, "connect"),
        watchdog_s=p.number("watchdog_s", 0.25, min=0.0, min_exclusive=True),
        failsafe=p.string("failsafe", "cut", choices=("cut", "hover")),
        resend_s=p.number("resend_s", 0.05, min=0.001),
        link_rate_hz=p.number("link_rate_hz", 10.0, min=0.0, min_exclusive=True, max=1000.0),
        delay_path=p.string("delay_path", "command", choices=("command", "state", "both")),
        state_delay=p.raw("state_delay", None),
        log=path_key(p, "log", Path.cwd()),
        exit_when_done=p.boolean("exit_when_done", True),
        auth=client_auth(p, base),
    )
    if plant.state_delay is not None:
        if not isinstance(plant.state_delay, dict):
            raise p.error("state_delay", "expected a delay profile table")
        profile_from_config(plant.state_delay, base, source=cfg.source, key="plant.state_delay")
    elif plant.delay_path in ("state", "both"):
        raise p.error("state_delay", f"required when delay_path = {plant.delay_path!r}")
    p.done()
    return plant


def with_plant_settings(cfg: SitlConfig) -> SitlConfig:
    """``cfg`` with ``cfg.plant`` read (``plant_settings``)."""
    return replace(cfg, plant=plant_settings(cfg))


def check_plant_files(cfg: SitlConfig) -> None:
    """The files ``cfg.plant`` names exist (``ConfigError`` naming ``plant.<key>``)."""
    check_session_files(cfg.source, "plant", cfg.plant.zenoh, cfg.plant.auth)
