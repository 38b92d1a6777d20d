"""Per-axis RMSE and divergence test (qdelay_sitl.sim.metrics)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from qdelay_sitl.sim.metrics import DIVERGENCE_BOUND_M, diverged, rmse_per_axis

finite = st.floats(min_value=-50.0, max_value=50.0, allow_nan=False, allow_infinity=False)


def _run(k: int = 11) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.linspace(0.0, 1.0, k)
    p_ref = np.column_stack([np.cos(t), np.sin(t), t])
    return p_ref.copy(), p_ref, t


@settings(max_examples=50, deadline=None)
@given(dx=finite, dy=finite, dz=finite)
def test_given_constant_offset_then_rmse_is_its_magnitude_per_axis(dx, dy, dz):
    p, p_ref, t = _run()
    p = p + np.array([dx, dy, dz])
    assert rmse_per_axis(p, p_ref, t) == pytest.approx((abs(dx), abs(dy), abs(dz)), rel=1e-9, abs=1e-12)


def test_given_known_errors_then_rmse_matches_hand_computation():
    t = np.array([0.0, 1.0, 2.0, 3.0])
    p_ref = np.zeros((4, 3))
    p = np.array([[1.0, 0.0, 0.0], [-1.0, 2.0, 0.0], [1.0, 0.0, 0.0], [-1.0, 0.0, 4.0]])
    x, y, z = rmse_per_axis(p, p_ref, t)
    assert (x, y, z) == pytest.approx((1.0, np.sqrt(4.0 / 4), np.sqrt(16.0 / 4)))


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_rmse_does_not_depend_on_sample_order(seed):
    rng = np.random.default_rng(seed)
    p, p_ref, t = _run(20)
    p = p + rng.normal(size=p.shape)
    perm = rng.permutation(t.size)
    assert rmse_per_axis(p[perm], p_ref[perm], t[perm]) == pytest.approx(rmse_per_axis(p, p_ref, t))


def test_given_t_start_then_only_later_samples_count():
    t = np.array([0.0, 0.5, 1.0, 1.5])
    p_ref = np.zeros((4, 3))
    p = np.zeros((4, 3))
    p[:2] = 100.0  # a large initial transient ...
    p[2:, 0] = 0.3  # ... then a steady 0.3 m error in x
    assert rmse_per_axis(p, p_ref, t, t_start_s=1.0) == pytest.approx((0.3, 0.0, 0.0))
    assert rmse_per_axis(p, p_ref, t)[0] > 50.0  # default window includes the transient


def test_given_nan_position_then_rmse_is_not_finite_and_run_diverged():
    p, p_ref, t = _run()
    p[3, 1] = np.nan
    assert not np.isfinite(rmse_per_axis(p, p_ref, t)[1])
    assert diverged(p, p_ref)


@pytest.mark.parametrize(
    ("p_shape", "ref_shape", "t_len"),
    [((5, 2), (5, 2), 5), ((5, 3), (4, 3), 5), ((5, 3), (5, 3), 4)],
)
def test_mismatched_shapes_raise_clear_errors(p_shape, ref_shape, t_len):
    with pytest.raises(ValueError, match="shape"):
        rmse_per_axis(np.zeros(p_shape), np.zeros(ref_shape), np.zeros(t_len))


def test_empty_window_raises():
    p, p_ref, t = _run()
    with pytest.raises(ValueError, match="no samples"):
        rmse_per_axis(p, p_ref, t, t_start_s=5.0)


def test_given_bounded_error_then_not_diverged():
    p, p_ref, _ = _run()
    p[:, 2] += 0.999 * DIVERGENCE_BOUND_M
    assert not diverged(p, p_ref)


def test_given_error_norm_above_bound_at_one_sample_then_diverged():
    p, p_ref, _ = _run()
    # each component below the bound, the norm above it
    p[7] += np.full(3, 0.6 * DIVERGENCE_BOUND_M)
    assert diverged(p, p_ref)
    assert not diverged(p, p_ref, bound_m=2.0 * DIVERGENCE_BOUND_M)


def test_given_inf_reference_then_diverged():
    p, p_ref, _ = _run()
    p_ref = p_ref.copy()
    p_ref[0, 0] = np.inf
    assert diverged(p, p_ref)


@pytest.mark.parametrize("bound", [0.0, -1.0, np.nan, np.inf])
def test_invalid_bound_raises(bound):
    p, p_ref, _ = _run()
    with pytest.raises(ValueError, match="bound_m"):
        diverged(p, p_ref, bound_m=bound)
