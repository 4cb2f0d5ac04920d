"""A progress bar on stderr, drawn only when stderr is a terminal."""

from __future__ import annotations

import sys
import time


class ProgressBar:
    """Call with the fraction done (0..1); ``close()`` ends the line. Silent when not a terminal.

    Parameters
    ----------
    label : str
        Shown before the bar.
    stream : text stream
        Where to draw (default: stderr).
    enabled : bool or None
        None draws only if ``stream`` is a terminal.
    """

    def __init__(self, label: str, stream=None, enabled: bool | None = None, width: int = 30) -> None:
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.label, self.width = label, width
        self._start = time.monotonic()
        self._shown = -1

    def __call__(self, fraction: float) -> None:
        if not self.enabled:
            return
        percent = int(100 * min(max(fraction, 0.0), 1.0))
        if percent == self._shown:
            return
        self._shown = percent
        filled = self.width * percent // 100
        elapsed = time.monotonic() - self._start
        bar = "#" * filled + "-" * (self.width - filled)
        self.stream.write(f"\r{self.label} [{bar}] {percent:3d}% {elapsed:5.1f} s")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled and self._shown >= 0:
            self.stream.write("\n")
            self.stream.flush()
