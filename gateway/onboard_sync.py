"""Split "outer": keep the plant's onboard attitude loop on the gateway controller's attitude
parameters, and read back what the onboard loop does (pure bookkeeping, no I/O, no clock).

The gateway owns the controller configuration (MAVLink PARAM_SET retunes its copy), but in split
"outer" the attitude loop (eqs 16-27) runs in the plant. ``OnboardSync.poll`` says when to publish an
``ONBOARD_CONFIG`` sample (``qdelay/<vehicle>/onboard/config``) carrying the attitude section of the
gateway controller's parameter row (``qdelay_sitl.control.onboard``):

* the section changed (a retune of ``QD_A_*`` or ``QD_J_HAT_*``): new generation;
* ``request(reset=...)``: (re)sync with a plant, motors going off or on (with ``reset``: the plant
  also resets the onboard adaptive state, as the gateway resets its own controller);
* the plant's ``ONBOARD_STATUS`` still shows an older generation ``resend_s`` after a send (the
  sample was lost, or the plant restarted between two of our looks): the same generation again.

``status(now)`` is the plant's newest status while it is fresh (telemetry: onboard k_hat_q, actual
rotor speeds), None otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from qdelay_sitl.control import onboard
from qdelay_sitl.wire import OnboardConfig, OnboardStatus

STATUS_FRESH_S = 0.5  # a status older than this [s, gateway clock] is not shown


@dataclass(frozen=True)
class Outgoing:
    """An onboard config to publish: generation ``seq``, the sample's content and why it is sent."""

    seq: int
    config: OnboardConfig
    reason: str


class OnboardSync:
    """When to send the onboard attitude config, and the plant's latest onboard status."""

    def __init__(self, resend_s: float = 0.5) -> None:
        self.resend_s = float(resend_s)
        self.seq = 0  # generation of the last config published (0: none yet)
        self.resends = 0
        self._last: Outgoing | None = None
        self._row_seen: np.ndarray | None = None
        self._pending: str | None = None  # reason of a requested send
        self._pending_reset = False
        self._sent_mono = -math.inf
        self._status: OnboardStatus | None = None
        self._status_mono = -math.inf

    def request(self, reason: str, reset: bool = False) -> None:
        """Send the current section at the next ``poll`` (``reset``: with the adaptive-state reset)."""
        self._pending = reason if self._pending is None else f"{self._pending}; {reason}"
        self._pending_reset = self._pending_reset or reset

    def poll(self, row: np.ndarray, now_mono_s: float) -> Outgoing | None:
        """The config to publish now for the controller's parameter row ``row``, or None."""
        reason = self._pending
        if reason is None and row is not self._row_seen:
            self._row_seen = row
            if self._last is not None and not np.array_equal(onboard.section(row), self._last.config.values):
                reason = "attitude parameters changed"
        if reason is not None:
            self._row_seen = row
            self.seq += 1
            cfg = OnboardConfig(onboard.section(row), onboard.LAYOUT_ID, self._pending_reset)
            self._pending, self._pending_reset = None, False
            self._last = Outgoing(self.seq, cfg, reason)
            self._sent_mono = now_mono_s
            return self._last
        st = self._status
        if (self._last is not None and st is not None and st.config_seq != self.seq
                and now_mono_s - self._sent_mono >= self.resend_s
                and self._status_mono - self._sent_mono >= 0.5 * self.resend_s):
            self._sent_mono = now_mono_s
            self.resends += 1
            return Outgoing(self.seq, self._last.config,
                            f"re-send: the plant reports #{st.config_seq} applied")
        return None

    def on_status(self, status: OnboardStatus, now_mono_s: float) -> None:
        """A decoded ``ONBOARD_STATUS`` arrived at gateway time ``now_mono_s`` [s]."""
        self._status, self._status_mono = status, float(now_mono_s)

    def status(self, now_mono_s: float) -> OnboardStatus | None:
        """The newest onboard status if it is at most ``STATUS_FRESH_S`` old, else None."""
        if self._status is None or now_mono_s - self._status_mono > STATUS_FRESH_S:
            return None
        return self._status

    @property
    def status_seen(self) -> bool:
        return self._status is not None
