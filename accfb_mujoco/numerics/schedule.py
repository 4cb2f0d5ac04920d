"""When windows start and restart, which supplies the estimate, and the cross-fade between two.

Time in the equations counts from a window's start. With ``windows=1`` the estimator follows the
paper: one window, restarted at window time t_max, blind for eps after each restart. With
``windows=N >= 2`` the windows are staggered by t_max/N, so that when the oldest restarts, the
next is t_max (N-1)/N old, past eps: after the first eps the estimate never has a gap. The
estimate comes from the oldest window; over the last fade = t_max/(4N) of its life it is
cross-faded linearly into the next oldest, so that a hand-over moves the estimate no more than
the noise does (two windows disagree by their noise, and a hard switch would show it as a jump).

Everything here depends on the sample times alone, never on the data.
"""

from __future__ import annotations

from .config import EstimatorConfig


class Schedule:
    """The windows' slots: start time and age of each, advanced sample by sample.

    Attributes
    ----------
    start : list of float or None
        Start time in s of the window in each slot (None: not started yet).
    age : list of float
        Window time in s of each slot at the latest sample.
    index : list of int
        Age in samples while the grid is uniform (-1 once a window has seen an irregular interval).
    """

    def __init__(self, config: EstimatorConfig) -> None:
        self.config = config
        self.tol = 1e-9 * max(config.t_max, 1.0)  # s: times closer than this are equal
        n = config.windows
        self.t0: float | None = None  # s: the run's first sample
        self.start: list[float | None] = [None] * n
        self.age = [0.0] * n
        self.prev_age = [0.0] * n
        self.index = [0] * n

    def first(self, t: float) -> None:
        """The first sample of the run starts slot 0."""
        self.t0 = t
        self._open(0, t)

    def advance(self, t: float, step: float | None) -> list[int]:
        """Age every started window to t; ``step`` is the grid's h, or None off the grid.

        Returns the started slots.
        """
        active = []
        for j, t_start in enumerate(self.start):
            if t_start is None:
                continue
            active.append(j)
            self.prev_age[j] = self.age[j]
            if step is not None and self.index[j] >= 0:
                self.index[j] += 1
                self.age[j] = self.index[j] * step
            else:
                self.index[j] = -1
                self.age[j] = t - t_start
        return active

    def supply(self) -> tuple[int, int | None, float] | None:
        """(oldest live slot, next oldest or None, the oldest's weight in [0, 1]); None while blind.

        A window is live once it is eps old.
        """
        cfg = self.config
        floor = cfg.eps - self.tol
        old = new = None  # the oldest and next oldest live slots (the first slot wins a tie)
        for j, t_start in enumerate(self.start):
            if t_start is None or self.age[j] < floor:
                continue
            if old is None or self.age[j] > self.age[old]:
                old, new = j, old
            elif new is None or self.age[j] > self.age[new]:
                new = j
        if old is None:
            return None
        if new is None or cfg.fade <= 0:
            return old, None, 1.0
        weight = min(1.0, max(0.0, (cfg.t_max - self.age[old]) / cfg.fade))
        return old, new, weight

    def resets(self, t: float) -> list[tuple[int, bool]]:
        """Slots to (re)start after the sample at t: (slot, True) for a restart at t_max, (slot, False)
        for a staggered first start. The caller reads the ending windows, then calls :meth:`open`."""
        cfg = self.config
        out = []
        for j, t_start in enumerate(self.start):
            if t_start is not None and self.age[j] >= cfg.t_max - self.tol:
                out.append((j, True))
            elif t_start is None and t - self.t0 >= j * cfg.t_max / cfg.windows - self.tol:
                out.append((j, False))
        return out

    def open(self, j: int, t: float) -> None:
        self._open(j, t)

    def _open(self, j: int, t: float) -> None:
        self.start[j] = t
        self.age[j] = self.prev_age[j] = 0.0
        self.index[j] = 0
