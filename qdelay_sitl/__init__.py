"""qdelay-sitl: shared model, wire format, delay profiles, trajectories, metrics, config and drivers.

Frames: ENU world (x east, y north, z up) and FLU body (x forward, y left, z up) everywhere inside;
NED/FRD appear only at the MAVLink boundary (``gateway.mavlink.frames``). SI units throughout.
"""

from importlib import metadata as _metadata

try:  # one version, pyproject.toml's, as the installed distribution's metadata carries it
    __version__ = _metadata.version("qdelay-sitl")
except _metadata.PackageNotFoundError:  # imported from a source tree that was never installed
    __version__ = "0+unknown"
