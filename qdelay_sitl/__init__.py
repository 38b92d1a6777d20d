"""qdelay-sitl: shared model, wire format, delay profiles, trajectories, metrics, config and drivers.

Frames: ENU world (x east, y north, z up) and FLU body (x forward, y left, z up) everywhere inside;
NED/FRD appear only at the MAVLink boundary (``gateway.mavlink.frames``). SI units throughout.
"""

__version__ = "0.1.0"
