"""Latency-injection tests for users' CI: a pytest plugin (``qdelay_sitl.testing.plugin``, registered as
the ``pytest11`` entry point ``qdelay_sitl``) with ``sitl`` / ``sitl_factory`` fixtures that fly plant and
gateway as real processes with an injected delay, and the helpers those tests use.

Names are imported on first use, so the plugin costs nothing in a pytest run that uses no fixture of it.
"""

from __future__ import annotations

import importlib

_WHERE = {
    "Sitl": "handle", "SitlError": "handle", "SitlOptions": "options", "CommandedPath": "tracking",
    "TrackingReport": "tracking", "Truth": "truth", "FleetSitl": "fleet", "FleetVehicle": "fleet",
}
__all__ = sorted(_WHERE)


def __getattr__(name: str):
    if name in _WHERE:
        return getattr(importlib.import_module(f"qdelay_sitl.testing.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'qdelay_sitl.testing' has no attribute {name!r}")
