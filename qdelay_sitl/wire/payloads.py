"""The records the wire format carries besides float vectors (``qdelay_sitl.wire`` packs them): the plant's link
statistics, the onboard attitude-loop config and status, and their flag bits."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

FLAG_FAILSAFE = 1  # LinkStats.flags bit: the plant is in its command-loss failsafe
CONFIG_RESET = 1  # OnboardConfig.flags bit: reset the onboard adaptive state when applying


@dataclass(frozen=True)
class LinkStats:
    """Command-path statistics the plant publishes on ``qdelay/<vehicle>/link``.

    Attributes:
        received: commands decoded and accepted.
        applied: commands that reached the motors (after the injected delay).
        late: commands that arrived but were never applied because a newer one was applied first.
        lost: command sequence numbers skipped (never arrived, counted when a later one arrives).
        duplicated: commands whose sequence number had already arrived.
        out_of_order: commands older than the newest one already received.
        decode_errors: samples dropped because they failed to decode.
        flags: bit field, ``FLAG_FAILSAFE``.
        applied_delay_s: injected delay of the command applied now [s] (NaN before any).
        age_last_s: state-to-command age of the last command (state sent -> command arrived) [s].
        age_p50_s / age_p99_s: median / 99th percentile of that age over the run so far [s].
    """

    received: int = 0
    applied: int = 0
    late: int = 0
    lost: int = 0
    duplicated: int = 0
    out_of_order: int = 0
    decode_errors: int = 0
    flags: int = 0
    applied_delay_s: float = math.nan
    age_last_s: float = math.nan
    age_p50_s: float = math.nan
    age_p99_s: float = math.nan


@dataclass(frozen=True)
class OnboardConfig:
    """Attitude-loop parameters for the plant's onboard loop (split "outer"), ``qdelay/<v>/onboard/config``.

    Attributes:
        values: (n,) attitude section of a parameter row (``qdelay_sitl.control.onboard``), SI units.
        layout_id: ``onboard.LAYOUT_ID`` of the sender's build.
        reset: also reset the onboard adaptive state (k_hat_q, filters) when applying.
    """

    values: np.ndarray
    layout_id: int
    reset: bool = False


@dataclass(frozen=True)
class OnboardStatus:
    """What the onboard attitude loop does, ``qdelay/<v>/onboard/status`` (plant -> gateway).

    Attributes:
        config_seq: generation of the last onboard config applied (0: none yet).
        config_rejected: onboard config samples dropped so far (malformed or refused).
        k_hat_q: onboard adaptive gain k_hat_q of eq (27).
        rotor_rad_s: (4,) actual rotor speeds [rad/s] (rotor order of ``qdelay_sitl.model.airframe``).
    """

    config_seq: int
    config_rejected: int
    k_hat_q: float
    rotor_rad_s: np.ndarray
