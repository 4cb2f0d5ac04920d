"""eps chosen by the variance (``eps="auto", max_std=M``): which runs' estimates are used, sample by sample.

One gate for both estimators: the slider's :class:`~.estimator.AlgebraicEstimator`
(:class:`~.config.EstimatorConfig`) and the general :class:`~.general_estimator.GeneralEstimator`
of chains (:class:`~.general_estimator.GeneralEstimatorConfig`). Each gives it, at every sample
with an estimate, the supplying window (its slot and start time), the hand-over's weight and the
estimate's predicted position standard deviation per run (on a chain the largest over the carts);
the gate answers which runs' estimates are used, and keeps what :meth:`AutoGate.warning` reports.
Numpy only.
"""

from __future__ import annotations

import numpy as np


class AutoGate:
    """eps="auto": per run, whether the supplying window's estimate is used.

    A supplier's estimate is used from the first sample at which its predicted position std is at
    most ``max_std`` until the first sample after that at which it is above max_std again, or until
    it stops supplying (a restart, a blind spell, the hand-over's end); then not (NaN, as before eps)
    until the next supplier reaches max_std in its turn: never again for the same supplier, so the
    estimate does not flicker on and off. During a cross-fade the blend is used only while its own
    std stays at most max_std (the blend of a good window and a younger one that is not good enough
    may be worse than either), and a supplier first reaches max_std alone (weight 1): the supply
    moves only to estimates that are good enough, and a run whose next window is not good enough
    when the old one ends is blind until it is.

    It also keeps, per run, the best std reached and when, and the estimates given up (their std
    rose above max_std), for :meth:`warning`.
    """

    def __init__(self, max_std: float, n_runs: int) -> None:
        self.max_std, self.n_runs = max_std, n_runs
        self.supplier = None  # (slot, start time) of the window that supplies
        self.good = np.zeros(n_runs, dtype=bool)  # the supplier is used, per run
        self.closed = np.zeros(n_runs, dtype=bool)  # the supplier was used and its std rose above max_std
        self.used = self.good
        self.all_used = False
        self.any_used = False
        self.ever = np.zeros(n_runs, dtype=bool)  # used at least once
        self.best = np.full(n_runs, np.inf)  # m: the best position std alone, where it could start (never used runs)
        self.best_t = np.full(n_runs, np.nan)  # s: when
        self.given_up = np.zeros(n_runs, dtype=int)  # estimates given up (std above max_std), per run
        self.given_up_t = np.full(n_runs, np.nan)  # s: the first time

    def blind(self) -> None:
        self.supplier = None
        self.good = self.used = np.zeros(self.n_runs, dtype=bool)
        self.closed = np.zeros(self.n_runs, dtype=bool)
        self.all_used = self.any_used = False

    _YES, _NO = np.ones(1, dtype=bool), np.zeros(1, dtype=bool)  # a single run's (never written)

    def update(self, t: float, supplier: tuple, weight: float, std_x) -> np.ndarray:
        """The runs used at t: the supplying window (slot, start) ``supplier``, the oldest's weight
        ``weight`` in a cross-fade, the estimate's predicted position std ``std_x`` in m (per-run
        values: a float for a single run)."""
        if isinstance(std_x, float):  # a single run: the same rule on plain bools (it runs every sample)
            if supplier != self.supplier:
                self.supplier, self.good, self.closed = supplier, self._NO, self._NO
            ok = std_x <= self.max_std
            was = bool(self.good[0])
            if was and not ok:  # given up: its std rose above max_std
                self.closed = self._YES
                self._give_up(t, 0)
            used = ok and (was or (weight == 1.0 and not self.closed[0]))
            self.good = self._YES if used else self._NO
            if not self.ever[0]:
                self.ever[0] = used
                if not used and weight == 1.0 and std_x < self.best[0]:  # where it could have started
                    self.best[0], self.best_t[0] = std_x, t
            self.used = self.good
            self.all_used = self.any_used = used
            return self.used
        if supplier != self.supplier:  # a new supplier: it must reach max_std itself
            self.supplier = supplier
            self.good = np.zeros(self.n_runs, dtype=bool)
            self.closed = np.zeros(self.n_runs, dtype=bool)
        ok = np.asarray(std_x) <= self.max_std  # NaN (unknown sigma): never
        lost = self.good & ~ok
        if lost.any():  # given up: their std rose above max_std
            self.closed = self.closed | lost
            for r in np.flatnonzero(lost):
                self._give_up(t, r)
        used = self.good & ok
        if weight == 1.0:
            used |= ok & ~self.closed
        self.good = used
        if not self.ever.all():
            self.ever |= used
            better = ~self.ever & (np.asarray(std_x) < self.best) & (weight == 1.0)  # where it could have started
            if better.any():
                self.best = np.where(better, std_x, self.best)
                self.best_t = np.where(better, t, self.best_t)
        self.used = used
        self.all_used = bool(used.all())
        self.any_used = self.all_used or bool(used.any())
        return used

    def _give_up(self, t: float, r: int) -> None:
        if self.given_up[r] == 0:
            self.given_up_t[r] = t
        self.given_up[r] += 1

    def warning(self) -> str | None:
        """One line for the runs never used so far and for the estimates given up (None: neither)."""
        lines = [line for line in (self._never(), self._lost()) if line]
        return "; ".join(lines) if lines else None

    def _never(self) -> str | None:
        never = np.flatnonzero(~self.ever)
        if never.size == 0:
            return None
        r = never[np.argmin(self.best[never])] if np.isfinite(self.best[never]).any() else never[0]
        best = (
            f"the best predicted position std of a window supplying alone is {self.best[r]:.4g} m at "
            f"{self.best_t[r]:.3g} s"
            if np.isfinite(self.best[r])
            else "no predicted position std is known (sigma unknown, or no estimate)"
        )
        runs = "the run's estimate" if self.n_runs == 1 else f"{never.size} of {self.n_runs} runs' estimates"
        where = "" if self.n_runs == 1 else f" (run {r})"
        return f"eps auto: {runs} never reached max_std = {self.max_std:g} m: {best}{where}"

    def _lost(self) -> str | None:
        lost = np.flatnonzero(self.given_up)
        if lost.size == 0:
            return None
        r = lost[np.argmin(self.given_up_t[lost])]
        n = self.given_up[r]
        if self.n_runs == 1:
            times = "" if n == 1 else f" ({n} times)"
            return (
                f"eps auto: the run's estimate was given up at {self.given_up_t[r]:.3g} s{times}, its predicted "
                f"position std above max_std = {self.max_std:g} m: none until the next window reaches it"
            )
        times = "" if n == 1 else f", {n} times"
        return (
            f"eps auto: {lost.size} of {self.n_runs} runs' estimates were given up, their predicted position std "
            f"above max_std = {self.max_std:g} m (first at {self.given_up_t[r]:.3g} s, run {r}{times}): "
            "none until the next window reaches it"
        )
