"""From the windows' own solutions to the estimate and the next windows: the cross-fade, the x(0) freeze, restarts.

The window driver (:class:`~.schedule.Schedule`) decides, at every sample, which windows supply
the estimate: the oldest live one alone, or over the last ``fade`` of its life the oldest and the
next oldest with the oldest's weight w falling from 1 to 0. Every estimator on the driver (the
algebraic estimator's sets, the general order-n estimator, the self-tuning estimator) solves its
windows one at a time, as a tuple of fields; this module turns those solutions into the estimate,
the same way for all of them:

* :class:`Handover`: the state, the integral of the position and the bias are blended,
  w old + (1 - w) new; what belongs to one window (its own initial state and start time) is the
  dominant window's (the oldest while w >= 0.5); the run's x(0) is the oldest's;
* :class:`InitialState`: x(0) of the run is the first window's own initial state while it runs,
  and its final value, frozen, once it ends (its restart at t_max). A younger window while the
  first still runs cannot know the state at the run's start: it reports a missing value (NaN);
* :meth:`Handover.start`: the windows that (re)start after a sample, the integral of the position
  carried into them.

Everything here is elementwise on per-run values (floats for a single run, arrays for a batch,
:mod:`.runs`), so a run alone has the bits of its batch.
"""

from __future__ import annotations

import numpy as np


class Handover:
    """The schedule's decisions made into the estimate and into new windows, from the windows' solutions.

    Parameters
    ----------
    solution : callable
        ``solution(j)``: the fields of the window in slot j alone, a tuple.
    mixed : sequence of int
        The fields blended in a hand-over: w old + (1 - w) new.
    own : sequence of int
        The fields that belong to one window: the new window's once its weight is above 1/2.
    x0 : sequence of int
        The run's x(0) fields (the oldest window's in a hand-over; :attr:`initial` freezes them).
    integral : int
        The field of the integral of the position, carried into the windows that start.
    missing : tuple
        What a younger window reports as x(0) while the first still runs (NaN per-run values).

    Every field not in ``mixed`` or ``own`` is the oldest window's.
    """

    __slots__ = ("solution", "mixed", "own", "x0", "integral", "initial")

    def __init__(self, solution, mixed, own, x0, integral: int, missing: tuple) -> None:
        self.solution, self.mixed, self.own = solution, tuple(mixed), tuple(own)
        self.x0, self.integral = tuple(x0), integral
        self.initial = InitialState(missing)

    def estimate(self, supplied: tuple | None) -> tuple | None:
        """The estimate for :attr:`Schedule.supplied <.schedule.Schedule.supplied>` (None: blind)."""
        if supplied is None:
            return None
        old, new, weight = supplied
        if weight == 1.0:
            return self.solution(old)
        return self.blend(weight, self.solution(old), self.solution(new))

    def blend(self, weight: float, old: tuple, new: tuple) -> tuple:
        """The fields of the hand-over at the oldest window's weight ``weight`` in [0, 1)."""
        out = list(old)
        c = 1.0 - weight
        for i in self.mixed:
            out[i] = weight * old[i] + c * new[i]
        if weight < 0.5:  # the dominant window is the new one
            for i in self.own:
                out[i] = new[i]
        return tuple(out)

    def start(self, due: list, t: float, estimate: tuple | None, zero, open_window) -> None:
        """Open the windows due after the sample at t (s) (:attr:`Schedule.due <.schedule.Schedule.due>`),
        ``estimate`` the sample's (None while blind).

        A restart at t_max carries the ending window's own integral of the position (it knows it up
        to t best) and, at the first window's end, freezes x(0); a staggered first start takes the
        estimate's integral (``zero`` while blind). ``open_window(j, t, integral)`` opens slot j: the
        estimator's empty moments, and the schedule's slot.
        """
        for j, restart in due:
            if restart:
                ending = self.solution(j)
                self.initial.window_ends(j, tuple(ending[i] for i in self.x0))
                integral = ending[self.integral]
            else:
                integral = zero if estimate is None else estimate[self.integral]
            open_window(j, t, integral)


class InitialState:
    """x(0) of the run as the windows report it: the first window's own, frozen when it ends.

    Parameters
    ----------
    missing : tuple
        What a younger window reports while the first still runs (NaN per-run values).
    """

    __slots__ = ("frozen", "missing")

    def __init__(self, missing: tuple) -> None:
        self.frozen: tuple | None = None
        self.missing = missing

    def of(self, j: int, own: tuple) -> tuple:
        """The run's x(0) as the window in slot j reports it, ``own`` its own initial state."""
        frozen = self.frozen
        if frozen is not None:  # the first window has ended: its final estimate stands
            return frozen
        return own if j == 0 else self.missing

    def window_ends(self, j: int, own) -> None:
        """The window in slot j ends (restarts at t_max) with its own initial state ``own``: the first
        window's is frozen (arrays copied: they may be views of reused buffers). ``own`` may be a
        callable that returns it, called only when it is frozen."""
        if j == 0 and self.frozen is None:
            own = own() if callable(own) else own
            self.frozen = tuple(v.copy() if isinstance(v, np.ndarray) else v for v in own)
