"""Setpoint shaper: smooth (p_d, v_d, a_d, yaw_d) for the controller from sparse MAVLink setpoints (pure).

The paper's Assumption 2 asks for a smooth, feasible desired trajectory; a ground station sends a
bare position (a "go to", a step) or a velocity. The paper leaves open how to get there; we chose a
cascade whose linear part is a triple pole at ``-c`` (``c`` = ``bandwidth_rad_s``)::

    v_cmd = sat_v(min(k1 |e|, sqrt(2 b a_max |e|)) e/|e|)   e = p_t - p, k1 = c / 3, b = 0.6
                                         (velocity mode: v_cmd = sat_v(v_t))
    a_cmd = sat_a(k2 (v_cmd - v))        k2 = c
    da/dt = k3 (a_cmd - a)               k3 = 3 c       (jerk bounded by 2 k3 a_max)
    dv/dt = a,  dp/dt = v

so ``s^3 + k3 s^2 + k3 k2 s + k3 k2 k1 = (s + c)^3``: no overshoot in the linear region, ``a`` is
continuous (bounded jerk), ``v`` and ``a`` stay within the limits (``a`` is a first-order lag of a
saturated signal; ``v`` may exceed its limit by the ~0.5 % overshoot of the inner loop, damping 0.87).
Horizontal limits act on the norm of the horizontal vector, vertical ones separately (up / down).

Full (p, v, a) setpoints are passed through, v and a saturated at the limits (extrapolated at constant
acceleration until the next one, at most ``hold_extrapolation_s``); the shaper state follows them so that a later switch
to shaping is continuous. One whose position is more than ``PASSTHROUGH_MAX_JUMP_M`` from the reference is
no continuation of it: it is flown to shaped, as a position target. Yaw slews to its target at no more
than ``yaw_rate_max_rad_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gateway.mavlink.frames import wrap_pi

MAX_SUBSTEP_S = 0.005
BRAKE_MARGIN = 0.6  # fraction of the acceleration limit planned for braking
PASSTHROUGH_MAX_JUMP_M = 5.0  # a full setpoint farther than this from the reference is shaped, not jumped to


@dataclass(frozen=True)
class ShaperLimits:
    """Shaping limits (SI). Attributes: horizontal / up / down speed [m/s], horizontal / vertical
    acceleration [m/s^2], bandwidth c [rad/s], yaw rate [rad/s], extrapolation horizon [s]."""

    v_xy_max_m_s: float = 3.0
    v_up_max_m_s: float = 2.0
    v_down_max_m_s: float = 1.0
    a_xy_max_m_s2: float = 2.0
    a_z_max_m_s2: float = 2.0
    bandwidth_rad_s: float = 2.0
    # 0.3 rad/s: the paper controller's yaw loop (K = I) lags ~1 s; a 90 deg turn at 1 rad/s while
    # translating made the vehicle diverge in our runs, at 0.2-0.3 rad/s it tracks (errors < 0.7 m)
    yaw_rate_max_rad_s: float = 0.3
    hold_extrapolation_s: float = 0.5


def _sat_xy(v: np.ndarray, vmax: float) -> None:
    n = math.hypot(v[0], v[1])
    if n > vmax:
        v[0] *= vmax / n
        v[1] *= vmax / n


class SetpointShaper:
    """Stateful shaper; :meth:`step` advances it to a time and returns the reference there."""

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
        self._pt_t0 = 0.0
        self._pt = (self.p.copy(), np.zeros(3), np.zeros(3))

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
        """Use a full (p, v, a) setpoint as is (a = 0 when only p and v are given); one farther than
        ``PASSTHROUGH_MAX_JUMP_M`` from the reference is no continuation of it and is flown to shaped."""
        p = np.array(p_enu, dtype=float)
        if float(np.linalg.norm(p - self.p)) > PASSTHROUGH_MAX_JUMP_M:
            # a finite but absurd position (z = 1e38 from the robustness suite's fuzz, issue 26) used as is
            # was a reference 1e38 m away for a control step: the adaptive law wound k_hat_p up to -3e33,
            # the rotors stopped and the vehicle fell, in Offboard and armed, before the next setpoint came
            self.go_to(p)
            self.set_yaw(yaw_rad, yaw_rate_rad_s)
            return
        self.kind = self.PASSTHROUGH
        self._pt_t0 = t_s
        lim = self.limits
        v = np.array(v_enu, dtype=float)
        a = np.zeros(3) if a_enu is None else np.array(a_enu, dtype=float)
        # within the speed / acceleration limits (as PX4 constrains offboard setpoints): a finite but
        # absurd feedforward (1e38 m/s) would otherwise fly as is and be extrapolated into the position
        _sat_xy(v, lim.v_xy_max_m_s)
        v[2] = min(lim.v_up_max_m_s, max(-lim.v_down_max_m_s, v[2]))
        _sat_xy(a, lim.a_xy_max_m_s2)
        a[2] = min(lim.a_z_max_m_s2, max(-lim.a_z_max_m_s2, a[2]))
        self._pt = (p, v, a)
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
        return self._pt[0][2]

    def arrived(self, radius_m: float, speed_m_s: float = 0.2) -> bool:
        """True when the reference is within ``radius_m`` of its position target and slow."""
        return (
            self.kind == self.POSITION
            and float(np.linalg.norm(self.p - self.p_target)) <= radius_m
            and float(np.linalg.norm(self.v)) <= speed_m_s
        )

    # --- integration
    def step(self, t_s: float, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """Advance by ``dt_s`` [s] (sub-stepped at <= 5 ms) to time ``t_s``; returns (p, v, a, yaw)."""
        dt_s = max(0.0, min(dt_s, 0.5))
        if self.kind == self.PASSTHROUGH:
            p0, v0, a0 = self._pt
            tau = min(max(0.0, t_s - self._pt_t0), self.limits.hold_extrapolation_s)
            self.p = p0 + v0 * tau + 0.5 * a0 * tau * tau
            self.v = v0 + a0 * tau
            self.a = a0.copy()
            self._step_yaw(dt_s)
        else:
            n = max(1, math.ceil(dt_s / MAX_SUBSTEP_S))
            h = dt_s / n
            for _ in range(n):
                self._substep(h)
                self._step_yaw(h)
        return self.p.copy(), self.v.copy(), self.a.copy(), wrap_pi(self.yaw)

    def _substep(self, h: float) -> None:
        lim = self.limits
        c = lim.bandwidth_rad_s
        k1, k2, k3 = c / 3.0, c, 3.0 * c
        if self.kind == self.POSITION:
            e = self.p_target - self.p
            v_cmd = k1 * e
            # braking-limited speed sqrt(2 a d) (with margin for the acceleration lag): no overshoot
            # when the speed limit is reached far from the target
            exy = math.hypot(e[0], e[1])
            vb = math.sqrt(2.0 * BRAKE_MARGIN * lim.a_xy_max_m_s2 * exy)
            if k1 * exy > vb:
                v_cmd[0:2] *= vb / (k1 * exy)
            vbz = math.sqrt(2.0 * BRAKE_MARGIN * lim.a_z_max_m_s2 * abs(e[2]))
            if abs(v_cmd[2]) > vbz:
                v_cmd[2] = math.copysign(vbz, e[2])
        else:
            v_cmd = self.v_target.copy()
            if self.xy_hold is not None:
                v_cmd[0:2] = k1 * (self.xy_hold - self.p[0:2])
        _sat_xy(v_cmd, lim.v_xy_max_m_s)
        down = lim.v_down_max_m_s if self.v_down_override is None else self.v_down_override
        v_cmd[2] = min(lim.v_up_max_m_s, max(-down, v_cmd[2]))
        a_cmd = k2 * (v_cmd - self.v)
        _sat_xy(a_cmd, lim.a_xy_max_m_s2)
        a_cmd[2] = min(lim.a_z_max_m_s2, max(-lim.a_z_max_m_s2, a_cmd[2]))
        # exact first-order lag of a towards a_cmd over h, then exact integration of v and p
        blend = 1.0 - math.exp(-k3 * h)
        a_new = self.a + blend * (a_cmd - self.a)
        self.p = self.p + self.v * h + (self.a + a_new) * (h * h / 4.0)
        self.v = self.v + 0.5 * (self.a + a_new) * h
        self.a = a_new

    def _step_yaw(self, h: float) -> None:
        rmax = self.limits.yaw_rate_max_rad_s
        if self.yaw_rate_target is not None:
            rate = max(-rmax, min(rmax, self.yaw_rate_target))
            self.yaw = wrap_pi(self.yaw + rate * h)
            self.yaw_target = self.yaw
            return
        err = wrap_pi(self.yaw_target - self.yaw)
        step = max(-rmax * h, min(rmax * h, err))
        self.yaw = wrap_pi(self.yaw + step)
