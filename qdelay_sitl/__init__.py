"""qdelay-sitl: shared model, wire format, delay profiles, trajectories, metrics, config and drivers.

Frames: ENU world (x east, y north, z up) and FLU body (x forward, y left, z up) everywhere inside;
NED/FRD appear only at the MAVLink boundary (``gateway.mavlink.frames``). SI units throughout.
"""


def __getattr__(name: str) -> str:
    """``__version__``, read when first asked for (PEP 562): importing the package stays cheap, so a console
    script is inside its own ``main`` (and its Ctrl-C handling) within milliseconds of starting."""
    if name != "__version__":
        raise AttributeError(f"module 'qdelay_sitl' has no attribute {name!r}")
    from importlib import metadata

    try:  # one version, pyproject.toml's, as the installed distribution's metadata carries it
        version = metadata.version("qdelay-sitl")
    except metadata.PackageNotFoundError:  # imported from a source tree that was never installed
        version = "0+unknown"
    globals()["__version__"] = version
    return version
