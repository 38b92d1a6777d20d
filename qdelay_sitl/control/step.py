"""The controller's half of a control step, written once (numba kernels): the batched runner
(``sim/runner.py``) calls them per run and step, ``api.Controller`` per state sample (and through it
``gateway/core.py::GatewayCore`` and the kit's in-process backend), so that no caller chooses a law of
its own.

A step is two calls, because the reference is wanted at the horizon the echo gives:

1. ``tell_echo(code, cp, cs, told_s) -> d``: the delay echo the controller is told [s] (negative: the
   link echoes, none of its commands took effect yet; NaN: ignored) goes to the predictor of the
   placement (``code``, ``delay/site.py``: 0 the motor commands are delayed, the full split, fed to
   ``motor_predictor.motor_echo`` when that predictor is on; 1 the position loop's output, the outer split,
   fed to ``predictor.delay_echo``), which returns the horizon d [control steps]: the command about to be
   computed takes effect about d steps from now, so the reference is wanted at t + d dt (0: the predictor is
   off or has no echo yet);
2. ``command(code, cp, cs, x, p_d, v_d, a_d, yaw_d, d, out)``: the command for the state ``x`` and that
   reference into ``out`` (4,): rotor speeds [rad/s] (code 0: both loops and the inverse mixer (4), on
   the predicted state when the full split's predictor is on) or (tau_p [N] of eq (5), psi_d [rad]) (code
   1: the position loop; the plant's onboard attitude loop turns it into rotor speeds).

The reference passed is the one at t + d dt for every entry, the yaw included: the command takes effect
then, in both placements (before 2026-12-21 the runner's outer split sent the yaw of the sample's own time
while ``GatewayCore`` sent the yaw at t + h; every shipped trajectory holds its yaw constant, so no result
changed).
"""

from __future__ import annotations

import numpy as np

from qdelay_sitl.control.laws import full_controller, position_loop
from qdelay_sitl.control.layout import CP_MPRED_MODE
from qdelay_sitl.control.motor_predictor import motor_echo, motor_horizon, predicted_controller
from qdelay_sitl.control.predictor import delay_echo, horizon_steps
from qdelay_sitl.delay.site import MOTORS_DELAYED
from qdelay_sitl.jit import kernel


@kernel
def horizon(code: int, cp: np.ndarray, cs: np.ndarray) -> int:
    """The horizon d [control steps] of placement ``code``'s predictor as it stands (no echo fed): the
    command computed now wants the reference at t + d dt (0 when its predictor is off)."""
    if code == MOTORS_DELAYED:
        return motor_horizon(cp, cs) if cp[CP_MPRED_MODE] != 0.0 else 0
    return horizon_steps(cp, cs)


@kernel
def tell_echo(code: int, cp: np.ndarray, cs: np.ndarray, told_s: float) -> int:
    """Step 1: feed the told delay echo ``told_s`` [s] to placement ``code``'s predictor (the full split's
    only while it is on) and return its horizon d [control steps] (see the module docstring)."""
    if code == MOTORS_DELAYED:
        if cp[CP_MPRED_MODE] == 0.0:
            return 0
        motor_echo(cs, told_s, cp)
        return motor_horizon(cp, cs)
    delay_echo(cs, told_s, cp)
    return horizon_steps(cp, cs)


@kernel
def command(
    code: int, cp: np.ndarray, cs: np.ndarray, x: np.ndarray, p_d: np.ndarray, v_d: np.ndarray, a_d: np.ndarray,
    yaw_d: float, d: int, out: np.ndarray,
) -> None:
    """Step 2: the command of placement ``code`` for state ``x`` (13,) and the reference at t + d dt
    (p_d, v_d, a_d (3,) [m, m/s, m/s^2], yaw_d [rad]) into ``out`` (4,): rotor speeds [rad/s] (code 0) or
    (tau_p [N], psi_d [rad]) (code 1). ``cs`` (the controller state row) advances one control step."""
    if code == MOTORS_DELAYED:
        if cp[CP_MPRED_MODE] != 0.0:  # the full split's predictor (motor_predictor.py)
            out[:] = predicted_controller(cp, cs, x, p_d, v_d, a_d, yaw_d, d)
        else:
            out[:] = full_controller(cp, cs, x, p_d, v_d, a_d, yaw_d)
    else:
        out[0:3] = position_loop(cp, cs, x, p_d, v_d, a_d)
        out[3] = yaw_d
