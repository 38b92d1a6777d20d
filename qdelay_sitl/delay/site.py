"""Where the injected delay acts: the one encoding of it.

The scenario says ``delay_on``: "all" delays the motor commands (eq (2) literally: tau_p and tau_q);
"position" delays only the position loop's output (tau_p, psi_d) and runs the attitude loop undelayed
on the current state. The SITL processes fly it as ``split``: "full" (the gateway sends rotor speeds)
or "outer" (the attitude loop runs onboard, in the plant). The numba kernels use the integer code.
"""

from __future__ import annotations

#: (delay_on, split) by kernel code: 0 = motor commands delayed, 1 = position-loop output delayed.
DELAY_SITES = (("all", "full"), ("position", "outer"))
DELAY_ON_CODES = {d: code for code, (d, _) in enumerate(DELAY_SITES)}
SPLIT_FOR_DELAY_ON = dict(DELAY_SITES)
DELAY_ON_FOR_SPLIT = {s: d for d, s in DELAY_SITES}
#: Kernel code of delay_on = "all" (the held command is rotor speeds [rad/s]).
MOTORS_DELAYED = DELAY_ON_CODES["all"]
