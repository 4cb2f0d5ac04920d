"""The timing of a paced control loop: achieved period, step latency, deadline misses (numpy only).

A loop paced to a clock schedules control instant k at s_k = s_0 + k T. For each instant it
records when it woke (w_k >= s_k, the sample is read then) and when its step was done (d_k: the
force applied and everything the loop does before it waits for the next instant);
:class:`LoopTiming` keeps them and summarises:

- the achieved period: the mean of w_k - w_(k-1), and its largest;
- the step latency d_k - s_k (from the scheduled instant to the step done: the wake-up's
  lateness plus the step's work), its 50th and 99th percentiles and maximum;
- deadline misses: steps done after the next instant was due, d_k > s_k + T.

The times come from whatever clock the loop was given (seconds, any origin): this module never
reads one, so a test injects its own.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class TimingSummary:
    """A paced run's timing (times in s): see :mod:`.timing`."""

    instants: int  # control instants whose step is done
    period: float  # the scheduled control period T
    achieved_period: float  # mean of the wake-to-wake intervals (NaN with fewer than two instants)
    max_period: float  # the largest wake-to-wake interval
    latency_p50: float
    latency_p99: float
    latency_max: float
    misses: int  # steps done after the next instant was due

    @property
    def miss_rate(self) -> float:
        """Deadline misses per instant (0 with none)."""
        return self.misses / self.instants if self.instants else 0.0

    def as_dict(self) -> dict:
        return asdict(self) | {"miss_rate": self.miss_rate}

    def lines(self) -> list[str]:
        """The summary as lines of text, times in ms."""
        ms = 1e3
        return [
            f"control period {self.period * ms:.3f} ms: achieved {self.achieved_period * ms:.3f} ms on average, "
            f"longest {self.max_period * ms:.3f} ms",
            f"step latency (scheduled instant to step done): p50 {self.latency_p50 * ms:.3f} ms, "
            f"p99 {self.latency_p99 * ms:.3f} ms, max {self.latency_max * ms:.3f} ms",
            f"deadline misses (step done after the next instant): {self.misses} of {self.instants} "
            f"({100 * self.miss_rate:.3f} %)",
        ]


class LoopTiming:
    """The timing of instants 0, 1, 2, ... of a loop paced at period T from s_0 (times in s).

    Call :meth:`woke` when instant k's sample is read and :meth:`done` when its step is; memory
    grows by two floats per instant (about 60 MB per hour at 1 kHz).
    """

    def __init__(self, period: float, start: float) -> None:
        if not (np.isfinite(period) and period > 0):
            raise ValueError(f"the control period must be a finite time > 0 s, got {period}")
        self.period, self.start = float(period), float(start)
        self._woke: list[float] = []
        self._done: list[float] = []

    def scheduled(self, k: int) -> float:
        """s_k, when instant k is due."""
        return self.start + k * self.period

    def woke(self, k: int, now: float) -> None:
        """Instant k's sample is read at ``now``."""
        if k != len(self._woke):
            raise ValueError(f"instant {k} woke after {len(self._woke)} instants")
        self._woke.append(float(now))

    def done(self, k: int, now: float) -> None:
        """Instant k's step is done at ``now``."""
        if k != len(self._done) or k >= len(self._woke):
            raise ValueError(f"instant {k}'s step done out of order")
        self._done.append(float(now))

    @property
    def latencies(self) -> np.ndarray:
        """d_k - s_k of every instant whose step is done, in s."""
        a = np.array(self._done)
        return a - (self.start + np.arange(a.size) * self.period)

    def summary(self) -> TimingSummary:
        lat = self.latencies
        w = np.diff(np.array(self._woke))
        nan = float("nan")
        return TimingSummary(
            instants=int(lat.size),
            period=self.period,
            achieved_period=float(w.mean()) if w.size else nan,
            max_period=float(w.max()) if w.size else nan,
            latency_p50=float(np.percentile(lat, 50)) if lat.size else nan,
            latency_p99=float(np.percentile(lat, 99)) if lat.size else nan,
            latency_max=float(lat.max()) if lat.size else nan,
            misses=int(np.sum(lat > self.period)),
        )
