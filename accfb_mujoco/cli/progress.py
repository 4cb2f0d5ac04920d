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
        self._detail: str | None = None

    def __call__(self, fraction: float, detail: str | None = None) -> None:
        """Draw ``fraction`` done; with ``detail`` (e.g. "3/8 settings") the estimated time left follows it."""
        if not self.enabled:
            return
        percent = int(100 * min(max(fraction, 0.0), 1.0))
        if percent == self._shown and detail == self._detail:
            return
        self._shown, self._detail = percent, detail
        filled = self.width * percent // 100
        elapsed = time.monotonic() - self._start
        bar = "#" * filled + "-" * (self.width - filled)
        text = f"\r{self.label} [{bar}] {percent:3d}% {elapsed:5.1f} s"
        if detail is not None:
            left = f"{elapsed * (1 - fraction) / fraction:.0f} s left" if fraction > 0 else "time left unknown"
            text += f", {detail}, {left}"
        self.stream.write(text + "\033[K")  # and clear what a longer line left
        self.stream.flush()

    def note(self, line: str) -> None:
        """Print ``line`` on a line of its own (the bar, if drawn, is redrawn under it at the next call)."""
        if self.enabled and self._shown >= 0:
            self.stream.write("\r\033[K")
            self._shown = -1
        print(line, file=self.stream, flush=True)

    def close(self) -> None:
        if self.enabled and self._shown >= 0:
            self.stream.write("\n")
            self.stream.flush()
