"""Per-run values: a plain float for a single run, an array of shape (n_runs,) for a batch.

A single closed-loop step handles a few dozen per-run numbers. numpy's cost per call (about a
microsecond) is far more than a float operation, so a single run carries them as Python floats,
and a batch as arrays, through the same expressions. Python's float arithmetic and numpy's
elementwise arithmetic are the same IEEE double operations, so the same expression in the same
order gives the same bits either way: a run alone stays the batch of one. Products and
reductions stay in numpy for both (:mod:`.windows`).
"""

from __future__ import annotations

import math

import numpy as np


def values(a: np.ndarray):
    """An array of shape (n_runs,) as per-run values: its float for a single run, else the array."""
    return float(a[0]) if a.size == 1 else a


def array(v, n_runs: int) -> np.ndarray:
    """Per-run values (or a scalar for every run) as a new array of shape (n_runs,)."""
    return np.full(n_runs, v, dtype=float) if np.ndim(v) == 0 else np.array(v, dtype=float)


def kept(v):
    """v to keep beyond this step: arrays copied (they may be views of reused buffers), floats as they are."""
    return v.copy() if isinstance(v, np.ndarray) else v


def all_finite(v) -> bool:
    """Whether every run's value is finite."""
    return math.isfinite(v) if isinstance(v, float) else bool(np.isfinite(v).all())
