"""P of the Lyapunov equation ``A^T P + P A = -Q`` (eqs 12-13, 24-25), solved by SciPy and kept on disk.

P depends only on a loop's configured gains (K1, K2, Q), yet solving it took the import of ``scipy.linalg``
in every process that builds a controller row: its package ``__init__`` loads much of SciPy, NumPy's f2py,
ma and testing with it, more CPU than the 10 s flight of a warm ``qdelay-sitl run``. So the solution SciPy
gives is stored beside the numba cache of this module (``jit.cache_folder``: ``NUMBA_CACHE_DIR``, the
package's ``__pycache__`` or numba's user-wide cache), under a key over everything that decides its bits:

- the exact bytes (dtype, shape, values) of both matrices handed to ``scipy.linalg.solve_continuous_lyapunov``;
- SciPy's and NumPy's versions (their LAPACK, BLAS and the products the solver makes), the byte order and
  the code generator's triple, CPU name and features, as numba keys its kernels (the BLAS kernels a
  LAPACK picks depend on the CPU);
- this file's contents (how P is made from the solution).

A process whose gains were solved before reads 288 bytes and never imports ``scipy.linalg``; new gains, a
new SciPy or a missing, truncated or corrupted file (each file carries a SHA-256 over its key and its P)
call SciPy, as every process did before, and the file is written again (atomically: a temporary file
renamed into place, so a reader never sees half of one). A folder that cannot be written is no error:
SciPy's P is returned, uncached.
"""

from __future__ import annotations

import functools
import hashlib
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

_N = 6  # the error state (e, e_dot) of one loop
_P_BYTES = _N * _N * 8  # float64


def _solve(a_t: np.ndarray, q: np.ndarray) -> np.ndarray:
    """SciPy's solution: ``solve_continuous_lyapunov(A^T, -Q)``, symmetrised."""
    import scipy.linalg  # here, on a cache miss only: its import is the cost this module saves

    # scipy solves A X + X A^H = Q; with A -> A^T this is A^T P + P A = -Q.
    p = scipy.linalg.solve_continuous_lyapunov(a_t, q)
    return 0.5 * (p + p.T)


def lyapunov_p(k1: np.ndarray, k2: np.ndarray, q_diag: np.ndarray) -> np.ndarray:
    """P > 0 solving ``A^T P + P A = -Q`` for ``A = A_1 + B_1 = [[0, I], [-K1, -K2]]`` (eqs 12-13, 24-25),
    SciPy's solution, read from the disk cache when these gains were solved before (module docstring)."""
    a = np.zeros((_N, _N))
    a[0:3, 3:6] = np.eye(3)
    a[3:6, 0:3] = -np.diag(k1)
    a[3:6, 3:6] = -np.diag(k2)
    a_t, q = a.T, -np.diag(q_diag)
    key = _key(a_t, q)
    path = cache_file(key)
    p = _read(path, key) if path is not None else None
    if p is None:
        p = _solve(a_t, q)
        if path is not None:
            _write(path, key, p)
    return p


def _key(a_t: np.ndarray, q: np.ndarray) -> bytes:
    h = hashlib.sha256()
    for part in _environment():
        h.update(part.encode())
        h.update(b"\0")
    for m in (a_t, q):
        h.update(f"{m.dtype.str}{m.shape}".encode())
        h.update(np.ascontiguousarray(m).tobytes())
    return h.digest()


@functools.cache
def _environment() -> tuple[str, ...]:
    """What decides P's bits besides the matrices (module docstring), once per process."""
    import scipy  # the package only (numba imports it at its own import): not scipy.linalg
    from numba.core.registry import cpu_target

    triple, cpu, features = cpu_target.target_context.codegen().magic_tuple()
    return ("scipy", scipy.__version__, "numpy", np.__version__, sys.byteorder, triple, cpu, features,
            hashlib.sha256(Path(__file__).read_bytes()).hexdigest())


def cache_file(key: bytes) -> Path | None:
    """Where P of ``key`` is kept: ``lyapunov/<key>.bin`` in this module's numba cache folder (one file of
    320 bytes per set of gains solved; None: numba has no folder)."""
    from qdelay_sitl.jit import cache_folder

    folder = cache_folder(lyapunov_p)
    return folder / "lyapunov" / f"{key.hex()[:32]}.bin" if folder is not None else None


def _read(path: Path, key: bytes) -> np.ndarray | None:
    """P from ``path``, or None if it is missing, of another size, or its checksum is not its key's and P's."""
    try:
        data = path.read_bytes()
    except OSError:
        return None
    digest, payload = data[:32], data[32:]
    if len(payload) != _P_BYTES or hashlib.sha256(key + payload).digest() != digest:
        return None
    return np.frombuffer(payload, dtype=np.float64).reshape(_N, _N).copy()


def _write(path: Path, key: bytes, p: np.ndarray) -> None:
    payload = np.ascontiguousarray(p, dtype=np.float64).tobytes()
    data = hashlib.sha256(key + payload).digest() + payload
    try:
        path.parent.mkdir(exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(data)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    except OSError:
        return  # a read-only cache folder: SciPy's P, uncached (the next process solves it again)
