"""What the plant process publishes (mixin of ``plant.node.PlantNode``): the state sample once per
control step (through the optional state delay line), the link statistics at ``plant.link_rate_hz`` and,
split "outer", the onboard loop's status at ``ONBOARD_STATUS_RATE_HZ`` (wall clock)."""

from __future__ import annotations

import math

import numpy as np

from qdelay_sitl import wire

ONBOARD_STATUS_RATE_HZ = 50.0  # onboard status publication rate (wall clock), split "outer"


class Publishing:
    """Publishers of one ``PlantNode``; uses its core, lock, tracker, ages and publishers."""

    def publish_state(self, now_wall: float) -> None:
        core = self.core
        k = core.k
        x = core.state_for_step()
        echo = core.line.stats.last_delay_s  # the delay echo: age of the command in force when it took effect
        echo = echo if math.isfinite(echo) and echo >= 0.0 else wire.NO_ECHO
        if self.state_line is not None:
            t_line = now_wall - self.t0 if self.realtime else core.t_s
            self.state_line.push(k, core.t_s, np.append(x, echo), t_line)
            delayed = self.state_line.pop_applied(t_line)
            x, echo = (self._x_initial, wire.NO_ECHO) if delayed is None else (delayed[:13], float(delayed[13]))
        self.state_pub.put(wire.encode_state(self.vh, k, core.t_s, x, delay_echo_s=echo))
        with self.lock:
            self.ages.sent(k, now_wall)


    def _link_stats(self) -> wire.LinkStats:
        st = self.core.line.stats
        return wire.LinkStats(
            received=self.tracker.received, applied=st.applied, late=st.superseded,
            lost=self.tracker.lost + st.lost, duplicated=self.tracker.duplicated + st.duplicated,
            out_of_order=self.tracker.out_of_order + st.out_of_order, decode_errors=self.decode.count,
            flags=wire.FLAG_FAILSAFE if self.in_failsafe else 0, applied_delay_s=st.last_injected_delay_s,
            age_last_s=self.ages.last_s, age_p50_s=self.ages.percentile(50),
            age_p99_s=self.ages.percentile(99),
        )

    def _maybe_link(self, now_wall: float, force: bool = False) -> None:
        if force or now_wall - self._last_link >= 1.0 / self.cfg.plant.link_rate_hz:
            self._last_link = now_wall
            with self.lock:
                stats = self._link_stats()
            self.link_pub.put(wire.encode_link(self.vh, self._link_seq, self.core.t_s, stats))
            self._link_seq += 1

    def _maybe_status(self, now_wall: float) -> None:
        """Split "outer": the onboard loop's status for the gateway, at ``ONBOARD_STATUS_RATE_HZ``."""
        if self.status_pub is None or now_wall - self._last_status < 1.0 / ONBOARD_STATUS_RATE_HZ:
            return
        self._last_status = now_wall
        with self.lock:
            status = self.core.onboard_status(self.config_rejected)
            k, t = self.core.k, self.core.t_s
        try:
            self.status_pub.put(wire.encode_onboard_status(self.vh, k, t, status))
        except ValueError:  # a diverged run: nothing finite to report (the divergence test stops it)
            pass
