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
#: Kernel code of delay_on = "position" (the held command is the position loop's (tau_p [N], psi_d [rad])).
POSITION_DELAYED = DELAY_ON_CODES["position"]
#: The controller each split flies when asked for on the command line (``--split``), nothing names one and the
#: scenario was made for the other placement (its controller was tuned there: the outer split's
#: unknown_delay.toml leaves the bound with the delay on the motor commands, ``qdelay-sitl margin``).
#: full: measured_full, told the plant's echo of the motor command's age, checked against the delay the body
#: rates show (control/delay_check.py; an extension, labelled "measured"); measured_full_as_told flies it unchecked.
#: The full split's bound-only unknown_delay_full flies too but is slow and underdamped at a short delay: over
#: a ground station's 2 m offboard square with 0.2 s on the motor path it overshot the corners by 0.5-1.1 m
#: (one session of tests/test_full_split_sitl.py, with its gains before the attitude integral; not re-flown
#: since); it is one flag away (--controller-config unknown_delay_full).
SPLIT_CONTROLLER = {"full": "measured_full", "outer": "unknown_delay"}
