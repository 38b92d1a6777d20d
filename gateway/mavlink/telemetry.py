"""Telemetry messages built from one backend snapshot (pure: snapshot + flight state -> messages).

All NED/FRD values come from ``frames.py``. Motor outputs: SERVO_OUTPUT_RAW maps rotor speed
[0, rotor_max] linearly to [1000, 2000] us; ACTUATOR_OUTPUT_STATUS carries the rotor speeds in rad/s
(rotor order of ``qdelay_sitl.model.airframe``: front, left, back, right). NAMED_VALUE_FLOAT: ``k_hat_p``,
``k_hat_q`` (eqs 15, 27) and ``link_delay`` [s].
"""

from __future__ import annotations

import math
import time

import numpy as np

from gateway.mavlink import frames
from gateway.mavlink.backend import BackendSnapshot
from gateway.mavlink.flight import FlightManager
from gateway.mavlink.modes import Identity
from gateway.mavlink.transport import mavlink as ml

M = ml
SENSORS = (
    M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | M.MAV_SYS_STATUS_SENSOR_GPS
    | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | M.MAV_SYS_STATUS_AHRS
    | M.MAV_SYS_STATUS_SENSOR_BATTERY
    | M.MAV_SYS_STATUS_PREARM_CHECK
)
STATE_SENSORS = (
    M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | M.MAV_SYS_STATUS_SENSOR_GPS
    | M.MAV_SYS_STATUS_AHRS
)
BATTERY_V = 16.2  # a 4S pack, constant: the simulation has no battery model (our choice)

# Stream names accepted in configs and their message ids
STREAMS = {
    "HEARTBEAT": 0,
    "SYS_STATUS": 1,
    "SYSTEM_TIME": 2,
    "GPS_RAW_INT": 24,
    "ATTITUDE": 30,
    "ATTITUDE_QUATERNION": 31,
    "LOCAL_POSITION_NED": 32,
    "GLOBAL_POSITION_INT": 33,
    "SERVO_OUTPUT_RAW": 36,
    "MISSION_CURRENT": 42,
    "GPS_GLOBAL_ORIGIN": 49,
    "VFR_HUD": 74,
    "BATTERY_STATUS": 147,
    "HOME_POSITION": 242,
    "EXTENDED_SYS_STATE": 245,
    "NAMED_VALUE_FLOAT": 251,
    "ODOMETRY": 331,
    "ACTUATOR_OUTPUT_STATUS": 375,
}

# Legacy REQUEST_DATA_STREAM groups (ArduPilot's grouping) -> message ids
DATA_STREAM_GROUPS = {
    1: (24, 331),  # RAW_SENSORS
    2: (1, 24, 42, 245, 147),  # EXTENDED_STATUS
    3: (36,),  # RC_CHANNELS (servo outputs)
    4: (375,),  # RAW_CONTROLLER
    6: (32, 33),  # POSITION
    10: (30, 31),  # EXTRA1
    11: (74, 251),  # EXTRA2
    12: (147, 242, 49),  # EXTRA3
}


class Telemetry:
    """Per-tick cache of the converted state; ``build(msg_id)`` returns the messages for an id."""

    def __init__(
        self,
        snap: BackendSnapshot | None,
        fm: FlightManager,
        geo: frames.GeoReference,
        identity: Identity,
        boot_s: float,
        now_s: float,
        healthy: bool,
        custom_mode: int,
    ) -> None:
        self.snap, self.fm, self.geo, self.identity = snap, fm, geo, identity
        self.time_boot_ms = int(max(0.0, now_s - boot_s) * 1000) & 0xFFFFFFFF
        self.time_usec = int(max(0.0, now_s - boot_s) * 1e6)
        self.healthy = healthy
        self.custom_mode = custom_mode
        x = snap.x if snap is not None else None
        self.have = x is not None and bool(np.all(np.isfinite(x)))
        if self.have:
            self.p_ned = frames.ned_from_enu(x[0:3])
            self.v_ned = frames.ned_from_enu(x[3:6])
            self.q_ned = frames.quat_ned_frd_from_enu_flu(x[6:10])
            self.w_frd = frames.frd_from_flu(x[10:13])
            self.rpy = frames.euler_from_quat(self.q_ned)
            self.lat, self.lon, self.alt = geo.global_from_enu(x[0:3])
        self.home_lat, self.home_lon, self.home_alt = geo.global_from_enu(fm.home_enu)

    def build(self, msg_id: int) -> list:
        fn = _BUILDERS.get(msg_id)
        if fn is None:
            return []
        if msg_id in _NEEDS_STATE and not self.have:
            return []
        out = fn(self)
        return out if isinstance(out, list) else [out]

    @staticmethod
    def supports(msg_id: int) -> bool:
        return msg_id in _BUILDERS


def _deg7(v: float) -> int:
    return int(round(v * 1e7))


def heartbeat(t: Telemetry):
    fm = t.fm
    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if fm.armed:
        base |= M.MAV_MODE_FLAG_SAFETY_ARMED
    base |= M.MAV_MODE_FLAG_STABILIZE_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED | M.MAV_MODE_FLAG_AUTO_ENABLED
    if not t.healthy and fm.armed:
        status = M.MAV_STATE_CRITICAL
    elif fm.armed:
        status = M.MAV_STATE_ACTIVE
    else:
        status = M.MAV_STATE_STANDBY
    autopilot = M.MAV_AUTOPILOT_PX4 if t.identity == Identity.PX4 else M.MAV_AUTOPILOT_ARDUPILOTMEGA
    return M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, autopilot, base, t.custom_mode, status, 3)


def sys_status(t: Telemetry):
    health = SENSORS
    if not (t.have and t.healthy):
        health &= ~STATE_SENSORS
    if not t.healthy or not t.have:
        health &= ~M.MAV_SYS_STATUS_PREARM_CHECK
    return M.MAVLink_sys_status_message(SENSORS, SENSORS, health, 100, int(BATTERY_V * 1000), -1, 90, 0, 0, 0, 0, 0, 0)


def system_time(t: Telemetry):
    return M.MAVLink_system_time_message(int(time.time() * 1e6), t.time_boot_ms)


def gps_raw_int(t: Telemetry):
    v = t.v_ned
    cog = int(round(math.degrees(math.atan2(v[1], v[0])) % 360 * 100)) % 36000
    return M.MAVLink_gps_raw_int_message(
        t.time_usec,
        M.GPS_FIX_TYPE_3D_FIX,
        _deg7(t.lat),
        _deg7(t.lon),
        int(round(t.alt * 1000)),
        80,
        120,
        int(round(math.hypot(v[0], v[1]) * 100)),
        cog,
        14,
        int(round(t.alt * 1000)),
        300,
        500,
        100,
        0,
        0,
    )


def attitude(t: Telemetry):
    r, p, y = t.rpy
    return M.MAVLink_attitude_message(t.time_boot_ms, r, p, y, *t.w_frd)


def attitude_quaternion(t: Telemetry):
    q = t.q_ned
    return M.MAVLink_attitude_quaternion_message(t.time_boot_ms, q[0], q[1], q[2], q[3], *t.w_frd, [0.0] * 4)


def local_position_ned(t: Telemetry):
    return M.MAVLink_local_position_ned_message(t.time_boot_ms, *t.p_ned, *t.v_ned)


def global_position_int(t: Telemetry):
    v = t.v_ned
    hdg = int(round(math.degrees(t.rpy[2]) % 360 * 100)) % 36000
    rel = t.alt - t.home_alt
    return M.MAVLink_global_position_int_message(
        t.time_boot_ms,
        _deg7(t.lat),
        _deg7(t.lon),
        int(round(t.alt * 1000)),
        int(round(rel * 1000)),
        int(round(v[0] * 100)),
        int(round(v[1] * 100)),
        int(round(v[2] * 100)),
        hdg,
    )


def _rotors(t: Telemetry) -> np.ndarray:
    if t.snap is None or not t.fm.armed:
        return np.zeros(4)
    r = np.nan_to_num(np.asarray(t.snap.rotor_rad_s, dtype=float), nan=0.0)
    return r


def servo_output_raw(t: Telemetry):
    r = _rotors(t)
    top = t.snap.rotor_max_rad_s if t.snap is not None else 1.0
    pwm = [int(round(1000 + 1000 * min(1.0, max(0.0, w / top)))) if t.fm.armed else 900 for w in r]
    return M.MAVLink_servo_output_raw_message(t.time_usec & 0xFFFFFFFF, 0, *pwm, 0, 0, 0, 0, *([0] * 8))


def actuator_output_status(t: Telemetry):
    r = _rotors(t)
    return M.MAVLink_actuator_output_status_message(t.time_usec, 0b1111, [float(w) for w in r] + [0.0] * 28)


def mission_current(t: Telemetry):
    fm = t.fm
    total = len(fm.mission)
    seq = min(fm.mission_seq, max(0, total - 1))
    return M.MAVLink_mission_current_message(seq, total, 0, 0)


def gps_global_origin(t: Telemetry):
    g = t.geo
    return M.MAVLink_gps_global_origin_message(
        _deg7(g.lat_deg), _deg7(g.lon_deg), int(round(g.alt_m * 1000)), t.time_usec
    )


def vfr_hud(t: Telemetry):
    v = t.v_ned
    hdg = int(round(math.degrees(t.rpy[2]))) % 360
    r = _rotors(t)
    top = t.snap.rotor_max_rad_s if t.snap is not None else 1.0
    throttle = int(round(100 * float(np.mean(r)) / top)) if top > 0 else 0
    gs = math.hypot(v[0], v[1])
    return M.MAVLink_vfr_hud_message(gs, gs, hdg, throttle, t.alt, -v[2])


def battery_status(t: Telemetry):
    cells = [int(BATTERY_V / 4 * 1000)] * 4 + [65535] * 6
    return M.MAVLink_battery_status_message(
        0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 2500, cells, -1, -1, -1, 90, 0, 0, [0] * 4, 0, 0
    )


def home_position(t: Telemetry):
    h = frames.ned_from_enu(t.fm.home_enu)
    return M.MAVLink_home_position_message(
        _deg7(t.home_lat),
        _deg7(t.home_lon),
        int(round(t.home_alt * 1000)),
        float(h[0]),
        float(h[1]),
        float(h[2]),
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        t.time_usec,
    )


def extended_sys_state(t: Telemetry):
    return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, int(t.fm.landed_state))


def named_value_float(t: Telemetry):
    s = t.snap
    kp, kq = s.k_hat if s is not None else (0.0, 0.0)
    delay = s.link_delay_s if s is not None else math.nan
    return [
        M.MAVLink_named_value_float_message(t.time_boot_ms, b"k_hat_p", float(kp)),
        M.MAVLink_named_value_float_message(t.time_boot_ms, b"k_hat_q", float(kq)),
        M.MAVLink_named_value_float_message(t.time_boot_ms, b"link_delay", float(delay)),
    ]


def odometry(t: Telemetry):
    r_ned_frd = frames.quat_to_matrix(t.q_ned)
    v_frd = r_ned_frd.T @ t.v_ned  # child frame BODY_FRD: velocity in body axes
    return M.MAVLink_odometry_message(
        t.time_usec,
        M.MAV_FRAME_LOCAL_NED,
        M.MAV_FRAME_BODY_FRD,
        *t.p_ned,
        list(t.q_ned),
        *v_frd,
        *t.w_frd,
        [math.nan] + [0.0] * 20,
        [math.nan] + [0.0] * 20,
        0,
        M.MAV_ESTIMATOR_TYPE_NAIVE,
        100,
    )


_BUILDERS = {
    0: heartbeat,
    1: sys_status,
    2: system_time,
    24: gps_raw_int,
    30: attitude,
    31: attitude_quaternion,
    32: local_position_ned,
    33: global_position_int,
    36: servo_output_raw,
    42: mission_current,
    49: gps_global_origin,
    74: vfr_hud,
    147: battery_status,
    242: home_position,
    245: extended_sys_state,
    251: named_value_float,
    331: odometry,
    375: actuator_output_status,
}
_NEEDS_STATE = {24, 30, 31, 32, 33, 74, 331}
