"""The gateway's pure core: a state sample in, a command out (no I/O, no clock).

The process shell (``gateway/process.py``) feeds it decoded state samples from Zenoh and publishes what
it returns. The reference is handed in with the state when the caller has it (the MAVLink vehicle's
``tick`` gives the ground station's, ``gateway/mavlink_adapter.py``); otherwise it comes from a
``ReferenceSource``: the scenario's trajectory.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from qdelay_sitl.control.api import Controller, Reference
from qdelay_sitl.delay.measurement import DelayMeasurement
from qdelay_sitl.delay.site import DELAY_ON_CODES, DELAY_ON_FOR_SPLIT, MOTORS_DELAYED
from qdelay_sitl.records import frozen_record
from qdelay_sitl.spill import SpillColumn
from qdelay_sitl.wire import Kind


def _all_finite(v: np.ndarray) -> bool:
    """True if every entry of the small float vector ``v`` is finite (a finite sum proves it; only an
    overflowing sum needs the entry-by-entry look). Cheaper than ``np.all(np.isfinite(v))`` per step."""
    return math.isfinite(sum(v.tolist())) or bool(np.all(np.isfinite(v)))


class ReferenceSource(Protocol):
    """Where the gateway's desired trajectory comes from."""

    def reference(self, t_s: float) -> Reference:
        """Desired position/velocity/acceleration (ENU) and yaw at sim time ``t_s`` [s]."""
        ...


class ScenarioReference:
    """Default ``ReferenceSource`` of a flight: the scenario's trajectory, sampled on the control grid
    exactly as the in-process runner samples it (one vectorised evaluation over ``arange(K) * dt``), so
    lockstep flights see bit-identical references; a session with no end (``duration_s = inf``) samples
    it one chunk at a time (``ReferenceChunks``). Off-grid times are evaluated directly."""

    def __init__(self, scenario) -> None:
        from qdelay_sitl.trajectories import ReferenceChunks, trajectory_of

        self._fn = trajectory_of(scenario)
        self._dt = scenario.control_dt_s
        self._grid = ReferenceChunks(scenario)

    def reference(self, t_s: float) -> Reference:
        k = int(round(t_s / self._dt))
        if self._grid.on_grid(k) and abs(k * self._dt - t_s) <= 1e-9:
            p, v, a, yaw = self._grid.at(k)
            return frozen_record(Reference, {"p_enu": p, "v_enu": v, "a_enu": a, "yaw_rad": float(yaw)})
        p, v, a, yaw = self._fn(np.array([t_s]))
        return Reference(p[0], v[0], a[0], float(yaw[0]))


@dataclass(frozen=True)
class Command:
    """What the gateway sends for one state sample (``seq`` = that state's sequence number).

    ``values``: (4,) rotor speeds [rad/s] for ``Kind.ROTOR``; (thrust_enu_n (3,) [N], yaw_rad) for
    ``Kind.OUTER``.
    """

    kind: Kind
    seq: int
    t_s: float
    values: np.ndarray


class GatewayLog:
    """Per control step record of what the gateway computed (for ``fly`` results), in bounded memory:
    each field is a ``SpillColumn`` (``qdelay_sitl/spill.py``), appended to as a list was."""

    def __init__(self) -> None:
        self.seq = SpillColumn(np.int64)
        self.t_s = SpillColumn(float)
        self.p_ref_enu_m = SpillColumn(float, (3,))
        self.yaw_ref_rad = SpillColumn(float)
        self.k_hat_p = SpillColumn(float)
        self.k_hat_q = SpillColumn(float)

    @staticmethod
    def empty() -> GatewayLog:
        return GatewayLog()

    def columns(self) -> dict[str, SpillColumn]:
        """The columns by their ``gateway.npz`` names (for ``save_npz``)."""
        return dict(vars(self))

    def as_arrays(self) -> dict[str, np.ndarray]:
        return {name: col.to_array() for name, col in self.columns().items()}


class GatewayCore:
    """Runs the controller once per new state sample.

    * ``split = "full"``: position + attitude loops + inverse mixer -> rotor speeds (``Kind.ROTOR``).
    * ``split = "outer"``: position loop only -> thrust vector tau_p and psi_d (``Kind.OUTER``).

    A state sample with the sequence number just answered (the plant re-sent it because our command was
    lost) gets the same command again without running the controller twice: the adaptive gains advance
    once per control step, which keeps lockstep runs deterministic. Older samples are ignored.
    ``reset()`` starts over with a fresh controller (the plant restarted).
    """

    def __init__(
        self,
        make_controller: Callable[[], Controller],
        reference: ReferenceSource | None,
        split: str = "full",
        record: bool = False,
        measurement: DelayMeasurement | None = None,
        control_dt_s: float = 0.001,
    ) -> None:
        if split not in DELAY_ON_FOR_SPLIT:
            raise ValueError(f"split must be 'full' or 'outer', got {split!r}")
        self._make = make_controller
        self.reference = reference
        self.split = split
        self.code = DELAY_ON_CODES[DELAY_ON_FOR_SPLIT[split]]  # the placement (delay/site.py)
        self._kind = Kind.ROTOR if self.code == MOTORS_DELAYED else Kind.OUTER
        self.record = record
        self.measurement = measurement  # faults of the delay the controller is told (None: the echo as is)
        self._dt = control_dt_s
        self.log = GatewayLog.empty()
        self.rejected_nonfinite = 0
        self.reset()

    def reset(self) -> None:
        """Fresh controller (initial adaptive gains), forget the last answered sample."""
        self.controller = self._make()
        self._last: Command | None = None

    def on_state(
        self, seq: int, t_s: float, x: np.ndarray, ref: Reference | None = None, delay_echo_s: float = -1.0
    ) -> Command | None:
        """The command for state ``x`` at sim time ``t_s`` [s], or None (stale sample / bad output).

        ``ref``: this step's reference when the caller has it (the MAVLink vehicle's ``tick``: a ground
        station's setpoint has no known future, so the predictor closes on it as it stands); otherwise
        the ``reference`` source is asked for t + the horizon the told echo gives (``t_s`` while the split's
        predictor is off), exactly as the in-process runner does: both call ``control/step.py``.
        ``delay_echo_s``: the plant's delay echo carried by the state sample (wire ``STATE``; -1: none).
        It is fed to the outer loop's predictor (``control/predictor.py``) or the full split's
        (``control/motor_predictor.py``), each idle unless its controller config turns it on."""
        last = self._last
        if last is not None:
            if seq == last.seq:
                return last
            if seq < last.seq:
                return None
        m = self.measurement  # what the controller is told of the echo (None: the echo as is)
        # a time-varying fault is drawn at the control step answering (seq), as the runner draws it at step k:
        # a delayed state's t_s is its older measurement time (plant/publishing.py)
        told = delay_echo_s if m is None else m.told_s(delay_echo_s, float(m.additive_s(seq * self._dt, self._dt)))
        ctrl = self.controller
        d = ctrl.tell(self.code, told)  # the control step of control/step.py, as the runner calls it
        if ref is None:
            ref = self.reference.reference(t_s + d * ctrl.control_dt_s)
        vals = ctrl.command(self.code, x, ref, d)
        if not _all_finite(vals):
            self.rejected_nonfinite += 1
            return None
        cmd = frozen_record(Command, {"kind": self._kind, "seq": seq, "t_s": t_s, "values": vals})
        self._last = cmd
        if self.record:
            k_p, k_q = self.controller.gains
            lg = self.log
            lg.seq.append(seq)
            lg.t_s.append(t_s)
            lg.p_ref_enu_m.append(ref.p_enu)  # copied into the column as float (spill.py)
            lg.yaw_ref_rad.append(float(ref.yaw_rad))
            lg.k_hat_p.append(k_p)
            lg.k_hat_q.append(k_q if self.split == "full" else math.nan)
        return cmd
