"""P of a loop's gains is SciPy's, kept on disk beside the numba cache (control/lyapunov.py)."""

import os
import subprocess
import sys

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st
from numba.core import config as numba_config

from qdelay_sitl.control import lyapunov

GAINS = (np.array([1.0, 2.0, 3.0]), np.array([1.5, 1.5, 2.5]), np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]))


@pytest.fixture
def cache_dir(tmp_path, monkeypatch):
    """Numba's cache (and so P's) in a folder of the test's own: NUMBA_CACHE_DIR, as numba reads it."""
    monkeypatch.setattr(numba_config, "CACHE_DIR", str(tmp_path))
    return tmp_path


def scipy_p(k1, k2, q):
    """What lyapunov_p returned before it kept P on disk: SciPy's solve of A^T P + P A = -Q, symmetrised."""
    a = np.zeros((6, 6))
    a[0:3, 3:6] = np.eye(3)
    a[3:6, 0:3] = -np.diag(k1)
    a[3:6, 3:6] = -np.diag(k2)
    p = scipy.linalg.solve_continuous_lyapunov(a.T, -np.diag(q))
    return 0.5 * (p + p.T)


def files(folder):
    return sorted(folder.rglob("lyapunov/*.bin"))


def solves(monkeypatch):
    """A list that records each call of SciPy (the cache's miss path)."""
    calls = []
    real = lyapunov._solve

    def counted(a_t, q):
        calls.append(1)
        return real(a_t, q)

    monkeypatch.setattr(lyapunov, "_solve", counted)
    return calls


def test_a_second_call_with_the_same_gains_reads_p_from_the_cache_and_does_not_solve(cache_dir, monkeypatch):
    calls = solves(monkeypatch)
    first = lyapunov.lyapunov_p(*GAINS)
    assert len(calls) == 1 and len(files(cache_dir)) == 1
    second = lyapunov.lyapunov_p(*GAINS)
    assert len(calls) == 1, "the cached P was solved again"
    assert second.tobytes() == first.tobytes() == scipy_p(*GAINS).tobytes()


def test_changed_gains_miss_the_cache_and_get_their_own_file(cache_dir, monkeypatch):
    calls = solves(monkeypatch)
    lyapunov.lyapunov_p(*GAINS)
    k1, k2, q = GAINS
    changed = lyapunov.lyapunov_p(np.nextafter(k1, 10.0), k2, q)  # one ulp of K1 is another key
    assert len(calls) == 2 and len(files(cache_dir)) == 2
    assert changed.tobytes() == scipy_p(np.nextafter(k1, 10.0), k2, q).tobytes()


def test_another_scipy_version_is_another_key(cache_dir, monkeypatch):
    calls = solves(monkeypatch)
    lyapunov.lyapunov_p(*GAINS)
    lyapunov._environment.cache_clear()
    monkeypatch.setattr(sys.modules["scipy"], "__version__", "0.0.0-other")
    try:
        lyapunov.lyapunov_p(*GAINS)
    finally:
        lyapunov._environment.cache_clear()
    assert len(calls) == 2 and len(files(cache_dir)) == 2


@pytest.mark.parametrize("damage", ["truncated", "flipped", "empty", "longer"])
def test_a_damaged_cache_file_falls_back_to_scipy_and_is_written_again(cache_dir, monkeypatch, damage):
    lyapunov.lyapunov_p(*GAINS)
    (path,) = files(cache_dir)
    good = path.read_bytes()
    bad = {"truncated": good[:-5], "flipped": good[:-1] + bytes([good[-1] ^ 1]), "empty": b"",
           "longer": good + b"\0"}[damage]
    path.write_bytes(bad)
    calls = solves(monkeypatch)
    p = lyapunov.lyapunov_p(*GAINS)
    assert len(calls) == 1, "a damaged file was read as P"
    assert p.tobytes() == scipy_p(*GAINS).tobytes()
    assert path.read_bytes() == good, "the damaged file was not written again"
    assert files(cache_dir) == [path], "a temporary file was left behind"


def test_an_unwritable_cache_folder_still_gives_scipys_p(cache_dir, monkeypatch):
    monkeypatch.setattr(lyapunov, "cache_file", lambda key: cache_dir / "no" / "such" / "folder" / "p.bin")
    assert lyapunov.lyapunov_p(*GAINS).tobytes() == scipy_p(*GAINS).tobytes()
    monkeypatch.setattr(lyapunov, "cache_file", lambda key: None)  # numba found no cache folder at all
    assert lyapunov.lyapunov_p(*GAINS).tobytes() == scipy_p(*GAINS).tobytes()


gain = st.floats(0.05, 50.0, allow_nan=False)


@settings(max_examples=40, deadline=None)
@given(st.lists(gain, min_size=3, max_size=3), st.lists(gain, min_size=3, max_size=3),
       st.lists(gain, min_size=6, max_size=6))
def test_p_is_scipys_to_the_bit_solved_or_read(tmp_path_factory, k1, k2, q):
    numba_config.CACHE_DIR, before = str(tmp_path_factory.mktemp("numba")), numba_config.CACHE_DIR
    try:
        k1, k2, q = np.array(k1), np.array(k2), np.array(q)
        want = scipy_p(k1, k2, q).tobytes()
        assert lyapunov.lyapunov_p(k1, k2, q).tobytes() == want  # solved, and written
        assert lyapunov.lyapunov_p(k1, k2, q).tobytes() == want  # read
    finally:
        numba_config.CACHE_DIR = before


_FRESH = """
import sys
import numpy as np
from qdelay_sitl.control.lyapunov import lyapunov_p
p = lyapunov_p(np.array([1.0, 2.0, 3.0]), np.array([1.5, 1.5, 2.5]), np.arange(1.0, 7.0))
print("scipy.linalg" in sys.modules, p.tobytes().hex())
"""


def test_a_fresh_process_reads_the_cached_p_without_importing_scipy_linalg(tmp_path):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    runs = [subprocess.run([sys.executable, "-c", _FRESH], env=env, capture_output=True, text=True,
                           timeout=300, check=True).stdout.split() for _ in range(2)]
    assert runs[0][0] == "True" and runs[1][0] == "False", runs  # the first solves, the second reads
    assert runs[0][1] == runs[1][1] == scipy_p(*GAINS).tobytes().hex()
