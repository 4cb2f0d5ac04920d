"""Comparison recordings: every estimator's errors, overlaid per quantity.

The double integrations drift far beyond the other estimators' errors, so the first tab draws
log10 |error| (``compare_log10/...``: Rerun's plots have no log axis), where every estimator
stays visible; the second tab draws the signed errors (``compare/...``, also what
:func:`~accfb_mujoco.recording.load` reads for tests). With error bars, a tab "Error bars:
predicted vs actual" (``error_bars/...``) draws the estimators' own predicted sigma against the
actual spread of their errors over the seeds, and the fraction of the seeds inside their ±2σ.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from .axes import data_range, time_axis
from .figure import time_panel
from .styles import color_name
from .writer import SUMMARY_ENTITY, app_id, log_config, log_scalars, save_atomically


def write_comparison(
    series: dict, styles: dict, quantities: dict, path, summary: str, config: dict, error_bars: list | None = None
) -> Path:
    """Estimators overlaid per quantity: ``series[(quantity, estimator)] = (t, values)``, NaN where
    the estimator had no estimate; ``styles[estimator] = (name, colour)``. The first estimator of
    ``styles`` is drawn wide, so that it shows around an estimator whose errors equal its own.

    ``error_bars``: the views of the tab "Error bars: predicted vs actual", each ``(origin, title,
    y_range, lines)`` with ``lines[name] = (t, values, label, colour, width)`` drawn under
    ``origin/name``; its key text is the ``error_bars_key`` entry of the first view's lines' labels."""
    ends = [t[-1] for t, _ in series.values() if t.size]
    axis = time_axis(float(max(ends))) if ends else None
    key = ", ".join(f"{name} {color_name(color)}" for name, color in styles.values())
    key += " (the first drawn wide: where another equals it, it shows as a halo)"

    def log_name(label: str) -> str:  # "x − x̂ (m)" -> "log10 abs(x − x̂) (log10 m)"
        quantity, unit = label.rsplit(" (", 1)
        return f"log10 abs({quantity}) (log10 {unit.rstrip(')')})"

    hidden = rrb.PlotLegend(visible=False)

    def y_range(quantity: str, log: bool, least: float) -> rrb.ScalarAxis:  # every estimator's, readably
        with np.errstate(divide="ignore", invalid="ignore"):
            values = [np.log10(np.abs(v)) if log else v for (q, _), (_, v) in series.items() if q == quantity]
        values = np.concatenate(values) if values else np.empty(0)
        return rrb.ScalarAxis(range=data_range(values[np.isfinite(values)], least, rows=len(quantities)))

    logs = [
        rrb.TimeSeriesView(
            origin=f"compare_log10/{q}",
            name=log_name(label),
            axis_x=axis,
            axis_y=y_range(q, True, 1.0),
            plot_legend=hidden,
        )
        for q, label in quantities.items()
    ]
    signed = [
        rrb.TimeSeriesView(  # an isolated early spike (an estimator's first window) runs off the panel
            origin=f"compare/{q}", name=label, axis_x=axis, axis_y=y_range(q, False, 1e-3), plot_legend=hidden
        )
        for q, label in quantities.items()
    ]
    bp = rrb.Blueprint(
        rrb.Tabs(
            rrb.Vertical(
                *logs,
                rrb.TextDocumentView(origin="compare_key", name="Colours"),
                row_shares=[3] * len(quantities) + [1],
                name="abs(error), log10",
            ),
            rrb.Vertical(
                *signed,
                rrb.TextDocumentView(origin="compare_key", name="Colours"),
                row_shares=[3] * len(quantities) + [1],
                name="Signed errors",
            ),
            *(
                [
                    rrb.Vertical(
                        *(
                            rrb.TimeSeriesView(
                                origin=origin,
                                name=title,
                                axis_x=axis,
                                axis_y=rrb.ScalarAxis(range=y),
                                plot_legend=hidden,
                            )
                            for origin, title, y, _ in error_bars
                        ),
                        rrb.TextDocumentView(origin="error_bars_key", name="Colours"),
                        row_shares=[3] * len(error_bars) + [1],
                        name="Error bars: predicted vs actual",
                    )
                ]
                if error_bars
                else []
            ),
            rrb.TextDocumentView(origin=SUMMARY_ENTITY, name="Table"),
        ),
        time_panel(),
        collapse_panels=True,
    )

    def log(rec: rr.RecordingStream) -> None:
        log_config(rec, config, summary)
        rec.log("compare_key", rr.TextDocument(key), static=True)
        first = next(iter(styles))
        for (quantity, estimator), (t, values) in series.items():
            name, color = styles[estimator]
            width = 4.0 if estimator == first else 1.5
            entity = f"compare/{quantity}/{estimator}"
            ok = np.isfinite(values)
            rec.log(entity, rr.SeriesLines(names=name, colors=color, widths=width), static=True)
            log_scalars(rec, entity, t[ok], values[ok])
            with np.errstate(divide="ignore"):
                magnitude = np.log10(np.abs(values[ok]))
            shown = np.isfinite(magnitude)
            log10 = f"compare_log10/{quantity}/{estimator}"
            rec.log(log10, rr.SeriesLines(names=name, colors=color, widths=width), static=True)
            log_scalars(rec, log10, t[ok][shown], magnitude[shown])
        if error_bars:
            keys = {}
            for origin, _, _, lines in error_bars:
                for name, (t, values, label, color, width) in lines.items():
                    entity = f"{origin}/{name}"
                    ok = np.isfinite(values)
                    rec.log(entity, rr.SeriesLines(names=label, colors=color, widths=width), static=True)
                    log_scalars(rec, entity, t[ok], values[ok])
                    keys.setdefault(label, color_name(color))
            rec.log("error_bars_key", rr.TextDocument(", ".join(f"{k} {c}" for k, c in keys.items())), static=True)

    return save_atomically(path, bp, log, app_id("compare", path))
