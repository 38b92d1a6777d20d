"""The plant process's pure core: one vehicle, its command delay line and (split = "outer") the onboard
attitude loop. No I/O, no clock: times are passed in.

Its control step is the batched runner's: the same plant step (``qdelay_sitl.sim.step.plant_steps``) and
bound verdict (``bound_verdict``), called, not copied, so a lockstep flight over Zenoh reproduces the
in-process run:

1. control step k starts at t_k = k * control_dt; the state x(t_k) is sent (``state_for_step``);
2. the command computed from it (seq k) is pushed into the delay line with send time t_k;
3. split "outer": an onboard attitude config the gateway sent (``offer_onboard_config``, already
   checked) is written into the onboard loop's parameter row, and its adaptive state reset if the
   config says so -- only here, at the start of a control step, never in the middle of one;
   then the newest command arrived by t_k is applied (``DelayLine.pop_applied(t_k)``; the runner's
   ``schedule`` is the same rule); before any arrived, the controller's trim is held: rotor speeds
   for thrust m_hat g (split "full"), or tau_p = (0, 0, m_hat g), psi_d = initial yaw (split "outer");
4. the plant step: split "outer": the onboard attitude loop (16)-(27) and mixer (4) on x(t_k) with the
   applied (tau_p, psi_d) -- the network delay hits only the outer loop; then ``substeps`` physics steps
   with the rotor command held;
5. the bound verdict on the distance to the reference: a flight that leaves the divergence bound stops
   (the runner flies on, to tell "left the bound" from "diverged"); a session that a ground station
   flies (``divergence_stops`` False) stops only on a non-finite state (``sim.step.left_bound_at``, the
   runner's rule);
6. logging every ``log_every`` control steps, of the state after step k (``sim.step.log_sample_index``, the
   runner's log grid).

Realtime mode uses the same core with wall-clock arrival times and pops the delay line every physics
step (``pop_every_substep``) so the injected delay is honoured to one physics step: the plant step then
runs one physics step at a time (``physics``). In split "outer" the onboard attitude loop then ticks
when a new outer command is applied (at that physics step, on the state of that moment) instead of
waiting for the next control step, and otherwise at the latest 1.5 control periods after its previous
tick (commands late or lost), so it keeps the control rate on average and its adaptive law integrates
once per period as designed; the outer command's delay error drops from up to one control period to one
physics step. A failsafe (``failsafe``: rotor speeds forced by the watchdog) replaces the held command
at every physics step. Lockstep is unchanged (steps 1-6).
"""

from __future__ import annotations

import math

import numpy as np

from qdelay_sitl.config.scenarios import Scenario, controller_airframe
from qdelay_sitl.control import onboard as onboard_section
from qdelay_sitl.control.api import Controller
from qdelay_sitl.control.layout import CP_DIM, CS_DIM
from qdelay_sitl.delay import DelayLine, DelayProfile, profile_from_config
from qdelay_sitl.delay.site import DELAY_ON_CODES, DELAY_ON_FOR_SPLIT, MOTORS_DELAYED, POSITION_DELAYED
from qdelay_sitl.model.dynamics import plant_params
from qdelay_sitl.sim.step import (
    bound_verdict,
    initial_hold,
    left_bound_at,
    log_sample_index,
    plant_steps,
    scenario_disturbance,
)
from qdelay_sitl.sim.step import initial_state as runner_initial_state
from qdelay_sitl.spill import SpillColumn
from qdelay_sitl.trajectories import REFERENCE_CHUNK_STEPS, ReferenceChunks, control_steps
from qdelay_sitl.wire import OnboardConfig, OnboardStatus

# The runner's rules of steps 5-6 (``sim/step.py``), run as plain Python (``py_func``: the same source, for
# two integers a step, without a kernel call's dispatch or its compile and cache load in the plant process).
_left_bound_at = left_bound_at.py_func
_log_sample_index = log_sample_index.py_func


def _any(flags) -> bool:
    """``flags.any()`` of a profile's answer; a numpy scalar (``GridProfile``'s answer for one int seq)
    is read as a bool, which is the same value at a fiftieth of ``np.bool_.any()``'s cost (~0.9 us)."""
    return bool(flags) if isinstance(flags, np.generic | bool) else bool(flags.any())


class PlantLog:
    """Samples every ``log_every`` control steps (the runner's log grid), in bounded memory: each field
    is a ``SpillColumn`` (``qdelay_sitl/spill.py``), appended to as a list was."""

    def __init__(self) -> None:
        self.step = SpillColumn(np.int64)
        self.p_enu_m = SpillColumn(float, (3,))
        self.q_wxyz = SpillColumn(float, (4,))
        self.rotor_rad_s = SpillColumn(float, (4,))
        self.applied_seq = SpillColumn(np.int64)
        self.injected_delay_s = SpillColumn(float)
        self.k_hat_q = SpillColumn(float)

    def columns(self) -> dict[str, SpillColumn]:
        """The columns by their ``plant.npz`` names (for ``save_npz``)."""
        return dict(vars(self))

    def as_arrays(self) -> dict[str, np.ndarray]:
        return {name: col.to_array() for name, col in self.columns().items()}


def initial_state(s: Scenario) -> tuple[np.ndarray, ReferenceChunks]:
    """The runner's x0 (``qdelay_sitl.sim.step.initial_state``) and the reference of the control grid
    (for the divergence test; lazily in chunks for a session with no end)."""
    ref = ReferenceChunks(s)
    p0, v0, _, _ = ref.at(0)
    return runner_initial_state(s, ref_p0_enu_m=p0, ref_v0_enu_m_s=v0), ref


class GridProfile:
    """A ``DelayProfile`` with its delays, losses and duplicates evaluated vectorised on the control grid
    (seq k sent at ``k * control_dt``, as the plant sends them), as the runner evaluates it.

    ``DelayLine.push`` and ``push_command`` ask the profile about one sample at a time; answering from
    the table costs a slice instead of a profile evaluation per command (~15 us a step). Any other
    (seq, time) goes to the profile; everything else (``describe``, ``max_delay_s``, ...) is the
    wrapped profile's. With ``k_steps`` the table is the whole grid; with None (a session with no end)
    it holds one chunk of ``chunk_steps`` sequence numbers and moves on to the chunk of a newer seq
    (jitter, loss and duplication are pure functions of (seed, seq), so a chunk answers as the whole
    grid would); an older seq than the chunk's goes to the profile.
    """

    def __init__(self, profile: DelayProfile, k_steps: int | None, control_dt_s: float,
                 chunk_steps: int = REFERENCE_CHUNK_STEPS) -> None:
        self.profile = profile
        self._dtc = control_dt_s
        self._end = k_steps  # None: no end
        self._n = k_steps if k_steps is not None else int(chunk_steps)
        self._load(0)

    def _load(self, k0: int) -> None:
        seq = np.arange(k0, k0 + self._n)
        t = seq * self._dtc
        self._t = t.tolist()
        self._h = np.asarray(self.profile.delays_s(t, seq), dtype=np.float64)
        self._lost = np.asarray(self.profile.lost(seq), dtype=bool)
        self._dup = np.asarray(self.profile.duplicated(seq), dtype=bool)
        self._k0 = k0

    def _one(self, seq) -> int:
        """The table index of a one-sample query (a (1,) array or a scalar), else -1."""
        if isinstance(seq, np.ndarray):
            if seq.shape != (1,):
                return -1
            seq = seq[0]
        k = int(seq)
        if self._end is None and k >= self._k0 + self._n:
            self._load((k // self._n) * self._n)
        i = k - self._k0
        return i if 0 <= i < self._n else -1

    def delays_s(self, t_send_s, seq) -> np.ndarray:
        i = self._one(seq)
        if i >= 0 and isinstance(t_send_s, np.ndarray) and t_send_s.shape == (1,) and t_send_s[0] == self._t[i]:
            return self._h[i : i + 1]
        return self.profile.delays_s(t_send_s, seq)

    def lost(self, seq) -> np.ndarray:
        i = self._one(seq)
        return self._lost[i : i + 1] if i >= 0 and isinstance(seq, np.ndarray) else self.profile.lost(seq)

    def duplicated(self, seq) -> np.ndarray:
        i = self._one(seq)
        if i < 0:
            return self.profile.duplicated(seq)
        return self._dup[i : i + 1] if isinstance(seq, np.ndarray) else self._dup[i]

    def __getattr__(self, name: str):
        return getattr(self.profile, name)


class PlantCore:
    """One simulated vehicle fed by delayed commands (see module docstring for the step order)."""

    def __init__(
        self,
        scenario: Scenario,
        split: str = "full",
        command_profile: DelayProfile | None = None,
        pop_every_substep: bool = False,
        controller_kind: str | None = None,
    ) -> None:
        s = scenario
        if split not in DELAY_ON_FOR_SPLIT:
            raise ValueError(f"split must be 'full' or 'outer', got {split!r}")
        self.scenario = s
        self.split = split
        self.code = DELAY_ON_CODES[DELAY_ON_FOR_SPLIT[split]]  # the plant step's placement code (delay/site.py)
        self.dtc = s.control_dt_s
        self.dtp = s.physics_dt_s
        self.substeps = s.substeps
        self.k_steps = control_steps(s)  # None: no end (duration_s = inf), the session runs until stopped
        self.log_every = max(1, int(round(s.log_dt_s / self.dtc)))
        self.pop_every_substep = pop_every_substep
        self.x, self.reference = initial_state(s)
        self.pp = plant_params(
            [s.vehicle], [scenario_disturbance(s)], [math.nan if s.ground_z_m is None else s.ground_z_m]
        )
        ctrl_cfg = s.controller if controller_kind is None else s.controller.with_kind(controller_kind)
        self.hold0 = initial_hold(s, ctrl_cfg, DELAY_ON_FOR_SPLIT[split])
        self.rotor = self.hold0.copy() if split == "full" else np.zeros(4)
        self.current = self.hold0.copy()
        if command_profile is None:
            command_profile = profile_from_config(s.delay, s.base_dir, source=s.source)
        self.line = DelayLine(None)
        self.set_profile(command_profile)
        self.onboard: Controller | None = None
        if split == "outer":
            self.onboard = Controller.from_config(ctrl_cfg, controller_airframe(s), self.dtc)
        self.onboard_config_seq = 0  # generation of the last onboard config applied (0: none)
        self.onboard_configs_applied = 0
        self._staged: tuple[int, OnboardConfig] | None = None
        self.events: list[str] = []  # what the core did that the shell should log (drained by it)
        self.k = 0
        self.stopped_at = -1
        self._bound_m = float(s.divergence_bound_m)
        self.divergence_stops = True  # False: only a non-finite state stops the flight (plant/crash.py)
        self.failsafe: np.ndarray | None = None  # rotor speeds forced by the watchdog, or None
        self.log = PlantLog()
        self._rotor_cmd = np.zeros(4)  # the rotor command in force [rad/s] (written by the plant step)
        self._no_loop = (np.zeros(CP_DIM), np.zeros(CS_DIM))  # split "full": no onboard loop (row, state)
        self._applied_n = 0  # line.stats.applied at the last look: a change = a new command applied
        # realtime split "outer": physics steps since the onboard loop's last tick, and the most it waits
        self._tick_timeout = self.substeps + (self.substeps + 1) // 2
        self._since_tick = self._tick_timeout  # the first step ticks (on the held trim)

    def set_profile(self, profile: DelayProfile | None) -> None:
        """Change the injected command delay (also while running); None = no injected delay."""
        self.line.profile = None if profile is None else GridProfile(profile, self.k_steps, self.dtc)

    @property
    def profile(self) -> DelayProfile | None:
        """The injected command-delay profile (None: none)."""
        p = self.line.profile
        return p.profile if isinstance(p, GridProfile) else p

    @property
    def t_s(self) -> float:
        """Sim time of the current control step [s]."""
        return self.k * self.dtc

    @property
    def ref_p(self) -> np.ndarray:
        """Reference positions of the control grid (K, 3) [m, ENU]; with no end, the chunk in memory."""
        return self.reference.p_chunk

    @property
    def complete(self) -> bool:
        """The flight reached its end: its duration, or a stop (never True for a session with no end
        that is still flying)."""
        return (self.k_steps is not None and self.k >= self.k_steps) or self.stopped_at >= 0

    done = complete  # the same property (not a second one calling it: asked twice per lockstep step)

    @property
    def length_text(self) -> str:
        """The flight's length for a log line: ``"3500 steps"`` or ``"steps without end (until SIGINT/SIGTERM)"``."""
        return "steps without end (until SIGINT/SIGTERM)" if self.k_steps is None else f"{self.k_steps} steps"

    def push_command(
        self, seq: int, values: np.ndarray, t_arrival_s: float | None = None, *, loss_drawn: bool = False
    ) -> bool:
        """A command answering state ``seq`` (sent at ``seq * control_dt``) arrived at ``t_arrival_s``
        (default: its send time, i.e. no transport, as in lockstep). A kept command that the profile
        duplicates is offered a second time, as the relay does: the copy is counted, never applied.
        ``loss_drawn``: the caller already kept it by ``line.drop_lost(seq)`` (realtime: loss at arrival)."""
        v = np.array(values, dtype=float)
        accepted = self.line.push(seq, seq * self.dtc, v, t_arrival_s, loss_drawn=loss_drawn)
        prof = self.line.profile
        if accepted and prof is not None and _any(prof.duplicated(seq)):
            self.line.push(seq, seq * self.dtc, v, t_arrival_s, loss_drawn=True)
        return accepted

    def offer_onboard_config(self, seq: int, config: OnboardConfig) -> None:
        """Stage an onboard attitude config (generation ``seq``) for the next control-step boundary.

        Raises:
            ValueError: not split "outer", or the section is wrong (layout, length, non-finite, out of
                range; ``onboard.check_section`` says which entry). Nothing is staged or changed.
        """
        if self.onboard is None:
            raise ValueError('onboard attitude config needs split "outer"')
        values = onboard_section.check_section(config.values, config.layout_id)
        self._staged = (int(seq), OnboardConfig(values, config.layout_id, config.reset))

    def _apply_onboard_config(self) -> None:
        seq, cfg = self._staged
        self._staged = None
        old = self.onboard.attitude_section
        self.onboard.set_attitude_section(cfg.values, cfg.layout_id)
        if cfg.reset:
            self.onboard.reset()
        self.onboard_config_seq = seq
        self.onboard_configs_applied += 1
        reset = " with adaptive-state reset" if cfg.reset else ""
        self.events.append(f"onboard attitude config #{seq} applied at step {self.k}{reset}: "
                           f"{onboard_section.changes(old, self.onboard.attitude_section)}")

    def onboard_status(self, config_rejected: int = 0) -> OnboardStatus:
        """The onboard loop's status for the gateway (split "outer"): last config applied, k_hat_q of
        eq (27) and the actual rotor speeds [rad/s]."""
        k_q = self.onboard.gains[1] if self.onboard is not None else 0.0
        return OnboardStatus(self.onboard_config_seq, config_rejected, k_q, self.rotor.copy())

    def _apply(self, t_now_s: float) -> bool:
        """Pop the delay line at ``t_now_s``; True if a new command became the applied one."""
        v = self.line.pop_applied(t_now_s)
        if v is not None:
            self.current = v
        n = self.line.stats.applied
        fresh = n != self._applied_n
        self._applied_n = n
        return fresh

    def _plant_steps(self, tick: bool, j0: int, j1: int) -> int:
        """The plant step (``sim.step.plant_steps``) over physics steps ``j0``..``j1`` of control step k:
        with ``tick`` the applied command becomes the rotor command first (split "outer": the onboard
        attitude loop ticks); a failsafe is the rotor command at every physics step instead. Returns the
        bound verdict after them (``sim.step.bound_verdict``)."""
        code, held = self.code, self.current
        if self.failsafe is not None:
            code, held, tick = MOTORS_DELAYED, self.failsafe, True
        elif tick and code == POSITION_DELAYED:
            self._since_tick = 0
        row, state = self._no_loop if self.onboard is None else (self.onboard.row, self.onboard.state)
        self._since_tick += j1 - j0
        return plant_steps(code, tick, row, state, self.x, self.rotor, held, self._rotor_cmd, self.k, j0, j1,
                           self.substeps, self.dtp, self.pp, 0, self.reference.p(self.k), self._bound_m)

    def _begin(self, t_now_s: float | None) -> bool:
        """Step 3 of control step k: the staged onboard config, then the newest arrived command applied.
        Returns whether the plant step turns it into rotor speeds (in realtime split "outer": only a new
        command, or the onboard loop's timeout, ticks it)."""
        if self._staged is not None:
            self._apply_onboard_config()
        fresh = self._apply(self.t_s if t_now_s is None else t_now_s)
        event_ticks = self.pop_every_substep and self.split == "outer"
        return not (event_ticks and not fresh and self._since_tick < self._tick_timeout)

    def begin_step(self, t_now_s: float | None = None) -> np.ndarray:
        """Steps 3-4 of control step k, before its first physics step (realtime): apply the newest arrived
        command; returns the rotor command in force (the plant step with no physics step)."""
        self._plant_steps(self._begin(t_now_s), 0, 0)
        return self._rotor_cmd

    def physics(self, j: int, rotor_cmd: np.ndarray, t_now_s: float | None = None) -> np.ndarray:
        """Physics step ``j`` of control step k (the plant step over that one) with ``rotor_cmd`` in force.
        With ``pop_every_substep`` (realtime) the delay line is read again at ``t_now_s`` first (split
        "full": the applied command is the rotor command; "outer": a new command ticks the onboard loop on
        the current state); returns the command used."""
        tick = False
        if j > 0 and self.pop_every_substep and t_now_s is not None:
            fresh = self._apply(t_now_s)
            tick = self.split == "full" or fresh or self._since_tick >= self._tick_timeout
        if rotor_cmd is not self._rotor_cmd:
            self._rotor_cmd[:] = rotor_cmd
        self._plant_steps(tick, j, j + 1)
        return self._rotor_cmd

    def end_step(self, verdict: int | None = None) -> None:
        """Steps 5-6: the bound verdict (``verdict``: the plant step's, if it gave one for this state), log,
        advance k."""
        k = self.k
        if verdict is None:
            verdict = bound_verdict(self.x, self.reference.p(k), self._bound_m)
        self.stopped_at = _left_bound_at(self.stopped_at, k, verdict, self.divergence_stops)
        if _log_sample_index(k, self.log_every) >= 0:
            lg = self.log
            lg.step.append(k)
            ok = self.stopped_at < 0
            x = self.x  # a column copies the row it is given (spill.py), so views go in as they are
            lg.p_enu_m.append(x[0:3] if ok else math.nan)
            lg.q_wxyz.append(x[6:10] if ok else math.nan)
            lg.rotor_rad_s.append(self.rotor if ok else math.nan)
            st = self.line.stats
            lg.applied_seq.append(st.last_seq if ok else -1)
            lg.injected_delay_s.append(st.last_injected_delay_s if ok else math.nan)
            lg.k_hat_q.append(self.onboard.gains[1] if (ok and self.onboard is not None) else math.nan)
        self.k += 1

    def step_lockstep(self) -> None:
        """One whole control step in sim time (the command for step k must have been pushed): the runner's
        plant step over all ``substeps`` physics steps, then its bound verdict."""
        self.end_step(self._plant_steps(self._begin(None), 0, self.substeps))

    def state_for_step(self) -> np.ndarray:
        return self.x.copy()
