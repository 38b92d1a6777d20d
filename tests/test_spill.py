"""Bounded flight logs (qdelay_sitl/spill.py) and the plant's bounded age statistics (plant/link.py)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from plant.core import PlantLog
from plant.link import AGE_BIN_EDGES_S, AgeStats, histogram_percentile
from qdelay_sitl.spill import SpillColumn, save_npz

floats = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=60, deadline=None)
@given(rows=st.lists(st.lists(floats, min_size=3, max_size=3), max_size=60), chunk=st.integers(1, 9))
def test_given_rows_when_appended_to_a_chunked_column_then_it_equals_the_list_log(rows, chunk):
    col = SpillColumn(float, (3,), chunk_rows=chunk)
    for r in rows:
        col.append(np.array(r))
    want = np.asarray(rows, float).reshape(-1, 3)
    np.testing.assert_array_equal(col.to_array(), want)  # NaN == NaN here
    assert len(col) == len(rows) and col.shape == want.shape
    np.testing.assert_array_equal(np.asarray(col), want)


@settings(max_examples=40, deadline=None)
@given(ints=st.lists(st.integers(-(2**63), 2**63 - 1), max_size=50), chunk=st.integers(1, 7),
       scalars=st.lists(floats, max_size=50))
def test_given_columns_when_saved_then_np_load_reads_what_np_savez_writes(tmp_path_factory, ints, chunk, scalars):
    d = tmp_path_factory.mktemp("npz")
    ci, cf = SpillColumn(np.int64, chunk_rows=chunk), SpillColumn(float, chunk_rows=chunk)
    for v in ints:
        ci.append(v)
    for v in scalars:
        cf.append(v)
    save_npz(d / "a.npz", i=ci, f=cf, plain=np.arange(5.0), meta='{"x": 1}')
    np.savez(d / "b.npz", i=np.asarray(ints, np.int64), f=np.asarray(scalars, float), plain=np.arange(5.0),
             meta='{"x": 1}')
    with np.load(d / "a.npz") as a, np.load(d / "b.npz") as b:
        assert sorted(a.files) == sorted(b.files)
        for k in b.files:
            assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape
            np.testing.assert_array_equal(a[k], b[k])


def test_given_a_long_log_when_appending_then_memory_stays_one_chunk_and_the_rest_is_on_disk():
    col = SpillColumn(float, (4,), chunk_rows=128)
    for i in range(10_000):
        col.append(np.full(4, float(i)))
    assert col._chunk.nbytes == 128 * 4 * 8  # the in-memory part never grew
    a = col.to_array()
    assert a.shape == (10_000, 4) and a[9_999, 0] == 9_999.0 and a[0, 3] == 0.0
    col.append(np.zeros(4))  # still appendable after a read
    assert len(col) == 10_001 and col.to_array()[-2, 0] == 9_999.0
    col.close()
    assert len(col) == 0


def test_given_plant_log_when_columns_taken_then_the_npz_names_and_shapes_are_the_list_logs():
    lg = PlantLog()
    assert set(lg.as_arrays()) == {"step", "p_enu_m", "q_wxyz", "rotor_rad_s", "applied_seq",
                                   "injected_delay_s", "k_hat_q"}
    empty = lg.as_arrays()
    assert empty["p_enu_m"].shape == (0, 3) and empty["step"].dtype == np.int64
    lg.step.append(3)
    lg.p_enu_m.append(np.full(3, math.nan))
    assert lg.as_arrays()["step"].tolist() == [3] and np.isnan(lg.as_arrays()["p_enu_m"]).all()


@settings(max_examples=80, deadline=None)
@given(ages=st.lists(st.one_of(st.floats(0.0, 0.0099), st.floats(0.0101, 0.099), st.floats(0.101, 1.99)),
                     min_size=1, max_size=300), q=st.sampled_from([1, 50, 90, 99]))
def test_given_ages_below_2s_when_live_percentile_taken_then_it_is_within_one_bin_of_the_exact(ages, q):
    """Exact = the sample of rank ceil(q n / 100) (numpy's inverted CDF): the histogram answers a point
    of that sample's bin (0.1 ms wide below 10 ms, 1 ms below 100 ms, 10 ms below 2 s)."""
    s = AgeStats(chunk_rows=16)
    for i, a in enumerate(ages):
        s.sent(i, 100.0)
        s.answered(i, 100.0 + a)
    exact = float(np.percentile(np.asarray(ages), q, method="inverted_cdf"))
    width = 1e-4 if exact < 0.01 else 1e-3 if exact < 0.1 else 1e-2
    assert abs(s.percentile(q) - exact) <= width + 1e-12
    np.testing.assert_array_equal(s.samples, np.asarray([100.0 + a - 100.0 for a in ages]))


def test_given_no_counts_when_percentile_taken_then_nan():
    assert math.isnan(histogram_percentile(np.zeros(len(AGE_BIN_EDGES_S) - 1, np.int64), AGE_BIN_EDGES_S, 50))
