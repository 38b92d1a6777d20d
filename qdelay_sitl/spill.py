"""Flight logs of bounded memory for sessions of any length (issue 10).

A ground-station session runs until it is stopped, so a process may not keep its flight log in Python
lists (a 250 Hz log grew the plant by ~6.5 MB a minute). ``SpillColumn`` is an append-only column of
fixed-shape rows: ``chunk_rows`` rows live in one preallocated numpy chunk; a full chunk is written to an
anonymous temporary file (unlinked at creation, so the OS reclaims it even after a SIGKILL) and the chunk
is reused. Memory stays one chunk per column however long the session runs; the disk holds the rest.

``save_npz`` writes columns (streamed from their files, never loaded whole) and plain arrays into one
``.npz`` that ``np.load`` reads exactly as one written by ``np.savez``: readers of ``plant.npz`` /
``gateway.npz`` see the same arrays as before.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import zipfile
from pathlib import Path

import numpy as np

CHUNK_ROWS = 4096  # rows kept in memory per column (4096 x 4 floats = 128 kB)


class SpillColumn:
    """Append-only column of rows of shape ``tail`` and type ``dtype``; bounded memory (see module doc).

    ``append(row)`` stores ``row`` as ``np.asarray(rows, dtype)`` would (same values, same casting), so
    ``to_array()`` equals ``np.asarray(list_of_rows, dtype).reshape(-1, *tail)``.
    """

    def __init__(self, dtype=np.float64, tail: tuple[int, ...] = (), chunk_rows: int = CHUNK_ROWS) -> None:
        if chunk_rows < 1:
            raise ValueError(f"chunk_rows must be >= 1, got {chunk_rows}")
        self.dtype = np.dtype(dtype)
        self.tail = tuple(int(n) for n in tail)
        self._chunk = np.empty((chunk_rows, *self.tail), self.dtype)
        self._rows = chunk_rows  # the chunk's capacity, kept for append (a len() call per row otherwise)
        self._i = 0  # rows in the chunk
        self._spilled = 0  # rows in the file
        self._file = None

    def append(self, row) -> None:
        """Store ``row`` (copied into the chunk: the caller may reuse or mutate it afterwards)."""
        i = self._i
        self._chunk[i] = row
        i += 1
        self._i = i
        if i == self._rows:
            self._spill()

    def _spill(self) -> None:
        if self._file is None:
            self._file = tempfile.TemporaryFile(prefix="qdelay-log-")
        self._file.seek(0, os.SEEK_END)
        self._file.write(self._chunk[: self._i].tobytes())
        self._spilled += self._i
        self._i = 0

    def __len__(self) -> int:
        return self._spilled + self._i

    @property
    def shape(self) -> tuple[int, ...]:
        return (len(self), *self.tail)

    def to_array(self) -> np.ndarray:
        """All rows as one array (loads the spilled part: for the end of a session, not per step)."""
        out = np.empty(self.shape, self.dtype)
        if self._spilled:
            self._file.seek(0)
            view = memoryview(out[: self._spilled].reshape(-1).view(np.uint8))
            n = self._file.readinto(view)
            if n != view.nbytes:
                raise OSError(f"spilled log column short read: {n} of {view.nbytes} bytes")
        out[self._spilled :] = self._chunk[: self._i]
        return out

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        a = self.to_array()
        return a if dtype is None else a.astype(dtype)

    def write_npy(self, f) -> None:
        """Write the column to the binary file ``f`` as one ``.npy`` (header, spilled rows, chunk rows)."""
        header = {"descr": np.lib.format.dtype_to_descr(self.dtype), "fortran_order": False, "shape": self.shape}
        np.lib.format.write_array_header_1_0(f, header)
        if self._spilled:
            self._file.seek(0)
            shutil.copyfileobj(self._file, f, 1 << 20)
        f.write(self._chunk[: self._i].tobytes())

    def close(self) -> None:
        """Release the temporary file (the column is empty afterwards)."""
        if self._file is not None:
            self._file.close()
            self._file = None
        self._spilled = self._i = 0


def save_npz(path: Path, **arrays) -> None:
    """Write ``arrays`` (numpy arrays, values ``np.asarray`` takes, or ``SpillColumn``) to ``path`` as an
    uncompressed ``.npz``, as ``np.savez(path, **arrays)`` would; columns are streamed from disk.
    The file appears whole or not at all (written beside it, then renamed)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp.npz")
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for name, value in arrays.items():
            with zf.open(name + ".npy", "w", force_zip64=True) as f:
                if isinstance(value, SpillColumn):
                    value.write_npy(f)
                else:
                    np.lib.format.write_array(f, np.asanyarray(value), allow_pickle=False)
    os.replace(tmp, path)
