"""Axis ranges that the viewer labels readably: y-ranges with at least two labelled ticks, a time
axis a little past the run, and ranges that an isolated early spike does not set.

The viewer's plots put ticks at powers of ten only, on the y-axis as on the time axis, and label a
tick only when its neighbours are far enough away (from about 20 points apart on the y-axis, 60 on
the time axis). A panel in a grid of ``rows`` rows of a 1000-point window labels a power of ten
only when the range spans at most :func:`max_steps` of it; a range of ±0.06 in the paper's 4 x 3
grid, say, spans 12 steps of 0.01 (too close to be labelled) and holds one multiple of 0.1: the
axis reads "0" only. :func:`readable` widens such a range to the multiples of its power of ten
(±0.06 becomes ±0.1, padded), so that the axis always reads at least two values.
"""

from __future__ import annotations

import math

import numpy as np
import rerun.blueprint as rrb

PAD = 0.1  # of a panel's y span, above and below: the end ticks' labels are not cut by the frame
WINDOW_HEIGHT = 1000  # points: the docs' screenshots (1600 x 1000)
WINDOW_CHROME = 110  # points: the viewer's top bar, the row of tabs and the collapsed time panel
VIEW_CHROME = 45  # points: a view's title bar and its time axis
TICK_SPACING = 25  # points between two labelled ticks (the viewer fades labels in from 20 to 30)
SPIKE_QUANTILES = (0.005, 0.995)  # the body of a panel's values: what an isolated spike does not move
SPIKE_FACTOR = 3.0  # the full extent is shown unless it is more than this many times the body's


def padded(lo: float, hi: float) -> tuple[float, float]:
    """``[lo, hi]`` widened by :data:`PAD` of its span on each side."""
    pad = PAD * (hi - lo)
    return float(lo - pad), float(hi + pad)


def max_steps(rows: int = 4) -> int:
    """The most steps of a power of ten that a panel in a grid of ``rows`` rows still labels."""
    height = (WINDOW_HEIGHT - WINDOW_CHROME) / max(1, rows) - VIEW_CHROME
    return max(2, int(height // TICK_SPACING))


def labelled_step(span: float, rows: int = 4) -> float:
    """The smallest power of ten that a range of ``span`` spans at most :func:`max_steps` times."""
    step = 10.0 ** math.floor(math.log10(span))
    while span / step > max_steps(rows):
        step *= 10.0
    return step


def readable(lo: float, hi: float, rows: int = 4) -> tuple[float, float]:
    """The padded range ``[lo, hi]``, widened where needed so that the axis labels two ticks or more
    in a panel of a grid of ``rows`` rows.

    Where the padded range holds fewer than two multiples of :func:`labelled_step`, it is widened
    as little as possible to take in two consecutive multiples of that step (both pairs where two
    widen it equally, as ±0.05 widens to ±0.1), and padded again.
    """
    a, b = padded(lo, hi)
    if not (np.isfinite(a) and np.isfinite(b) and b > a):
        return a, b
    step = labelled_step(b - a, rows)
    if math.floor(b / step) - math.ceil(a / step) + 1 >= 2:
        return a, b
    pairs = [(n * step, (n + 1) * step) for n in range(math.floor(lo / step) - 1, math.ceil(hi / step) + 1)]
    spans = [max(hi, m1) - min(lo, m0) for m0, m1 in pairs]
    best = [pair for pair, span in zip(pairs, spans, strict=True) if span <= min(spans) * (1 + 1e-9)]
    return padded(min(lo, *(m0 for m0, _ in best)), max(hi, *(m1 for _, m1 in best)))


def body_extent(values: np.ndarray) -> tuple[float, float]:
    """``(min, max)`` of ``values``, or of their body (:data:`SPIKE_QUANTILES`) where a few outliers
    stretch the extent more than :data:`SPIKE_FACTOR` times: a spike runs off the panel instead of
    squashing every other curve flat."""
    lo, hi = float(values.min()), float(values.max())
    q_lo, q_hi = (float(q) for q in np.quantile(values, SPIKE_QUANTILES))
    if hi - lo > SPIKE_FACTOR * (q_hi - q_lo):
        return q_lo, q_hi
    return lo, hi


def data_range(values: np.ndarray, least_span: float, rows: int = 4) -> tuple[float, float]:
    """A readable y-range around the body of ``values`` (:func:`body_extent`), at least ``least_span``
    wide, so that values that agree to rounding (1e-13) are drawn as one line rather than magnified
    into noise; readable in a grid of ``rows`` rows."""
    if not values.size:
        return readable(-0.5 * least_span, 0.5 * least_span, rows)
    lo, hi = body_extent(values)
    mid, half = 0.5 * (lo + hi), 0.5 * max(hi - lo, least_span)
    return readable(mid - half, mid + half, rows)


def time_axis(end: float | None) -> rrb.TimeAxis | None:
    """A run of ``end`` s on the x-axis, with a margin so that the last tick's label is not cut."""
    if end is None or not end > 0:
        return None
    return rrb.TimeAxis(
        view_range=rrb.TimeRange(
            start=rrb.TimeRangeBoundary.absolute(seconds=-0.02 * end),
            end=rrb.TimeRangeBoundary.absolute(seconds=1.04 * end),
        )
    )


def series_view(series: dict, name: str, prefixes: list[str], rows: int, *, axis_x, **kwargs) -> rrb.TimeSeriesView:
    """A time-series view with no legend and a readable y-range (:func:`data_range`, readable in ``rows``
    rows) over the finite values of the ``series`` under ``prefixes``: an entity path, or a folder
    (``state/slide1/``). ``kwargs`` go to the view (origin, contents)."""
    values = [
        v[np.isfinite(v)]
        for path, (_, v) in series.items()
        if any(path == p or path.startswith(p.rstrip("/") + "/") for p in prefixes)
    ]
    data = np.concatenate(values) if values else np.empty(0)
    return rrb.TimeSeriesView(
        name=name,
        axis_x=axis_x,
        axis_y=rrb.ScalarAxis(range=data_range(data, 1e-3, rows)),
        plot_legend=rrb.PlotLegend(visible=False),
        **kwargs,
    )
