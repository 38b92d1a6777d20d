"""Zenoh key expressions of one vehicle (issue 3).

``qdelay/<vehicle>/state``         plant -> gateway, wire ``STATE``
``qdelay/<vehicle>/motors``        gateway -> plant, wire ``ROTOR`` (split = "full")
``qdelay/<vehicle>/outer``         gateway -> plant, wire ``OUTER`` (split = "outer")
``qdelay/<vehicle>/alive/<role>``  liveliness token of each process (role: plant, gateway)
``qdelay/<vehicle>/link``          plant -> anyone, wire ``LINK`` statistics
``qdelay/<vehicle>/delay/set``     anyone -> plant: a new delay profile as TOML text (changes it live)
``qdelay/<vehicle>/onboard/config``  gateway -> plant, wire ``ONBOARD_CONFIG`` (split = "outer")
``qdelay/<vehicle>/onboard/status``  plant -> gateway, wire ``ONBOARD_STATUS`` (split = "outer")
``qdelay/<vehicle>/lockstep/local``  queryable of the gateway: its local lockstep socket (``local_link.py``)
"""

from __future__ import annotations

import re

_VEHICLE_RE = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")
ROLES = ("plant", "gateway")


def check_vehicle(vehicle: str) -> str:
    """Return ``vehicle`` if usable as one key chunk (letters, digits, ``_``, ``-``), else ValueError."""
    if not isinstance(vehicle, str) or not _VEHICLE_RE.match(vehicle):
        raise ValueError(f"vehicle id {vehicle!r} must be 1-64 characters of [A-Za-z0-9_-]")
    return vehicle


def base(vehicle: str) -> str:
    return f"qdelay/{check_vehicle(vehicle)}"


def state(vehicle: str) -> str:
    return f"{base(vehicle)}/state"


def motors(vehicle: str) -> str:
    return f"{base(vehicle)}/motors"


def outer(vehicle: str) -> str:
    return f"{base(vehicle)}/outer"


def command(vehicle: str, split: str) -> str:
    """Command key for ``split`` (``"full"``: motors, ``"outer"``: outer)."""
    if split == "full":
        return motors(vehicle)
    if split == "outer":
        return outer(vehicle)
    raise ValueError(f"split must be 'full' or 'outer', got {split!r}")


def alive(vehicle: str, role: str) -> str:
    if role not in ROLES:
        raise ValueError(f"role must be one of {ROLES}, got {role!r}")
    return f"{base(vehicle)}/alive/{role}"


def link(vehicle: str) -> str:
    return f"{base(vehicle)}/link"


def delay_set(vehicle: str) -> str:
    return f"{base(vehicle)}/delay/set"


def onboard_config(vehicle: str) -> str:
    return f"{base(vehicle)}/onboard/config"


def onboard_status(vehicle: str) -> str:
    return f"{base(vehicle)}/onboard/status"


def lockstep_local(vehicle: str) -> str:
    return f"{base(vehicle)}/lockstep/local"
