"""The per-sample checks of every streaming estimator's ``update(t, y, u)``, written once.

Each estimator takes, per sample, a time t in s, the accelerometer samples y in m/s^2 (NaN: a
dropped read) and the force u held over the interval that ends at t (see :mod:`.api` for the
pairing). These refuse what no estimator can take, with the same one-line message everywhere:

* times that do not increase;
* a non-finite force (only samples of y may be dropped);
* a dropped first sample (there is nothing to hold or predict it from).
"""

from __future__ import annotations

from .runs import all_finite

FIRST_SAMPLE = "the first sample of a run must be finite: nothing to hold or predict a dropped one from"


def check_time(t: float, t_prev: float | None) -> None:
    """t (s) must come after the previous sample's t_prev (None at the first sample)."""
    if t_prev is not None and not t > t_prev:
        raise ValueError(f"samples must come in increasing time: got t = {t} s after {t_prev} s")


def check_force(u) -> None:
    """Every run's force (per-run values, :mod:`.runs`) must be finite."""
    if not all_finite(u):
        raise ValueError("the estimators take only finite forces: only samples of y may be dropped")
