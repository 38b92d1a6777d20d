"""The attitude section of a controller parameter row: what the gateway sends to the plant's onboard
attitude loop in split ``"outer"`` (pure, no I/O).

In split "outer" the position loop (eqs 5-15) runs in the gateway and the attitude loop (eqs 16-27,
mixer 4) onboard in the plant. Both build their parameter rows from the same scenario, but a ground
station retunes the gateway's copy (MAVLink PARAM_SET of ``QD_A_*``, ``QD_J_HAT_*``). The gateway
sends the entries of its row that ``laws.attitude_loop`` reads and that a controller configuration
sets (``SECTION``); the plant checks them (``check_section``) and writes them into its own row
(``with_section``). Entries fixed by the airframe and the scenario (control period, gravity, inverse
mixer, rotor limits) are not sent: the plant keeps its own. m_hat is not sent either: only the
position loop (eq 5) reads it.

``LAYOUT_ID`` (CRC-32 of the section's names and lengths) lets a plant built with another layout
refuse the sample instead of writing values into the wrong places.
"""

from __future__ import annotations

import math
import zlib

import numpy as np

from qdelay_sitl.control.layout import (
    CP_ALPHA_Q,
    CP_BTPQ,
    CP_CHAT,
    CP_CHAT_MODE,
    CP_DIM,
    CP_GAMMA_Q,
    CP_JHAT,
    CP_K0_Q,
    CP_K1Q,
    CP_K2Q,
    CP_KIND,
    CP_LEE_KR,
    CP_LEE_KW,
    CP_OMEGA_Q,
    CP_RATE_DOWN_Q,
    CP_RATE_Q,
    CP_RATES_MODE,
    CP_RATES_TAU,
    CP_THRUST_MODE,
    KIND_CODES,
)

_BIG = 1e6  # upper bound of every gain (the config loader has none; MAVLink's are far below this)

# (name, first row index, length, lower bound, lower bound exclusive, upper bound, allowed values)
SECTION: tuple[tuple[str, int, int, float, bool, float, tuple[float, ...] | None], ...] = (
    ("kind", CP_KIND, 1, 0.0, False, 2.0, tuple(float(c) for c in KIND_CODES.values())),
    ("j_hat_kg_m2", CP_JHAT, 3, 0.0, True, _BIG, None),  # eq (19)
    ("c_hat", CP_CHAT, 9, -_BIG, False, _BIG, None),  # eq (19)
    ("k1_q", CP_K1Q, 3, 0.0, True, _BIG, None),  # eq (21)
    ("k2_q", CP_K2Q, 3, 0.0, True, _BIG, None),  # eq (21)
    ("btp_q", CP_BTPQ, 18, -1e12, False, 1e12, None),  # B_q^T P_q, eq (25)
    ("alpha_q", CP_ALPHA_Q, 1, 0.0, False, _BIG, None),  # eq (26)
    ("omega_q", CP_OMEGA_Q, 1, 0.0, True, _BIG, None),  # eq (26)
    ("gamma_q", CP_GAMMA_Q, 1, 0.0, True, _BIG, None),  # eq (27)
    ("adapt_rate_q", CP_RATE_Q, 1, 0.0, False, _BIG, None),
    ("k_hat0_q", CP_K0_Q, 1, 0.0, False, _BIG, None),
    ("adapt_rate_down_q", CP_RATE_DOWN_Q, 1, -1.0, False, _BIG, None),
    ("thrust_mode", CP_THRUST_MODE, 1, 0.0, False, 1.0, (0.0, 1.0)),
    ("rates_mode", CP_RATES_MODE, 1, 0.0, False, 1.0, (0.0, 1.0)),
    ("rates_filter_s", CP_RATES_TAU, 1, 0.0, False, _BIG, None),
    ("lee_kr", CP_LEE_KR, 1, 0.0, False, _BIG, None),
    ("lee_kw", CP_LEE_KW, 1, 0.0, False, _BIG, None),
    ("c_hat_mode", CP_CHAT_MODE, 1, 0.0, False, 1.0, (0.0, 1.0)),  # eq (19): constant C_hat or rigid body
)
INDICES = np.array([i for _, first, n, *_ in SECTION for i in range(first, first + n)], dtype=np.int64)
SECTION_LEN = int(INDICES.size)  # 49
LAYOUT_ID = zlib.crc32(";".join(f"{name}:{n}" for name, _, n, *_ in SECTION).encode()) & 0xFFFFFFFF
_NAMES = [name if n == 1 else f"{name}[{j}]" for name, _, n, *_ in SECTION for j in range(n)]


def section(row: np.ndarray) -> np.ndarray:
    """The attitude section (``SECTION_LEN``,) of a parameter row (a copy)."""
    row = np.asarray(row, dtype=np.float64)
    if row.shape != (CP_DIM,):
        raise ValueError(f"parameter row must have shape ({CP_DIM},), got {row.shape}")
    return row[INDICES].copy()


def check_section(values, layout_id: int = LAYOUT_ID) -> np.ndarray:
    """The section as a float array, or ``ValueError`` naming the first entry that is wrong (layout,
    length, non-finite, out of range, not an allowed value). Nothing is changed anywhere."""
    if layout_id != LAYOUT_ID:
        raise ValueError(f"attitude layout id {layout_id:#010x}, this build's is {LAYOUT_ID:#010x}")
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    if v.size != SECTION_LEN:
        raise ValueError(f"attitude section has {v.size} values, this build's layout has {SECTION_LEN}")
    k = 0
    for name, _, n, lo, lo_open, hi, allowed in SECTION:
        for j in range(n):
            x = float(v[k])
            label = name if n == 1 else f"{name}[{j}]"
            if not math.isfinite(x):
                raise ValueError(f"{label} = {x!r} is not finite")
            if x < lo or (lo_open and x == lo) or x > hi:
                raise ValueError(f"{label} = {x:g} outside {'(' if lo_open else '['}{lo:g}, {hi:g}]")
            if allowed is not None and x not in allowed:
                raise ValueError(f"{label} = {x:g} not one of {allowed}")
            k += 1
    return v


def with_section(row: np.ndarray, values: np.ndarray) -> np.ndarray:
    """A copy of ``row`` with the (checked) attitude section ``values`` written in."""
    out = np.array(row, dtype=np.float64)
    out[INDICES] = values
    return out


def changes(old: np.ndarray, new: np.ndarray, limit: int = 8) -> str:
    """Human-readable ``name old -> new`` list of the entries that differ (for logs)."""
    diff = [f"{_NAMES[i]} {old[i]:g} -> {new[i]:g}" for i in range(SECTION_LEN) if old[i] != new[i]]
    if not diff:
        return "unchanged"
    more = len(diff) - limit
    return ", ".join(diff[:limit]) + (f" (+{more} more)" if more > 0 else "")
