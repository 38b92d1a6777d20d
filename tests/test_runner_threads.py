"""The in-process runner's two kernels (issue 24): a batch's numbers do not depend on the number of threads
its parallel loop runs on (``numba.set_num_threads``, a sweep worker's share), a run alone (the serial
kernel) flies what it flies in a batch (``tests/test_runner.py``), and the yaw, logged in the kernel, is the
flown attitude's."""

import dataclasses

import numba
import numpy as np

from qdelay_sitl.config.scenarios import load_scenario
from qdelay_sitl.sim.runner import RunSpec, run_batch

SHORT = {"duration_s": 2.0}


def _specs() -> list[RunSpec]:
    return [RunSpec(load_scenario(name, overrides=SHORT), kind)
            for name in ("table1/0", "table1/0.7", "table2/0.2") for kind in ("adaptive", "lee")]


def _arrays(r) -> list[np.ndarray]:
    return [r.p_enu_m, r.yaw_rad, r.k_hat_p, r.rotor_speed_rad_s, r.delay_s, np.array(r.rmse_m)]


def test_a_batch_on_one_thread_and_on_every_thread_gives_the_same_numbers():
    specs = _specs()
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = run_batch(specs)
    finally:
        numba.set_num_threads(before)
    many = run_batch(specs)
    for a, b in zip(one, many, strict=True):
        assert all(np.array_equal(x, y, equal_nan=True) for x, y in zip(_arrays(a), _arrays(b), strict=True))
    assert not np.array_equal(one[0].p_enu_m, one[2].p_enu_m)  # the runs differ: not copies of one


def test_the_logged_yaw_is_the_flown_attitudes_and_nan_once_a_run_left_its_bound():
    s = load_scenario("table1/0", overrides=SHORT)
    (r,) = run_batch([RunSpec(s, "adaptive")])
    assert np.all(np.isfinite(r.yaw_rad))
    assert np.max(np.abs(r.yaw_rad - r.yaw_ref_rad)) < 0.05  # a bounded run tracks the yaw reference
    off = dataclasses.replace(s, divergence_bound_m=1e-4)  # the first step's error is already over it
    (gone,) = run_batch([RunSpec(off, "adaptive")])
    assert gone.diverged and np.isnan(gone.yaw_rad[-1])
