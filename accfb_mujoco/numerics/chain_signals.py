"""The Monte Carlo signals of a chain of carts: per cart, its errors and estimated initial state.

Each cart (``<joint>`` the joint's name in the MJCF) has the slider's six signals, named
``<joint>/<signal>``: ``x_err`` (x − x̂, m), ``xdot_err`` (ẋ − v̂, m/s), ``x_int_err`` (∫x − ∫x̂,
m·s), ``tracking_err`` (x − x*, m), ``x0_hat`` and ``xdot0_hat`` (the estimated initial position
and velocity, whose RMS is taken against the true ones). The per-run RMS is over the second half
of the run (3–6 s for the default 6 s run: after the move, with the windows well conditioned),
over the instants that have an estimate.
"""

from __future__ import annotations

import numpy as np

from .metrics import X_HAT, X_INT_HAT, XDOT_HAT
from .statistics import NO_FIGURE, SIGNALS, rms_runs_note

CHAIN_SIGNALS = SIGNALS  # per cart, the slider's signals: signal -> (label, unit)
# the estimated initial state: what its RMS is of, and which half of x = [q; qdot] is its truth
RMS_LABELS = {
    "x0_hat": f"initial position error {X_HAT}(0) − x(0)",
    "xdot0_hat": f"initial velocity error {XDOT_HAT}(0) − ẋ(0)",
}
INITIAL = {"x0_hat": 0, "xdot0_hat": 1}
# short symbols, first in a view's title: six views to a row leave room for about twenty characters
SYMBOLS = {
    "x_err": f"x − {X_HAT}",
    "xdot_err": f"ẋ − {XDOT_HAT}",
    "x_int_err": f"∫x − {X_INT_HAT}",
    "tracking_err": "x − x*",
    "x0_hat": f"{X_HAT}(0)",
    "xdot0_hat": f"{XDOT_HAT}(0)",
}
RMS_SYMBOLS = SYMBOLS | {"x0_hat": f"{X_HAT}(0) − x(0)", "xdot0_hat": f"{XDOT_HAT}(0) − ẋ(0)"}


def is_initial(name: str) -> bool:
    """True for an estimated initial state's signal (``<joint>/x0_hat``, ``<joint>/xdot0_hat``)."""
    return name.rsplit("/", 1)[-1] in INITIAL


def truths(joints, x0: np.ndarray) -> dict[str, float]:
    """What each signal's RMS is taken against: 0 for an error, the true initial state for x̂(0), v̂(0)."""
    c = len(joints)
    return {
        f"{j}/{name}": (float(x0[k + c * INITIAL[name]]) if name in INITIAL else 0.0)
        for k, j in enumerate(joints)
        for name in CHAIN_SIGNALS
    }


def rms_window(duration: float) -> tuple[float, float]:
    """The per-run RMS interval in s of a run of ``duration`` s: its second half."""
    return (0.5 * duration, duration)


def rms_table(result, label: str) -> str:
    """Markdown: median, p95 and mean of the per-run RMS of every cart's signals, one row each, then
    how many runs stayed stable and the controlled cart's distance from its reference at the end.

    A Monte Carlo split over processes (``result.rms`` None, ``sweeps.large_mc``) gives its statistics
    from histograms: the median of that distance is then the histogram's, its maximum exact.

    The statistics are over the runs that have a per-run RMS (eps "auto": a run without an estimate
    in the window has none): a line says how many when not all, ``—`` where none has."""
    lo, hi = result.config["rms_window_s"]
    lines = [f"| RMS over {lo:g}–{hi:g} s, {label} | median | p95 | mean |", "|---|---:|---:|---:|"]
    none = result.rms_runs()[0] == 0
    for j in result.joints:
        for name, (text, unit) in CHAIN_SIGNALS.items():
            median, _, p95, mean = result.rms_statistics(f"{j}/{name}")
            cells = [NO_FIGURE] * 3 if none else [f"{median:.2e}", f"{p95:.2e}", f"{mean:.2e}"]
            lines.append(f"| {j}: {RMS_LABELS.get(name, text)} ({unit}) | " + " | ".join(cells) + " |")
    if (note := rms_runs_note(result)) is not None:
        lines += ["", note]
    if result.final is not None:
        end = np.abs(result.final["tracking_end_m"])
        stable, n, median, top = int(np.sum(result.final["stable"])), end.size, np.median(end), np.max(end)
    else:
        n, end = result.config["n_runs"], result.config["tracking_end_abs_m"]
        stable, median, top = n - result.config["unstable_runs"], end["median"], end["max"]
    lines += [
        "",
        f"stable runs: {stable} of {n}; controlled cart at the end, |x − x*|: median {median:.2e} m, max {top:.2e} m",
    ]
    return "\n".join(lines)
