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

_NONE: list = []  # no slot to start (shared, never changed)


class Schedule:
    """The windows' slots: start time and age of each, advanced sample by sample.

    Attributes
    ----------
    start : list of float or None
        Start time in s of the window in each slot (None: not started yet).
    age : list of float
        Window time in s of each slot at the latest sample.
    index : list of int
        Age in samples while the grid is uniform (-1 once a window has seen an irregular interval;
        0 for a slot not started).

    Notes
    -----
    The started slots are kept oldest first (:attr:`order`, by start time, the first slot first
    on a tie). Ages decrease along it, so the live windows (at least eps old) are its first
    ones, and so are the windows at t_max: each decision of a sample looks at one or two slots,
    whatever the number of windows.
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
        self.order: list[int] = []  # started slots, oldest first
        self.active: list[int] = []  # started slots, in slot order
        self._waiting = list(range(1, n))  # slots not started yet (slot 0 starts with the run)
        self._live_from = config.eps - self.tol  # s: a window supplies from this age
        self._ends_at = config.t_max - self.tol  # s: a window restarts at this age
        self._fade = config.fade
        self.supplied: tuple | None = None  # supply() at the latest sample
        self.due: list = _NONE  # resets() at the latest sample

    def first(self, t: float) -> None:
        """The first sample of the run starts slot 0."""
        self.t0 = t
        self._open(0, t)

    def advance(self, t: float, step: float | None) -> list[int]:
        """Age every started window to t; ``step`` is the grid's h, or None off the grid.

        Returns the started slots, in slot order (the list is the schedule's own: do not change
        it). Then :attr:`supplied` and :attr:`due` hold this sample's decisions.
        """
        index, age = self.index, self.age
        for j in self.active:
            i = index[j]
            if step is not None and i >= 0:
                index[j] = i + 1
                age[j] = (i + 1) * step
            else:
                self.prev_age[j] = age[j]
                index[j] = -1
                age[j] = t - self.start[j]
        self.supplied = self.supply()
        self.due = self.resets(t)
        return self.active

    def supply(self) -> tuple[int, int | None, float] | None:
        """(oldest live slot, next oldest or None, the oldest's weight in [0, 1]); None while blind.

        A window is live once it is eps old.
        """
        order, age = self.order, self.age
        if not (order and age[order[0]] >= self._live_from):
            return None
        old = order[0]
        if len(order) < 2 or age[order[1]] < self._live_from or self._fade <= 0:
            return old, None, 1.0
        weight = (self.config.t_max - age[old]) / self._fade  # clipped to [0, 1]
        return old, order[1], 1.0 if weight >= 1.0 else max(0.0, weight)

    def resets(self, t: float) -> list[tuple[int, bool]]:
        """Slots to (re)start after the sample at t: (slot, True) for a restart at t_max, (slot, False)
        for a staggered first start. The caller reads the ending windows, then calls :meth:`open`."""
        order, age, waiting, cfg = self.order, self.age, self._waiting, self.config
        # the waiting slots start in slot order: when the first is not due, none is
        starts = waiting and t - self.t0 >= waiting[0] * cfg.t_max / cfg.windows - self.tol
        if not (starts or (order and age[order[0]] >= self._ends_at)):
            return _NONE  # the common case: nothing starts
        out = []
        for j in order:
            if age[j] < self._ends_at:
                break
            out.append((j, True))
        out += [(j, False) for j in waiting if t - self.t0 >= j * cfg.t_max / cfg.windows - self.tol]
        return sorted(out)

    def open(self, j: int, t: float) -> None:
        self._open(j, t)

    def _open(self, j: int, t: float) -> None:
        self.start[j] = t
        self.age[j] = self.prev_age[j] = 0.0
        self.index[j] = 0
        if j in self.order:  # a restart
            self.order.remove(j)
        else:  # a first start
            if j in self._waiting:
                self._waiting.remove(j)
            self.active = sorted(self.active + [j])
        self.order.append(j)  # the youngest; a tie with others started at t: slot order among them
        self.order.sort(key=lambda i: (self.start[i], i))
