"""Sim-time progress bar on stderr (a thin wrapper around tqdm) for the runner.

Shown only when the stream is a terminal, so logs, pipes and CI output stay clean; ``force=True`` shows
it anyway. Updates are throttled here (at most ~1000 bar updates per run) so calling
:meth:`SimProgress.update_to` every control step costs almost nothing.

Usage::

    with SimProgress(total_s=60.0, desc="reproduce (33 runs)") as bar:
        while t < 60.0:
            ...
            bar.update_to(t)
"""

from __future__ import annotations

import sys
from typing import TextIO

_BAR_FORMAT = "{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} sim-s [{elapsed}<{remaining}]"


def _is_tty(stream: TextIO) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False


class SimProgress:
    """Progress over sim time [s] from 0 to ``total_s``.

    Args:
        total_s: sim time at which the job is complete [s], > 0.
        desc: label in front of the bar.
        force: show the bar even when ``stream`` is not a terminal.
        stream: where to draw; ``sys.stderr`` (looked up at construction) by default.
    """

    def __init__(
        self, total_s: float, desc: str = "sim", *, force: bool = False, stream: TextIO | None = None
    ) -> None:
        if not (total_s > 0.0 and total_s < float("inf")):
            raise ValueError(f"total_s must be a positive finite number of seconds, got {total_s}")
        self._stream = sys.stderr if stream is None else stream
        self.enabled = force or _is_tty(self._stream)
        self.total_s = float(total_s)
        self._shown_s = 0.0
        self._min_step_s = self.total_s / 1000.0
        self._bar = None
        if self.enabled:  # tqdm imported only to draw (a piped or logged run never does)
            from tqdm import tqdm

            self._bar = tqdm(
                total=self.total_s,
                desc=desc,
                file=self._stream,
                bar_format=_BAR_FORMAT,
                leave=True,
                dynamic_ncols=True,
            )

    def update_to(self, t_s: float) -> None:
        """Advance the bar to sim time ``t_s`` [s]. Never moves backwards; clamps at ``total_s``."""
        if not self.enabled:
            return
        t = min(float(t_s), self.total_s)
        if t - self._shown_s >= self._min_step_s or (t >= self.total_s > self._shown_s):
            self._bar.update(t - self._shown_s)
            self._shown_s = t

    def close(self) -> None:
        """Finish the bar (idempotent)."""
        if self._bar is not None:
            self._bar.close()

    def __enter__(self) -> SimProgress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
