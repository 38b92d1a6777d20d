"""The one closed-loop step, shared by the batched runner (``qdelay_sitl.sim.runner``) and the plant
process's core (``plant.core.PlantCore``), so that a lockstep flight over Zenoh equals the in-process run
by construction: both sides call these functions, not copies of them. The controller's half is
``qdelay_sitl.control.step``; this module is the plant's half.

Control step k (t_k = k * control_dt): the command applied is the newest one arrived by t_k, held
(zero-order hold). ``plant_steps`` is the plant step: it turns the held command into rotor speeds
(``held_rotor_command``: where the delay acts decides how), integrates physics steps with those speeds
held and returns where the state lies against the divergence bound around the reference
(``bound_verdict``); ``left_bound_at`` and ``log_sample_index`` are what both make of the verdicts and
when both log (steps 5-6). The runner flies one control step as ``plant_steps(tick=True, j 0..substeps)``; so
does the plant process in lockstep, and in realtime, where the delay line is read at every physics step,
as one ``plant_steps`` a physics step, ``tick`` saying whether the command is turned into rotor speeds
again first. What a caller does with a verdict is its own: the runner flies on past the bound (to tell
"left the bound" from "diverged"), the plant process stops there.

Where the delay acts (``delay_on`` / ``split`` / the kernel's code) has its one encoding in
``qdelay_sitl.delay.site``.
"""

from __future__ import annotations

import math

import numpy as np

from qdelay_sitl.config.scenarios import Scenario, controller_airframe
from qdelay_sitl.control.laws import attitude_loop
from qdelay_sitl.control.params import ControllerConfig
from qdelay_sitl.delay.site import DELAY_ON_CODES, MOTORS_DELAYED
from qdelay_sitl.jit import kernel
from qdelay_sitl.model.airframe import vehicle_mixer
from qdelay_sitl.model.dynamics import Disturbance, PlantParams, hover_state, plant_step
from qdelay_sitl.trajectories import reference_grid


@kernel
def held_rotor_command(
    code: int, cp: np.ndarray, cs: np.ndarray, x: np.ndarray, held: np.ndarray, out: np.ndarray
) -> None:
    """Rotor speeds [rad/s] into ``out`` (4,) for the held command ``held`` (4,): the rotor speeds
    themselves (code 0), or (code 1) the attitude loop (16)-(27) and mixer (4) of controller row ``cp``
    / state ``cs`` run on the current state ``x`` with the held (tau_p [N], psi_d [rad])."""
    if code == MOTORS_DELAYED:
        out[:] = held
    else:
        out[:] = attitude_loop(cp, cs, x, held[0:3], held[3])


#: A distance to the reference beyond this many divergence bounds is "blown up" (``bound_verdict``).
BLOWUP_FACTOR = 5.0
#: ``bound_verdict``'s answers: within the bound, out of it, out of ``BLOWUP_FACTOR`` bounds, non-finite.
IN_BOUND, LEFT_BOUND, BLOWN_UP, NON_FINITE = 0, 1, 2, 3


@kernel
def bound_verdict(x: np.ndarray, ref_p: np.ndarray, bound_m: float) -> int:
    """Where the position of state ``x`` (13,) lies against the divergence bound ``bound_m`` [m] around
    ``ref_p`` (3,) [m]: ``IN_BOUND``, ``LEFT_BOUND``, ``BLOWN_UP`` (beyond ``BLOWUP_FACTOR`` bounds) or
    ``NON_FINITE`` (the state went non-finite)."""
    err = 0.0
    for i in range(3):
        err += (x[i] - ref_p[i]) ** 2
    err = math.sqrt(err)
    if err <= bound_m:
        return IN_BOUND
    if err <= BLOWUP_FACTOR * bound_m:
        return LEFT_BOUND
    return BLOWN_UP if math.isfinite(err) else NON_FINITE


@kernel
def left_bound_at(stopped_at: int, k: int, verdict: int, divergence_stops: bool) -> int:
    """The control step where the flight left its bound, after step ``k``'s ``verdict`` (``bound_verdict``):
    ``k`` at the first verdict out of the bound, else ``stopped_at`` as it was (-1: not yet). With
    ``divergence_stops`` False (a session a ground station flies) only a non-finite state counts. What
    follows is the caller's: the runner flies on past it, the plant process stops there."""
    if stopped_at < 0 and verdict != IN_BOUND and (divergence_stops or verdict == NON_FINITE):
        return k
    return stopped_at


@kernel
def log_sample_index(k: int, log_every: int) -> int:
    """The log sample control step ``k`` writes after its plant step: ``k // log_every`` every ``log_every``
    steps, else -1. A sample holds the state while the flight is within its bound (``left_bound_at`` still
    -1) and NaN (an index -1) after it left it: both loops log so."""
    return k // log_every if k % log_every == 0 else -1


@kernel
def plant_steps(
    code: int, tick: bool, cp: np.ndarray, cs: np.ndarray, x: np.ndarray, rotor: np.ndarray,
    held: np.ndarray, rotor_cmd: np.ndarray, k: int, j0: int, j1: int, substeps: int, dt: float,
    pp: PlantParams, n: int, ref_p_k: np.ndarray, bound_m: float,
) -> int:
    """The plant step: physics steps ``j0``..``j1`` (of ``substeps``) of control step ``k`` for vehicle
    ``n`` of ``pp``. With ``tick`` the held command ``held`` (4,) becomes the rotor command ``rotor_cmd``
    (4,) [rad/s] first (``held_rotor_command``, code and controller row ``cp`` / state ``cs`` as there);
    then each physics step (RK4, ``plant_step``) at time ``k * substeps * dt + j * dt`` [s] with
    ``rotor_cmd`` held; ``x`` (13,) and ``rotor`` (4,) in/out. Returns the ``bound_verdict`` of the state
    afterwards against ``ref_p_k`` and ``bound_m`` [m]."""
    if tick:
        held_rotor_command(code, cp, cs, x, held, rotor_cmd)
    t = k * substeps * dt
    for j in range(j0, j1):
        plant_step(x, rotor, rotor_cmd, t + j * dt, dt, pp, n)
    return bound_verdict(x, ref_p_k, bound_m)


def scenario_disturbance(s: Scenario) -> Disturbance:
    """The external disturbance the scenario names ("paper": the paper's, at its phase; else none)."""
    return Disturbance.paper(s.disturbance_phase_rad) if s.disturbance == "paper" else Disturbance()


def initial_state(
    scenario: Scenario,
    *,
    ref_p0_enu_m: np.ndarray | None = None,
    ref_v0_enu_m_s: np.ndarray | None = None,
) -> np.ndarray:
    """Initial state x0 (13,) of a run: level at the initial yaw, at the configured position or the
    reference's start position [m], moving with the configured velocity or the reference's start
    velocity [m/s] (so a run starts on its trajectory).

    ``ref_p0_enu_m`` / ``ref_v0_enu_m_s``: the reference at t = 0 when the caller has it already;
    otherwise it is taken from ``reference_grid`` (vectorised evaluation, so the first sample is
    bit-identical).
    """
    s = scenario
    if ref_p0_enu_m is None or ref_v0_enu_m_s is None:
        _, ref_p, ref_v, _, _ = reference_grid(s)
        ref_p0_enu_m, ref_v0_enu_m_s = ref_p[0], ref_v[0]
    p0 = s.initial_position_enu_m if s.initial_position_enu_m is not None else tuple(ref_p0_enu_m)
    x0 = hover_state(p0, s.initial_yaw_rad)
    x0[3:6] = s.initial_velocity_enu_m_s if s.initial_velocity_enu_m_s is not None else ref_v0_enu_m_s
    return x0


def initial_hold(scenario: Scenario, controller_cfg: ControllerConfig, delay_on: str) -> np.ndarray:
    """Command held before the first one arrives: the controller's trim (thrust m_hat g, level, zero
    torques; the paper leaves this open). ``delay_on = "all"``: (4,) rotor speeds [rad/s] through the
    inverse mixer (4); ``"position"``: (tau_p = (0, 0, m_hat g) [N], psi_d = initial yaw [rad])."""
    s = scenario
    code = DELAY_ON_CODES[delay_on]
    vn = controller_airframe(s)
    trim = np.array([controller_cfg.m_hat_kg * vn.gravity_m_s2, 0.0, 0.0, 0.0])
    if code == MOTORS_DELAYED:
        return np.sqrt(np.clip(np.linalg.inv(vehicle_mixer(vn)) @ trim, 0.0, None))
    return np.array([0.0, 0.0, trim[0], s.initial_yaw_rad])
