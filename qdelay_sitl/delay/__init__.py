"""Delay of the control-input link, eq (2): the input applied at time t is u(t - h(t)).

Pure kernels (no I/O except reading a CSV trace and ``DelayProfile.to_csv``), shared by the in-process
runner (sim time) and the plant process (wall time). Times are float seconds on the caller's clock, counted
from the run's start for the time-dependent profiles.

Profiles (``DelayProfile``, built directly or by ``profile_from_config``): a base h(t) -- ``constant``,
``paper_variable`` (our reconstruction of Figure 4, h(t) = 0.4 (1 - cos(2 pi t / 20 s)) s, see ``bases``),
``trace`` (CSV ``t,h``, linear interpolation, held at the ends) -- plus optional seeded uniform/gaussian
jitter, packet loss (with optional bursts) and duplication. Jitter, loss and duplication are pure functions
of (seed, seq), so an online caller drawing one sample at a time gets exactly what a vectorised caller gets.

The delay-line rule (``schedule`` and ``DelayLine`` implement it identically):

1. A sample with sequence number seq, sent at t_send with delay h = ``profile.delays_s(t_send, seq)``,
   arrives at t_send + h (in a process: measured arrival time + h). Lost samples never arrive.
2. At time t the applied value is the one with the HIGHEST seq among the samples that have arrived by t
   (arrival <= t + 1 ns): a zero-order hold on the newest input.
3. A newer input is never replaced by an older one. When h falls faster than time advances (dh/dt < -1
   between two samples, possible with jitter or a steep trace), a later sample overtakes an earlier one;
   the earlier one, arriving after a newer one, is discarded and counted as out_of_order.
4. Before anything has arrived the applied value is None (``DelayLine``) / index -1 (``schedule``); the
   caller decides the initial hold value.
5. A duplicated sample never changes the applied value (same seq and value as one already held or older).

What the paper leaves open and we chose: h is attached to each sample at its send time (a network model),
whereas eq (2) indexes h by the application time. For a constant h they coincide. For a time-varying h the
delay seen at application time t is h~(t) = h(t - h~(t)): same range, and over whole periods of
``paper_variable`` the same time-mean 0.4 s (change of variable t = s + h(s); the boundary terms cancel
when h(end) = h(start)).
"""

from qdelay_sitl.delay.bases import (
    PAPER_DEFAULT_PERIOD_S,
    PAPER_MAX_S,
    PAPER_MEAN_S,
    BaseDelay,
    ConstantDelay,
    PaperVariableDelay,
    TraceDelay,
    read_trace_csv,
)
from qdelay_sitl.delay.from_config import profile_from_config
from qdelay_sitl.delay.line import DelayLine, DelayLineStats
from qdelay_sitl.delay.noise import DuplicationModel, GaussianJitter, Jitter, LossModel, UniformJitter
from qdelay_sitl.delay.profile import DelayProfile
from qdelay_sitl.delay.schedule import ARRIVAL_TOL_S, schedule

__all__ = [
    "ARRIVAL_TOL_S",
    "PAPER_DEFAULT_PERIOD_S",
    "PAPER_MAX_S",
    "PAPER_MEAN_S",
    "BaseDelay",
    "ConstantDelay",
    "DelayLine",
    "DelayLineStats",
    "DelayProfile",
    "DuplicationModel",
    "GaussianJitter",
    "Jitter",
    "LossModel",
    "PaperVariableDelay",
    "TraceDelay",
    "UniformJitter",
    "profile_from_config",
    "read_trace_csv",
    "schedule",
]
