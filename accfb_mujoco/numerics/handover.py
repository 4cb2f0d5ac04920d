"""From the windows' own solutions to the estimate: the cross-fade of a hand-over and the x(0) freeze.

The window driver (:class:`~.schedule.Schedule`) decides, at every sample, which windows supply
the estimate: the oldest live one alone, or over the last ``fade`` of its life the oldest and the
next oldest with the oldest's weight w falling from 1 to 0. Every estimator on the driver (the
algebraic estimator's sets, the general order-n estimator, the self-tuning estimator) solves its
windows one at a time, as a tuple of fields; this module turns those solutions into the estimate,
the same way for all of them:

* :class:`CrossFade`: the state, the integral of the position and the bias are blended,
  w old + (1 - w) new; what belongs to one window (its own initial state and start time) is the
  dominant window's (the oldest while w >= 0.5); the run's x(0) is the oldest's;
* :class:`InitialState`: x(0) of the run is the first window's own initial state while it runs,
  and its final value, frozen, once it ends (its restart at t_max). A younger window while the
  first still runs cannot know the state at the run's start: it reports a missing value (NaN).

Everything here is elementwise on per-run values (floats for a single run, arrays for a batch,
:mod:`.runs`), so a run alone has the bits of its batch.
"""

from __future__ import annotations

import numpy as np


class CrossFade:
    """The estimate of the schedule's decision from the windows' solutions (tuples of fields).

    Parameters
    ----------
    solution : callable
        ``solution(j)``: the fields of the window in slot j alone, a tuple.
    mixed : sequence of int
        The fields blended in a hand-over: w old + (1 - w) new.
    own : sequence of int
        The fields that belong to one window: the new window's once its weight is above 1/2.

    Every other field is the oldest window's (the run's x(0)).
    """

    __slots__ = ("solution", "mixed", "own")

    def __init__(self, solution, mixed, own) -> None:
        self.solution, self.mixed, self.own = solution, tuple(mixed), tuple(own)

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
