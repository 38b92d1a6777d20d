"""The ranges values are checked against where they enter, each derived from what the code does with it.

A value inside these limits can be run to its end: none of them makes an array that does not fit in
memory, a buffer that overflows or an integer that does not fit its type later.
"""

from __future__ import annotations

MAX_PORT = 65535  # a UDP / TCP port

# A payload [kg]: far above what any quadrotor this models lifts (the paper airframe's four rotors at their
# speed limit lift 4.9 kg in all), so a larger value is a typo, not an experiment; 1e300 kg would overflow
# the dynamics' squares to inf before the run could say it diverged.
MAX_PAYLOAD_KG = 1000.0

# Commands the delay line holds in flight (``qdelay_sitl.delay.line.DelayLine``'s default ``max_pending``,
# the plant's command line): a delay profile's largest delay must fit in it at the control rate, i.e.
# max_delay_s <= DELAY_LINE_SLOTS * control_dt_s (4.096 s at 1 kHz, 16.4 s at 250 Hz).
DELAY_LINE_SLOTS = 4096

# Control steps of one run (duration_s / control_dt_s). Every run precomputes its reference on the control
# grid (p, v, a, yaw: 88 B a step with its times), the batched runner also each run's delay and applied
# command per step (16 B a step a run): 20 million steps are 1.8 GB of reference, 5.5 h at 1 kHz. Longer
# flights: a realtime session with duration_s = inf (reference in bounded chunks, until stopped).
MAX_CONTROL_STEPS = 20_000_000

# Any delay-valued key of a delay profile [s] (delays, jitter widths and offsets, trace rows), before its
# scenario's control rate is known: an hour, far beyond any delay line (the scenario's check is tighter).
MAX_DELAY_S = 3600.0

# Loss bursts [samples]: the loss model looks back burst_max_length samples from every sequence number
# (an int64 array of that length), so 1e6 samples are 8 MB a look-up.
MAX_BURST_SAMPLES = 1_000_000

# The log period [s] (a run logs every round(log_dt_s / control_dt_s) control steps).
MAX_LOG_DT_S = 3600.0
