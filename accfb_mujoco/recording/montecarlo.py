"""Monte Carlo recordings: bands over time and per-run RMS."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from .writer import CONFIG_ENTITY, SUMMARY_ENTITY, log_config, log_scalars, save_atomically

BAND_ROWS = ("mean", "p5", "p50", "p95")
BAND_STYLE = {
    "mean": ((230, 230, 230), 1.5),
    "p5": ((240, 150, 150), 1.5),
    "p50": ((214, 39, 40), 2.5),
    "p95": ((240, 150, 150), 1.5),
    "true": ((31, 119, 180), 1.5),
}


def mc_blueprint(signals: dict[str, tuple[str, str]]) -> rrb.Blueprint:
    """Band plots (p5, p50, p95 and the mean over time) and per-run RMS, one view per signal."""
    bands = rrb.Grid(
        *[rrb.TimeSeriesView(origin=f"mc/{name}", name=f"{label} ({unit}): p5–p95, median, mean")
          for name, (label, unit) in signals.items()],
        grid_columns=3,
        name="Bands over time",
    )  # fmt: skip
    rms = rrb.Grid(
        *[rrb.TimeSeriesView(origin=f"rms/{name}", name=f"RMS over 0.5–2 s per run: {label} ({unit})")
          for name, (label, unit) in signals.items()],
        grid_columns=3,
        name="Per-run RMS",
    )  # fmt: skip
    table = rrb.Horizontal(
        rrb.TextDocumentView(origin=SUMMARY_ENTITY, name="RMS distribution"),
        rrb.TextDocumentView(origin=CONFIG_ENTITY, name="Configuration"),
        name="Table",
    )
    return rrb.Blueprint(rrb.Tabs(bands, rms, table, active_tab=0), collapse_panels=True)


def write_mc(result, path: str | os.PathLike, signals: dict, summary: str, traces=None) -> Path:
    """Write Monte Carlo statistics (and, with ``traces``, every run's errors) to an .rrd file."""

    def log(rec: rr.RecordingStream) -> None:
        log_config(rec, result.config, summary)
        for name, band in result.bands.items():
            ok = np.isfinite(band[0])
            for row, values in zip(BAND_ROWS, band, strict=True):
                color, width = BAND_STYLE[row]
                rec.log(f"mc/{name}/{row}", rr.SeriesLines(names=row, colors=color, widths=width), static=True)
                log_scalars(rec, f"mc/{name}/{row}", result.t[ok], values[ok])
            truth = {"x0_hat": result.true["x0"], "xdot0_hat": result.true["xdot0"]}.get(name)
            if truth is not None:
                color, width = BAND_STYLE["true"]
                rec.log(f"mc/{name}/true", rr.SeriesLines(names="true", colors=color, widths=width), static=True)
                log_scalars(rec, f"mc/{name}/true", result.t, np.full(result.t.size, truth))
            rec.log(f"rms/{name}", rr.SeriesPoints(names="run", colors=(214, 39, 40), marker_sizes=2.0), static=True)
            runs = np.arange(result.rms[name].size)
            log_scalars(rec, f"rms/{name}", runs, result.rms[name], timeline="run")
        for k, tr in enumerate(traces or []):
            v = tr.est_valid
            log_scalars(rec, f"runs/{k:04d}/x_err", tr.t[v], (tr.x - tr.est_x)[v])

    return save_atomically(path, mc_blueprint(signals), log)
