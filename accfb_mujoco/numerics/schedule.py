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
        self._t_max = config.t_max
        self._next_start = float("inf")  # s after t0: the next waiting slot starts (resets())
        self._alone = [(j, None, 1.0) for j in range(n)]  # supplied: slot j alone
        self.supplied: tuple | None = None  # what supplies the latest sample's estimate (advance())
        self.due: list = _NONE  # resets() at the latest sample

    def first(self, t: float) -> None:
        """The first sample of the run starts slot 0."""
        self.t0 = t
        self._open(0, t)

    def advance(self, t: float, step: float | None) -> list[int]:
        """Age every started window to t; ``step`` is the grid's h, or None off the grid.

        Returns the started slots, in slot order (the list is the schedule's own: do not change
        it). Then :attr:`supplied` and :attr:`due` (:meth:`resets`) hold this sample's decisions.

        What supplies: the oldest window, once it is live (eps old); alone until the next oldest
        is live too, and over the last ``fade`` of its life with a weight falling linearly from 1
        to 0, the next oldest taking the rest. :attr:`supplied` is (oldest live slot, next oldest
        or None, the oldest's weight in [0, 1]), or None while blind.
        """
        index, age = self.index, self.age
        for j in self.active:
            i = index[j] + 1 if step is not None else 0
            if i > 0:  # on the grid
                index[j] = i
                age[j] = i * step
            else:
                self.prev_age[j] = age[j]
                index[j] = -1
                age[j] = t - self.start[j]
        # the decisions, inline: this runs at every sample
        order, live_from = self.order, self._live_from
        old = order[0] if order else None
        if old is None or age[old] < live_from:  # blind
            self.supplied = None
        elif len(order) < 2 or age[order[1]] < live_from or self._fade <= 0:
            self.supplied = self._alone[old]
        else:
            weight = (self._t_max - age[old]) / self._fade  # clipped to [0, 1]
            self.supplied = old, order[1], 1.0 if weight >= 1.0 else max(0.0, weight)
        # the waiting slots start in slot order (when the first is not due, none is), and the
        # oldest window ends first: the common case, where nothing starts, takes two tests
        if t - self.t0 >= self._next_start or (old is not None and age[old] >= self._ends_at):
            self.due = self.resets(t)
        else:
            self.due = _NONE
        return self.active

    def resets(self, t: float) -> list[tuple[int, bool]]:
        """Slots to (re)start after the sample at t: (slot, True) for a restart at t_max, (slot, False)
        for a staggered first start. The caller reads the ending windows, then calls :meth:`open`."""
        age, waiting = self.age, self._waiting
        out = []
        for j in self.order:
            if age[j] < self._ends_at:
                break
            out.append((j, True))
        out += [(j, False) for j in waiting if t - self.t0 >= self.start_threshold(j)]
        return sorted(out) if out else _NONE

    def start_threshold(self, j: int) -> float:
        """The time since t0 (s) from which waiting slot j starts: j t_max / N, less the tolerance."""
        cfg = self.config
        return j * cfg.t_max / cfg.windows - self.tol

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
            # when the next waiting slot starts: the threshold resets() compares with
            self._next_start = self.start_threshold(self._waiting[0]) if self._waiting else float("inf")
        self.order.append(j)  # the youngest; a tie with others started at t: slot order among them
        self.order.sort(key=lambda i: (self.start[i], i))
