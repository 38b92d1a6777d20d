"""What a realtime plant process does when its vehicle comes down (issue 10): it rests on the ground and
the session goes on, as PX4 SITL keeps simulating a crashed vehicle until it is stopped.

A failsafe cut (a router outage, a killed gateway) drops the vehicle. Without a ground it falls out of
the divergence bound and the plant used to end its flight, so a half-second outage ended the session.
Realtime processes therefore always simulate a ground (``qdelay_sitl.model.dynamics._resolve_ground``: the vehicle
rests on it, levelled, velocities zeroed) and keep stepping, publishing state and listening for commands
until the scenario's duration or a signal, so that the pair resyncs and a ground station can arm again.

Which ground (the paper leaves the ground out; our choice): the scenario's ``ground_z_m`` when it sets
one (the ``sitl`` scenario: z = 0), else the lowest height of the reference and of the initial state (the
paper trajectory takes off from z = 0, its lowest point). A flight that never goes below that height
never touches it, so its dynamics are bit-identical to a run without ground. Lockstep and the in-process
runner are unchanged (no ground unless the scenario sets one).

The divergence stop (``[metrics] divergence_bound_m`` from the scenario's trajectory) still ends a
paper-trajectory flight that leaves the bound. A ground-station session (``[gateway] mavlink`` not "off")
flies the reference its GCS sends, not the scenario's trajectory, so there the distance to that
trajectory means nothing and the session does not stop on it (only a non-finite state stops it).
"""

from __future__ import annotations

import numpy as np


def session_ground_z_m(scenario_ground_z_m: float | None, ref_p_enu_m: np.ndarray, x0: np.ndarray) -> float:
    """Ground height of a realtime session [m, ENU z]: the scenario's, else the lowest of the reference
    positions ``ref_p_enu_m`` (K, 3) and of the initial state ``x0`` (13,)."""
    if scenario_ground_z_m is not None:
        return float(scenario_ground_z_m)
    return float(min(np.min(ref_p_enu_m[:, 2]), x0[2]))


def divergence_ends_session(mavlink: str) -> bool:
    """Whether leaving the scenario trajectory's divergence bound ends a realtime session: not when a
    ground station flies the vehicle (``mavlink`` is "px4" or "ardupilot")."""
    return mavlink == "off"
