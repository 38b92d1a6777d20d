"""A realtime process's start-up objects are frozen out of the cyclic GC (qdelay_sitl/procutil.py)."""

from __future__ import annotations

import gc
import time

from qdelay_sitl.procutil import settle_heap


def test_given_startup_objects_when_heap_settled_then_a_full_collection_no_longer_scans_them():
    junk = [[i, str(i)] for i in range(200_000)]  # start-up's long-lived objects (modules, kernels, ...)
    try:
        t0 = time.perf_counter()
        gc.collect()
        before_s = time.perf_counter() - t0
        settle_heap()
        assert gc.get_freeze_count() >= len(junk)
        t0 = time.perf_counter()
        gc.collect()
        after_s = time.perf_counter() - t0
        print(f"full collection {1e3 * before_s:.1f} ms before, {1e3 * after_s:.1f} ms after settle_heap")
        assert gc.get_freeze_count() >= len(junk)  # still frozen after a full collection
    finally:
        gc.unfreeze()  # leave the test process as it was
    assert gc.get_freeze_count() == 0
