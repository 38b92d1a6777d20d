"""MAVLink vehicle configuration (``configs/mavlink/*.toml``), strict: unknown keys, wrong types and
out-of-range values raise ``ConfigError`` naming file and key.

::

    identity = "px4"                     # px4 | ardupilot
    sysid = 1                            # vehicle system id (autopilot is component 1)
    links = ["udpout:127.0.0.1:14550", "udpout:127.0.0.1:14540"]
    state_timeout_s = 0.25               # state older than this is stale (pre-arm, failsafe)
    [home]                               # local ENU origin = GPS_GLOBAL_ORIGIN
    lat_deg = 47.397742
    lon_deg = 8.545594
    alt_m = 488.0                        # AMSL [m]
    method = "wgs84"                     # wgs84 | flat
    [signing]
    key_hex = ""                         # 64 hex digits (32-byte key); empty: signing off
    required = false                     # true: unsigned / wrong-key messages are dropped and counted
    [tlog]
    path = ""                            # .tlog file; empty: no recording
    [rates_hz]                           # default stream rates per link [Hz]; 0 = off
    ATTITUDE = 10.0
    [params]                             # initial parameter values by name (validated like PARAM_SET)
    MIS_TAKEOFF_ALT = 2.5
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from gateway.mavlink.modes import Identity
from gateway.mavlink.telemetry import STREAMS
from gateway.mavlink.transport import parse_url
from qdelay_sitl.strict import ConfigError, Section, load_toml

DEFAULT_RATES_HZ = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 1.0,
    "SYSTEM_TIME": 0.5,
    "GPS_RAW_INT": 2.0,
    "ATTITUDE": 10.0,
    "ATTITUDE_QUATERNION": 10.0,
    "LOCAL_POSITION_NED": 10.0,
    "GLOBAL_POSITION_INT": 5.0,
    "SERVO_OUTPUT_RAW": 2.0,
    "MISSION_CURRENT": 1.0,
    "GPS_GLOBAL_ORIGIN": 0.2,
    "VFR_HUD": 4.0,
    "BATTERY_STATUS": 0.5,
    "HOME_POSITION": 0.5,
    "EXTENDED_SYS_STATE": 1.0,
    "NAMED_VALUE_FLOAT": 2.0,
    "ODOMETRY": 10.0,
    "ACTUATOR_OUTPUT_STATUS": 2.0,
}


@dataclass
class MavlinkConfig:
    """See the module docstring. ``rates_hz`` maps stream names of ``telemetry.STREAMS`` to Hz."""

    identity: Identity = Identity.PX4
    sysid: int = 1
    links: tuple[str, ...] = ("udpout:127.0.0.1:14550", "udpout:127.0.0.1:14540")
    state_timeout_s: float = 0.25
    home_lat_deg: float = 47.397742
    home_lon_deg: float = 8.545594
    home_alt_m: float = 488.0
    geo_method: str = "wgs84"
    signing_key: bytes | None = None
    signing_required: bool = False
    tlog_path: str | None = None
    rates_hz: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_RATES_HZ))
    params: dict[str, float] = field(default_factory=dict)
    source: str = "<defaults>"


def config_from_dict(data: dict, file: str | Path = "<config>") -> MavlinkConfig:
    """Parse a MAVLink config table; raises ``ConfigError``."""
    sec = Section(data, file)
    cfg = MavlinkConfig(source=str(file))
    cfg.identity = Identity(sec.string("identity", "px4", choices=("px4", "ardupilot")))
    cfg.sysid = sec.integer("sysid", 1, min=1, max=254)
    links = sec.raw("links", list(cfg.links))
    if not isinstance(links, list) or not links or not all(isinstance(u, str) for u in links):
        raise sec.error("links", f"expected a non-empty list of link URLs, got {links!r}")
    for i, u in enumerate(links):
        try:
            parse_url(u)
        except ValueError as exc:
            raise sec.error(f"links[{i}]", str(exc)) from None
    cfg.links = tuple(links)
    cfg.state_timeout_s = sec.number("state_timeout_s", 0.25, min=0.01, max=10.0)
    home = sec.table("home")
    cfg.home_lat_deg = home.number("lat_deg", cfg.home_lat_deg, min=-89.0, max=89.0)
    cfg.home_lon_deg = home.number("lon_deg", cfg.home_lon_deg, min=-180.0, max=180.0)
    cfg.home_alt_m = home.number("alt_m", cfg.home_alt_m, min=-500.0, max=9000.0)
    cfg.geo_method = home.string("method", "wgs84", choices=("wgs84", "flat"))
    home.done()
    sig = sec.table("signing")
    key_hex = sig.string("key_hex", "")
    cfg.signing_required = sig.boolean("required", False)
    if key_hex:
        try:
            key = bytes.fromhex(key_hex)
        except ValueError:
            raise sig.error("key_hex", "must be hexadecimal") from None
        if len(key) != 32:
            raise sig.error("key_hex", f"must be 64 hex digits (32 bytes), got {len(key)} bytes")
        cfg.signing_key = key
    elif cfg.signing_required:
        raise sig.error("required", "signing required but no key_hex given")
    sig.done()
    tl = sec.table("tlog")
    path = tl.string("path", "")
    cfg.tlog_path = path or None
    tl.done()
    rates = sec.table("rates_hz")
    for name in list(rates.data):
        if name not in STREAMS:
            raise rates.error(name, f"unknown stream (known: {', '.join(STREAMS)})")
        cfg.rates_hz[name] = rates.number(name, min=0.0, max=500.0)
    rates.done()
    params = sec.table("params")
    for name in list(params.data):
        cfg.params[name] = params.number(name)
    params.done()
    sec.done()
    return cfg


def load_config(path: str | Path) -> MavlinkConfig:
    """Read ``configs/mavlink/<name>.toml``."""
    return config_from_dict(load_toml(path), path)


__all__ = ["ConfigError", "MavlinkConfig", "config_from_dict", "load_config", "DEFAULT_RATES_HZ"]
