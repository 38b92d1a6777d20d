"""Realtime cost of the full split's delay check (control/delay_check.py): Controller.step with it on vs off.

measured_full flies hover-to-step at 1 kHz with 0.2 s on the motor commands (a Python delay line, the told
age echoed exact); its measured states are recorded, then replayed into two controllers built from the same
config, one with ``delay_check = "rates"`` (as shipped) and one with ``"off"``, in alternating blocks of
--steps calls (side by side, the same inputs). Prints the median per-call time of each [us], their
difference and ratio (never asserts). The gateway calls Controller.step once per control period (up to
1 kHz: 1000 us a step).

Usage: .venv/bin/python benchmarks/bench_delay_check.py [--steps 5000] [--repeats 7]
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import statistics
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from qdelay_sitl.config.scenarios import load_scenario, resolve_controller_config  # noqa: E402
from qdelay_sitl.control.api import Controller, Reference  # noqa: E402
from qdelay_sitl.control.params import load_controller_config  # noqa: E402
from qdelay_sitl.model.dynamics import Plant  # noqa: E402

DELAY_S = 0.2


def _controller(cfg, sc, check: str) -> Controller:
    cfg = dataclasses.replace(cfg, motor_predictor=dataclasses.replace(cfg.motor_predictor, delay_check=check))
    return Controller(cfg.with_kind("adaptive"), sc.vehicle, sc.control_dt_s)


def _record(ctrl: Controller, sc, steps: int) -> list[np.ndarray]:
    """The measured states of a closed loop flown by ``ctrl`` (0.2 s on the motor commands)."""
    dt = sc.control_dt_s
    d = round(DELAY_S / dt)
    plant = Plant(sc.vehicle, None, None, sc.physics_dt_s)
    hover = np.full(4, sc.vehicle.hover_rotor_speed_rad_s)
    line = collections.deque([hover] * d)
    ref = Reference.hold((1.0, 1.0, 1.0))
    xs = []
    for _ in range(steps):
        xs.append(plant.x.copy())
        ctrl.motor_echo(DELAY_S)
        line.append(ctrl.step(0.0, plant.x, ref))
        plant.step(line.popleft())
    return xs


def _block(ctrl: Controller, xs: list[np.ndarray]) -> float:
    """Per-call wall [s] of motor_echo + step over the recorded states (from a reset controller)."""
    ctrl.reset()
    ref = Reference.hold((1.0, 1.0, 1.0))
    t0 = time.perf_counter()
    for x in xs:
        ctrl.motor_echo(DELAY_S)
        ctrl.step(0.0, x, ref)
    return (time.perf_counter() - t0) / len(xs)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=5000, help="control steps per block (1 kHz: 5000 = 5 s)")
    ap.add_argument("--repeats", type=int, default=7)
    a = ap.parse_args()
    sc = load_scenario("table2/0.2")
    cfg = load_controller_config(resolve_controller_config("measured_full"))
    on, off = _controller(cfg, sc, "rates"), _controller(cfg, sc, "off")
    xs = _record(on, sc, a.steps)
    _block(on, xs[:50]), _block(off, xs[:50])  # warm-up (numba)
    t_on, t_off = [], []
    for _ in range(a.repeats):  # alternating: the machine's load falls on both alike
        t_on.append(_block(on, xs))
        t_off.append(_block(off, xs))
    m_on, m_off = statistics.median(t_on), statistics.median(t_off)
    print(f"Controller.step (+ motor_echo), measured_full, {1 / sc.control_dt_s:g} Hz, {DELAY_S:g} s on the "
          f"motor commands, {a.repeats} alternating blocks of {a.steps} calls, medians per call:")
    print(f"  delay_check on {m_on * 1e6:.1f} us | off {m_off * 1e6:.1f} us | the check adds "
          f"{(m_on - m_off) * 1e6:.1f} us ({m_on / m_off:.2f}x)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
