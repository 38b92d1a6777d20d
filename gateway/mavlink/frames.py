"""The one place where MAVLink's NED/FRD conventions meet our ENU/FLU ones (pure functions, SI units).

Inside the stack the world frame is ENU (x east, y north, z up) and the body frame FLU (x forward,
y left, z up); MAVLink uses NED world (x north, y east, z down) and FRD body (x forward, y right,
z down). Quaternions are (w, x, y, z), Hamilton, rotating body vectors into the world frame.

Both axis swaps are involutions: ``ned_from_enu(ned_from_enu(v)) == v``; we still give each direction
its own name so call sites say what they mean.

Local <-> global: :class:`GeoReference` maps ENU metres about a home (lat, lon, alt) to geodetic
coordinates, either on the WGS-84 ellipsoid through ECEF (exact local tangent plane, default) or by
the flat-earth equirectangular approximation PX4's ``map_projection`` is close to. Altitudes are
treated as AMSL and the geoid is not modelled (AMSL = ellipsoidal height here): our choice, a
simulated vehicle has no geoid to disagree with.
"""

from __future__ import annotations

import math

import numpy as np

from qdelay_sitl.model import rotations

# Rotation taking ENU vectors to NED vectors (a 180 deg turn about the (1, 1, 0)/sqrt(2) axis).
_S = math.sqrt(0.5)
Q_NED_ENU = np.array([0.0, _S, _S, 0.0])
# Rotation taking FRD body vectors to FLU body vectors (a 180 deg turn about body x).
Q_FLU_FRD = np.array([0.0, 1.0, 0.0, 0.0])

WGS84_A_M = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)


def ned_from_enu(v_enu) -> np.ndarray:
    """ENU vector (position, velocity, acceleration) -> NED: (e, n, u) -> (n, e, -u)."""
    v = np.asarray(v_enu, dtype=float)
    return np.array([v[1], v[0], -v[2]])


def enu_from_ned(v_ned) -> np.ndarray:
    """NED vector -> ENU: (n, e, d) -> (e, n, -d)."""
    v = np.asarray(v_ned, dtype=float)
    return np.array([v[1], v[0], -v[2]])


def frd_from_flu(v_flu) -> np.ndarray:
    """FLU body vector (body rates, body velocity) -> FRD: (f, l, u) -> (f, -l, -u)."""
    v = np.asarray(v_flu, dtype=float)
    return np.array([v[0], -v[1], -v[2]])


def flu_from_frd(v_frd) -> np.ndarray:
    """FRD body vector -> FLU: (f, r, d) -> (f, -r, -d)."""
    v = np.asarray(v_frd, dtype=float)
    return np.array([v[0], -v[1], -v[2]])


def quat_mul(a, b) -> np.ndarray:
    """Hamilton product ``a (x) b`` of (w, x, y, z) quaternions."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def _canonical(q: np.ndarray) -> np.ndarray:
    """Unit quaternion with w >= 0 (q and -q are the same rotation)."""
    q = q / math.sqrt(float(q @ q))
    return -q if q[0] < 0.0 else q


def quat_ned_frd_from_enu_flu(q_enu_flu) -> np.ndarray:
    """Attitude FLU->ENU -> attitude FRD->NED: ``R_ned_frd = R_ned_enu R_enu_flu R_flu_frd``."""
    return _canonical(quat_mul(quat_mul(Q_NED_ENU, np.asarray(q_enu_flu, dtype=float)), Q_FLU_FRD))


def quat_enu_flu_from_ned_frd(q_ned_frd) -> np.ndarray:
    """Attitude FRD->NED -> attitude FLU->ENU (inverse of :func:`quat_ned_frd_from_enu_flu`).

    Both constant rotations are 180 deg turns, so each is its own inverse (up to sign).
    """
    return _canonical(quat_mul(quat_mul(Q_NED_ENU, np.asarray(q_ned_frd, dtype=float)), Q_FLU_FRD))


# The model's own functions, run as plain Python (``py_func``: the same source, no numba compile or
# cache load at the MAVLink edge's first call).
_quat_to_matrix = rotations.quat_to_matrix.py_func
_euler_zyx_from_matrix = rotations.euler_zyx_from_matrix.py_func


def quat_to_matrix(q) -> np.ndarray:
    """Unit quaternion (w, x, y, z) -> rotation matrix (body -> world): ``rotations.quat_to_matrix``."""
    return _quat_to_matrix(np.asarray(q, dtype=np.float64))


def euler_from_quat(q) -> tuple[float, float, float]:
    """Z-Y-X Euler angles (roll, pitch, yaw) [rad] of a body->world quaternion: the model's
    ``rotations.quat_to_euler_zyx`` (its two functions, run as plain Python). No frame conversion here:
    the angles are those of the frame pair ``q`` rotates between, so the FRD->NED quaternion of
    :func:`quat_ned_frd_from_enu_flu` gives MAVLink's ATTITUDE angles (yaw from north, clockwise)."""
    roll, pitch, yaw = _euler_zyx_from_matrix(quat_to_matrix(q))
    return float(roll), float(pitch), float(yaw)


def quat_from_euler(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Z-Y-X Euler angles [rad] -> unit quaternion (w, x, y, z)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return _canonical(
        np.array(
            [
                cr * cp * cy + sr * sp * sy,
                sr * cp * cy - cr * sp * sy,
                cr * sp * cy + sr * cp * sy,
                cr * cp * sy - sr * sp * cy,
            ]
        )
    )


def wrap_pi(a: float) -> float:
    """Angle wrapped to [-pi, pi) [rad]."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def yaw_ned_from_enu(yaw_enu_rad: float) -> float:
    """Heading: ENU yaw (from east, counter-clockwise) -> NED yaw (from north, clockwise) [rad]."""
    return wrap_pi(math.pi / 2.0 - yaw_enu_rad)


def yaw_enu_from_ned(yaw_ned_rad: float) -> float:
    """Heading: NED yaw -> ENU yaw [rad] (the same reflection; its own inverse)."""
    return wrap_pi(math.pi / 2.0 - yaw_ned_rad)


def yaw_rate_ned_from_enu(rate_enu_rad_s: float) -> float:
    """Yaw rate about world up -> about world down [rad/s]."""
    return -rate_enu_rad_s


def yaw_rate_enu_from_ned(rate_ned_rad_s: float) -> float:
    """Yaw rate about world down -> about world up [rad/s]."""
    return -rate_ned_rad_s


def rotate_yaw_enu(v_enu, yaw_enu_rad: float) -> np.ndarray:
    """Rotate a heading-aligned vector (x forward, y left, z up) by the ENU yaw into ENU.

    Used for MAVLink's BODY_NED / BODY_OFFSET_NED setpoints, whose horizontal axes turn with the
    vehicle heading (not its roll and pitch), as ArduPilot and PX4 apply them.
    """
    v = np.asarray(v_enu, dtype=float)
    c, s = math.cos(yaw_enu_rad), math.sin(yaw_enu_rad)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])


class GeoReference:
    """Local ENU metres about a home point <-> geodetic (lat, lon [deg], alt AMSL [m]).

    Args:
        lat_deg, lon_deg, alt_m: the origin (home / GPS_GLOBAL_ORIGIN).
        method: ``"wgs84"`` (ECEF-based local tangent plane on the WGS-84 ellipsoid) or ``"flat"``
            (equirectangular: north = R_N dlat, east = R_E cos(lat0) dlon, up = dalt, with the
            ellipsoid's radii of curvature at the origin).
    """

    def __init__(self, lat_deg: float, lon_deg: float, alt_m: float, method: str = "wgs84") -> None:
        for name, v in (("lat_deg", lat_deg), ("lon_deg", lon_deg), ("alt_m", alt_m)):
            if not math.isfinite(v):
                raise ValueError(f"{name} must be finite, got {v}")
        if not -89.0 <= lat_deg <= 89.0:
            raise ValueError(f"lat_deg must be within [-89, 89] (no poles), got {lat_deg}")
        if not -180.0 <= lon_deg <= 180.0:
            raise ValueError(f"lon_deg must be within [-180, 180], got {lon_deg}")
        if method not in ("wgs84", "flat"):
            raise ValueError(f"method must be 'wgs84' or 'flat', got {method!r}")
        self.lat_deg, self.lon_deg, self.alt_m = float(lat_deg), float(lon_deg), float(alt_m)
        self.method = method
        lat, lon = math.radians(lat_deg), math.radians(lon_deg)
        sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
        # rows: east, north, up unit vectors in ECEF
        self._r_enu_ecef = np.array([[-so, co, 0.0], [-sl * co, -sl * so, cl], [cl * co, cl * so, sl]])
        self._origin_ecef = _ecef_from_geodetic(lat, lon, alt_m)
        n = WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * sl * sl)  # prime vertical radius
        self._r_north_m = n * (1.0 - WGS84_E2) / (1.0 - WGS84_E2 * sl * sl) + alt_m  # meridional radius
        self._r_east_m = (n + alt_m) * cl

    def global_from_enu(self, p_enu) -> tuple[float, float, float]:
        """ENU position [m] -> (lat [deg], lon [deg], alt AMSL [m])."""
        p = np.asarray(p_enu, dtype=float)
        if self.method == "flat":
            return (
                self.lat_deg + math.degrees(p[1] / self._r_north_m),
                _wrap_lon(self.lon_deg + math.degrees(p[0] / self._r_east_m)),
                self.alt_m + float(p[2]),
            )
        ecef = self._origin_ecef + self._r_enu_ecef.T @ p
        lat, lon, alt = _geodetic_from_ecef(ecef)
        return math.degrees(lat), math.degrees(lon), alt

    def enu_from_global(self, lat_deg: float, lon_deg: float, alt_m: float) -> np.ndarray:
        """(lat [deg], lon [deg], alt AMSL [m]) -> ENU position [m] about the origin."""
        if self.method == "flat":
            dlon = _wrap_lon(lon_deg - self.lon_deg)
            return np.array(
                [
                    math.radians(dlon) * self._r_east_m,
                    math.radians(lat_deg - self.lat_deg) * self._r_north_m,
                    alt_m - self.alt_m,
                ]
            )
        ecef = _ecef_from_geodetic(math.radians(lat_deg), math.radians(lon_deg), alt_m)
        return self._r_enu_ecef @ (ecef - self._origin_ecef)


def _wrap_lon(lon_deg: float) -> float:
    return (lon_deg + 180.0) % 360.0 - 180.0


def _ecef_from_geodetic(lat_rad: float, lon_rad: float, alt_m: float) -> np.ndarray:
    sl, cl = math.sin(lat_rad), math.cos(lat_rad)
    n = WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * sl * sl)
    return np.array(
        [
            (n + alt_m) * cl * math.cos(lon_rad),
            (n + alt_m) * cl * math.sin(lon_rad),
            (n * (1.0 - WGS84_E2) + alt_m) * sl,
        ]
    )


def _geodetic_from_ecef(ecef: np.ndarray) -> tuple[float, float, float]:
    """ECEF [m] -> (lat [rad], lon [rad], ellipsoidal height [m]); fixed-point iteration on latitude,
    converged to < 1e-12 rad within a few steps for points near the surface."""
    x, y, z = (float(c) for c in ecef)
    lon = math.atan2(y, x)
    r = math.hypot(x, y)
    lat = math.atan2(z, r * (1.0 - WGS84_E2))
    alt = 0.0
    for _ in range(8):
        sl = math.sin(lat)
        n = WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * sl * sl)
        alt = r / math.cos(lat) - n
        new_lat = math.atan2(z, r * (1.0 - WGS84_E2 * n / (n + alt)))
        if abs(new_lat - lat) < 1e-13:
            lat = new_lat
            break
        lat = new_lat
    sl = math.sin(lat)
    n = WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * sl * sl)
    alt = r / math.cos(lat) - n
    return lat, lon, alt
