"""The gateway process's settings: the ``[gateway]`` table of a SITL config (``qdelay_sitl.config.sitl``; keys
in its docstring), every key checked (``ConfigError`` naming ``gateway.<key>``).

The shared loader keeps the table raw (``cfg.tables["gateway"]``) and reads only ``mavlink`` (``cfg.mavlink``:
the whole flight depends on it); the gateway process, and the tools that start it
(``qdelay_sitl.console.settings``), read the rest here into ``cfg.gateway``. ``mavlink_tlog`` defaults beside
the ``[plant]`` table's ``log`` (the ground truth); a fleet's vehicle takes its system id from
``cfg.mavlink_sysid``."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

from qdelay_sitl.config.process_table import (
    check_session_files,
    client_auth,
    endpoints,
    output_path,
    path_key,
    section,
)
from qdelay_sitl.config.sitl import SitlConfig
from qdelay_sitl.outdir import check_writable
from qdelay_sitl.strict import ConfigError
from qdelay_sitl.zenoh_security import ClientAuth


@dataclass(frozen=True)
class GatewaySettings:
    zenoh: Path | None
    listen: tuple[str, ...] | None
    connect: tuple[str, ...] | None
    log: Path | None
    mavlink: str = "off"  # cfg.mavlink: "px4" | "ardupilot" | "off"
    mavlink_config: Path | None = None
    mavlink_links: tuple[str, ...] | None = None
    mavlink_tlog: Path | None = None
    auth: ClientAuth | None = None
    mavlink_sysid: int | None = None  # a fleet's vehicle i: i + 1 (qdelay_sitl.config.fleet); None: the file's


def gateway_settings(cfg: SitlConfig) -> GatewaySettings:
    """``cfg``'s ``[gateway]`` table, every key checked.

    Raises:
        ConfigError: naming ``gateway.<key>``.
    """
    g, base = section(cfg, "gateway"), cfg.base
    g.raw("mavlink", None)  # read (and checked against the mode) by the shared loader: cfg.mavlink
    mav_links = endpoints(g, "mavlink_links")
    if mav_links is not None and not mav_links:
        raise g.error("mavlink_links", "expected at least one link URL (omit the key for the defaults)")
    if mav_links:  # checked here, so `up` refuses a bad URL before either process starts
        from gateway.mavlink.transport import parse_url

        for i, url in enumerate(mav_links):
            try:
                parse_url(url)
            except ValueError as exc:
                raise g.error(f"mavlink_links[{i}]", str(exc)) from None
    tlog = path_key(g, "mavlink_tlog", Path.cwd())
    plant_log = output_path(cfg, "plant", "log")
    if tlog is None and plant_log is not None:
        tlog = plant_log.parent / "mavlink.tlog"
    gateway = GatewaySettings(
        zenoh=path_key(g, "zenoh", base, layered=True),
        listen=endpoints(g, "listen"),
        connect=endpoints(g, "connect"),
        log=path_key(g, "log", Path.cwd()),
        mavlink=cfg.mavlink,
        mavlink_config=path_key(g, "mavlink_config", base, layered=True),
        mavlink_links=mav_links,
        mavlink_tlog=tlog,
        auth=client_auth(g, base),
        mavlink_sysid=cfg.mavlink_sysid,
    )
    g.done()
    return gateway


def with_gateway_settings(cfg: SitlConfig) -> SitlConfig:
    """``cfg`` with ``cfg.gateway`` read (``gateway_settings``)."""
    return replace(cfg, gateway=gateway_settings(cfg))


def check_gateway_files(cfg: SitlConfig) -> None:
    """The files ``cfg.gateway`` names exist (``ConfigError`` naming ``gateway.<key>``)."""
    gw = cfg.gateway
    check_session_files(cfg.source, "gateway", gw.zenoh, gw.auth)
    if gw.mavlink != "off" and gw.mavlink_config is not None and not gw.mavlink_config.is_file():
        raise ConfigError(cfg.source, "gateway.mavlink_config", f"file not found: {gw.mavlink_config}")


def check_gateway_outputs(cfg: SitlConfig) -> None:
    """Every folder the gateway writes is writable now (``ConfigError`` naming it and the fix): its log (and
    results.json beside it) and the MAVLink .tlog, before anything flies."""
    gw = cfg.gateway
    check_writable(cfg.source, "gateway.log", gw.log)
    if gw.mavlink != "off":
        check_writable(cfg.source, "gateway.mavlink_tlog", gw.mavlink_tlog)
