"""What the setpoint reference aims at (pure): the target a setpoint, a command or a flight mode sets, as
data in the flight state (``FlightState.target``), and the reference's motion it is set against.

A setpoint's arrival stores it here (``go_to``, ``fly_velocity``, ``pass_through``, ``set_yaw``); the
commands and modes set targets of their own (``hold_here``, ``land``, ``reset``); the control tick reads
where the reference is heading (``aim_z``, ``hold_point``, ``arrived``, ``landing``) and hands the target to
the shaper (``shaper.shape``), once a tick, which moves the reference towards it. Positions ENU [m],
velocities [m/s], yaw [rad], times [s].

A full (p, v, a) setpoint whose position is more than ``PASSTHROUGH_MAX_JUMP_M`` from the reference is no
continuation of it: it is stored as a position target, flown to shaped.
"""

from __future__ import annotations

import numpy as np

from gateway.mavlink.flight.shaper import ShaperLimits, held_within

PASSTHROUGH_MAX_JUMP_M = 5.0  # a full setpoint farther than this from the reference is shaped, not jumped to


class Target:
    """What the reference aims at (``kind``: a position, a velocity, or a full setpoint passed through; the
    yaw or yaw rate), and the reference's motion so far (``p``, ``v``, ``a``, ``yaw``: where the shaper has got
    to, which a new target is set against). The commands, the modes and a setpoint's arrival set the target
    here (data in the flight state); the control tick's ``shaper.shape`` advances the motion towards it."""

    POSITION, VELOCITY, PASSTHROUGH = "position", "velocity", "passthrough"

    def __init__(self, limits: ShaperLimits, p_enu, yaw_rad: float) -> None:
        self.limits = limits
        self.p = np.array(p_enu, dtype=float)
        self.v = np.zeros(3)
        self.a = np.zeros(3)
        self.yaw = float(yaw_rad)
        self.kind = self.POSITION
        self.p_target = self.p.copy()
        self.v_target = np.zeros(3)
        self.yaw_target = self.yaw
        self.yaw_rate_target: float | None = None
        self.v_down_override: float | None = None
        self.xy_hold: np.ndarray | None = None  # velocity mode: hold this horizontal position (landing)
        self.pt_t0 = 0.0  # passed through: the setpoint's time [s], its (p, v, a) within the limits then
        self.pt = (self.p.copy(), np.zeros(3), np.zeros(3))

    # --- targets
    def reset(self, p_enu, yaw_rad: float, v_enu=None) -> None:
        """Restart at rest (or at ``v_enu``) at ``p_enu``, holding there."""
        self.p = np.array(p_enu, dtype=float)
        self.v = np.zeros(3) if v_enu is None else np.array(v_enu, dtype=float)
        self.a = np.zeros(3)
        self.yaw = self.yaw_target = float(yaw_rad)
        self.hold_here()

    def hold_here(self) -> None:
        """Brake and hold where the reference is now (a smooth stop, not a step back)."""
        self.kind = self.POSITION
        stop = self.stopping_point()
        self.p_target = stop
        self.yaw_rate_target = None
        self.v_down_override = None

    def stopping_point(self) -> np.ndarray:
        """Position target at which the shaper, moving now, comes to rest without reversing [m] (ENU).

        In steady motion the cascade lags its target by ``v / k1``; holding the target there turns the
        motion into the critically damped triple-pole decay (no step in ``a_cmd``, no reversal).
        """
        k1 = self.limits.bandwidth_rad_s / 3.0
        return self.p + self.v / k1 + self.a / (k1 * self.limits.bandwidth_rad_s)

    def go_to(self, p_enu, yaw_rad: float | None = None) -> None:
        """Shape towards a position target [m] (and optionally a yaw target [rad])."""
        self.kind = self.POSITION
        self.p_target = np.array(p_enu, dtype=float)
        if yaw_rad is not None:
            self.yaw_target = float(yaw_rad)
            self.yaw_rate_target = None

    def fly_velocity(
        self, v_enu, yaw_rad: float | None = None, yaw_rate_rad_s: float | None = None, xy_hold=None
    ) -> None:
        """Shape towards a velocity [m/s] (the position reference integrates it); with ``xy_hold`` the
        horizontal part is a position hold there instead (a landing above a point)."""
        self.kind = self.VELOCITY
        self.xy_hold = None if xy_hold is None else np.array(xy_hold[0:2], dtype=float)
        self.v_target = np.array(v_enu, dtype=float)
        self.set_yaw(yaw_rad, yaw_rate_rad_s)

    def pass_through(self, t_s: float, p_enu, v_enu, a_enu, yaw_rad=None, yaw_rate_rad_s=None) -> None:
        """Fly a full (p, v, a) setpoint as is (a = 0 when only p and v are given; v and a held within the
        limits by the shaper); one farther than ``PASSTHROUGH_MAX_JUMP_M`` from the reference is no
        continuation of it and is flown to shaped, as a position target."""
        p = np.array(p_enu, dtype=float)
        if float(np.linalg.norm(p - self.p)) > PASSTHROUGH_MAX_JUMP_M:
            # a finite but absurd position (z = 1e38 from the robustness suite's fuzz, issue 26) used as is
            # was a reference 1e38 m away for a control step: the adaptive law wound k_hat_p up to -3e33,
            # the rotors stopped and the vehicle fell, in Offboard and armed, before the next setpoint came
            self.go_to(p)
            self.set_yaw(yaw_rad, yaw_rate_rad_s)
            return
        self.kind = self.PASSTHROUGH
        self.pt_t0 = t_s
        v = np.array(v_enu, dtype=float)
        a = np.zeros(3) if a_enu is None else np.array(a_enu, dtype=float)
        # v and a held within the limits of now, once at arrival (the shaper flies it as stored)
        self.pt = held_within((p, v, a), self.limits)
        self.set_yaw(yaw_rad, yaw_rate_rad_s)

    def set_yaw(self, yaw_rad: float | None, yaw_rate_rad_s: float | None) -> None:
        """Slew to ``yaw_rad`` [rad], else turn at ``yaw_rate_rad_s`` [rad/s] (None, None: no change)."""
        if yaw_rad is not None:
            self.yaw_target = float(yaw_rad)
            self.yaw_rate_target = None
        elif yaw_rate_rad_s is not None:
            self.yaw_rate_target = float(yaw_rate_rad_s)

    def land(self, xy_enu, speed_m_s: float) -> None:
        """Descend at ``speed_m_s`` [m/s] (also the descent-speed limit) holding ``xy_enu`` [m]."""
        self.fly_velocity([0.0, 0.0, -speed_m_s], xy_hold=xy_enu)
        self.v_down_override = speed_m_s

    @property
    def landing(self) -> bool:
        """True from :meth:`land` until the next target."""
        return self.v_down_override is not None

    @property
    def descending(self) -> bool:
        """True while the landing descent (velocity shaping) is flown."""
        return self.v_down_override is not None and self.kind == self.VELOCITY

    def set_descent_speed(self, speed_m_s: float) -> None:
        """A new landing descent speed [m/s] (live-tuned) while descending."""
        if self.descending:
            self.v_target[2] = -speed_m_s

    def pin_height(self, z_m: float) -> None:
        """Put the reference at height ``z_m`` [m] at rest vertically (a landing reference that waits)."""
        self.p[2] = z_m
        self.v[2] = 0.0
        self.a[2] = 0.0

    def hold_point(self) -> np.ndarray:
        """Where the reference is heading to stop [m] (ENU): the position target, else the stopping point."""
        return self.p_target if self.kind == self.POSITION else self.stopping_point()

    def aim_z(self) -> float:
        """The height the reference aims at [m]: the target's, one second of the velocity ahead, or the
        passed-through setpoint's."""
        if self.kind == self.POSITION:
            return self.p_target[2]
        if self.kind == self.VELOCITY:
            return self.p[2] + self.v_target[2]
        return self.pt[0][2]

    def arrived(self, radius_m: float, speed_m_s: float = 0.2) -> bool:
        """True when the reference is within ``radius_m`` of its position target and slow."""
        return (
            self.kind == self.POSITION
            and float(np.linalg.norm(self.p - self.p_target)) <= radius_m
            and float(np.linalg.norm(self.v)) <= speed_m_s
        )
