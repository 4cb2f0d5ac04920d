"""Comparison recordings: every estimator's errors, overlaid per quantity."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from .writer import SUMMARY_ENTITY, log_config, log_scalars, save_atomically


def write_comparison(series: dict, styles: dict, quantities: dict, path, summary: str, config: dict) -> Path:
    """Estimators overlaid per quantity: ``series[(quantity, estimator)] = (t, values)``, NaN where
    the estimator had no estimate; ``styles[estimator] = (name, colour)``."""
    views = [rrb.TimeSeriesView(origin=f"compare/{q}", name=label) for q, label in quantities.items()]
    bp = rrb.Blueprint(
        rrb.Tabs(rrb.Vertical(*views, name="Errors"), rrb.TextDocumentView(origin=SUMMARY_ENTITY, name="Table")),
        collapse_panels=True,
    )

    def log(rec: rr.RecordingStream) -> None:
        log_config(rec, config, summary)
        for (quantity, estimator), (t, values) in series.items():
            name, color = styles[estimator]
            entity = f"compare/{quantity}/{estimator}"
            ok = np.isfinite(values)
            rec.log(entity, rr.SeriesLines(names=name, colors=color, widths=1.5), static=True)
            log_scalars(rec, entity, t[ok], values[ok])

    return save_atomically(path, bp, log)
