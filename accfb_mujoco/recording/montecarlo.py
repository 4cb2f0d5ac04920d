"""Monte Carlo recordings: bands over time and per-run RMS.

Each band view draws the p5–p95 band as a filled area (a line that runs between p5 and p95 at
every instant, drawn with min/max aggregation), the mean as a wide gold line and the median as
a thin red line over it, so that the two stay distinguishable where they coincide. The per-run
RMS are bar charts (static data, so that they show on any timeline); they are also stored as
scalars on the ``run`` timeline, for :func:`~accfb_mujoco.recording.load`. A Monte Carlo split
over processes (``accfb-mc --scheduler``) keeps no per-run arrays: it has no per-run tab, and its
table (and configuration, ``rms_summary``) holds the RMS statistics.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from ..numerics.metrics import RMS_LABEL, run_errors
from ..numerics.statistics import rms_label
from .axes import data_range, readable, time_axis
from .figure import time_panel
from .writer import CONFIG_ENTITY, SUMMARY_ENTITY, app_id, log_config, log_scalars, save_atomically

BAND_ROWS = ("mean", "p5", "p50", "p95")
# Rerun draws a view's series in name order: band, mean, p5, p50, p95, true.
BAND_STYLE = {
    "band": ((240, 150, 150, 110), 1.0),
    "mean": ((230, 190, 40), 5.0),
    "p5": ((240, 150, 150), 1.0),
    "p50": ((214, 39, 40), 1.5),
    "p95": ((240, 150, 150), 1.0),
    "true": ((31, 119, 180), 1.5),
    "plus_2sigma": ((127, 127, 127), 1.0),
    "minus_2sigma": ((127, 127, 127), 1.0),
}
BAND_NAMES = {
    "band": "p5–p95",
    "mean": "mean",
    "p5": "p5",
    "p50": "median",
    "p95": "p95",
    "true": "true",
    "plus_2sigma": "+2σ predicted",
    "minus_2sigma": "−2σ predicted",
}
KEY = "p5–p95 pink band, mean gold, median red"
PREDICTED_KEY = ", mean predicted ±2σ grey"
NOMINAL_COVERAGE = 0.95  # of ±2σ for a Gaussian error: 95.45 %, the 95 % line the coverage is read against
COVERAGE_STYLE = {"inside": ((44, 160, 44), 2.0), "nominal": ((127, 127, 127), 1.0)}
IDENTIFIED_UNITS = {"mass": "kg", "damping": "N·s/m", "stiffness": "N/m"}  # McResult.identification


def band_zigzag(t: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A line through (t_k, lo_k), (t_k, hi_k), (t_{k+1}, hi_{k+1}), (t_{k+1}, lo_{k+1}), ...:
    drawn with min/max aggregation it fills the band between ``lo`` and ``hi``."""
    times = np.repeat(t, 2)
    flip = np.arange(t.size) % 2 == 1
    first, second = np.where(flip, hi, lo), np.where(flip, lo, hi)
    return times, np.column_stack([first, second]).ravel()


def mc_blueprint(signals: dict[str, tuple[str, str]], result=None, active_tab: int = 0) -> rrb.Blueprint:
    """Band plots (p5–p95, median, mean over time) and per-run RMS, one view per signal.

    With ``result`` (an :class:`~accfb_mujoco.numerics.statistics.McResult`) each band view's
    y-range holds its band and its truth, padded so that no end tick's label is cut.
    """
    axis = time_axis(float(result.t[-1])) if result is not None and result.t.size else None

    def y_axis(name: str):
        if result is None:
            return None
        band = result.bands[name]
        values = band[1:][np.isfinite(band[1:])]
        truth = {"x0_hat": result.true["x0"], "xdot0_hat": result.true["xdot0"]}.get(name)
        values = np.append(values, [] if truth is None else [truth])
        std = (result.predicted_std or {}).get(name)
        if std is not None:  # the predicted ±2σ lines too (an early spike of them runs off the panel)
            std = std[np.isfinite(std)]
            values = np.concatenate([values, (truth or 0.0) + 2 * std, (truth or 0.0) - 2 * std])
        return rrb.ScalarAxis(range=data_range(values, 1e-12, rows=-(-len(signals) // 2)))

    predicted = (result.predicted_std or {}) if result is not None else {}
    bands = rrb.Grid(
        *[
            rrb.TimeSeriesView(
                origin=f"mc/{name}",
                name=f"{label} ({unit}): {KEY}"
                + (", true blue" if name.endswith("0_hat") else "")
                + (PREDICTED_KEY if name in predicted else ""),
                axis_x=axis,
                axis_y=y_axis(name),
                plot_legend=rrb.PlotLegend(visible=False),
            )
            for name, (label, unit) in signals.items()
        ],
        grid_columns=2,
        name=bands_tab("Bands over time", result),
    )
    n_runs = next(iter(result.rms.values())).size if result is not None and result.rms else None
    runs = f" ({result.rms_runs_label()})" if n_runs else ""
    hidden = rrb.PlotLegend(visible=False)
    rms = rrb.Grid(
        *[
            rrb.BarChartView(
                origin=f"rms_chart/{name}",
                name=f"RMS over {RMS_LABEL} of each run{runs}: {rms_label(name)} ({unit})",
                plot_legend=hidden,
            )
            for name, (_, unit) in signals.items()
        ],
        grid_columns=2,
        name="Per-run RMS",
    )
    tabs = [bands] if result is not None and result.rms is None else [bands, rms]  # split: no per-run arrays
    coverage = (result.coverage or {}) if result is not None else {}
    if coverage:
        tabs.append(
            rrb.Grid(
                *[
                    rrb.TimeSeriesView(
                        origin=f"coverage/{name}",
                        name=f"Runs inside their ±2σ predicted: {signals[name][0]} (fraction): "
                        f"inside green, {NOMINAL_COVERAGE:.0%} grey",
                        axis_x=axis,
                        axis_y=rrb.ScalarAxis(range=coverage_range(values)),
                        plot_legend=hidden,
                    )
                    for name, values in coverage.items()
                    if name in signals
                ],
                grid_columns=2,
                name="Coverage of ±2σ",
            )
        )
    if result is not None and result.identification is not None:
        true = (result.config or {}).get("plant") or {}
        tabs.append(
            rrb.Grid(
                *[
                    rrb.BarChartView(
                        origin=f"per_run_chart/identification/{name}",
                        plot_legend=hidden,
                        name=f"Final identified {name} − true {true[name]:g} {unit}, each run{runs} ({unit})"
                        if name in true
                        else f"Final identified {name} of each run{runs} ({unit})",
                    )
                    for name, unit in IDENTIFIED_UNITS.items()
                ],
                grid_columns=2,
                name="Per-run identification",
            )
        )
    table = rrb.Horizontal(
        rrb.TextDocumentView(origin=SUMMARY_ENTITY, name="RMS distribution"),
        rrb.TextDocumentView(origin=CONFIG_ENTITY, name="Configuration"),
        name="Table",
    )
    return rrb.Blueprint(rrb.Tabs(*tabs, table, active_tab=active_tab), time_panel(), collapse_panels=True)


def bands_tab(name: str, result) -> str:
    """The bands' tab name; with eps "auto" it says how many runs an instant's bands need (over those
    with an estimate there: ``band_min_runs`` of the configuration)."""
    need = ((result.config or {}) if result is not None else {}).get("band_min_runs")
    if need is None:
        return name
    return f"{name} (eps auto: ≥ {need} of {result.config['n_runs']} runs)"


def coverage_range(values: np.ndarray, rows: int = 3) -> tuple[float, float]:
    """From below the lowest fraction (at most 0.8) to just above 1, so that the 95 % line and 1 show;
    readable in a grid of ``rows`` rows."""
    ok = values[np.isfinite(values)]
    lo = min(0.8, float(ok.min())) if ok.size else 0.8
    return readable(lo - 0.02, 1.02, rows=rows)


def log_predicted(rec: rr.RecordingStream, entity: str, t: np.ndarray, std: np.ndarray, centre: float = 0.0) -> None:
    """The mean predicted ±2σ around ``centre`` (0 for an error, the true value for an estimate)."""
    ok = np.isfinite(std)
    for row, sign in (("plus_2sigma", 1.0), ("minus_2sigma", -1.0)):
        style_band_row(rec, f"{entity}/{row}", row)
        log_scalars(rec, f"{entity}/{row}", t[ok], centre + sign * 2.0 * std[ok])


def log_coverage(rec: rr.RecordingStream, entity: str, t: np.ndarray, inside: np.ndarray) -> None:
    """The fraction of runs inside their ±2σ over time, with the nominal 95 % line."""
    ok = np.isfinite(inside)
    for row, values in (("inside", inside[ok]), ("nominal", np.full(ok.sum(), NOMINAL_COVERAGE))):
        color, width = COVERAGE_STYLE[row]
        rec.log(f"{entity}/{row}", rr.SeriesLines(names=row, colors=color, widths=width), static=True)
        log_scalars(rec, f"{entity}/{row}", t[ok], values)


def style_band_row(rec: rr.RecordingStream, entity: str, row: str) -> None:
    """The static line style of one row of a band (mean, p5, ..., the filled band, the truth)."""
    color, width = BAND_STYLE[row]
    policy = "minmax" if row == "band" else None
    rec.log(
        entity,
        rr.SeriesLines(names=BAND_NAMES[row], colors=color, widths=width, aggregation_policy=policy),
        static=True,
    )


def log_band(rec: rr.RecordingStream, entity: str, t: np.ndarray, band: np.ndarray, truth=None) -> None:
    """One signal's band at ``entity/{row}`` and ``entity/band`` (where it exists), and its truth if given."""
    ok = np.isfinite(band[0])
    for row, values in zip(BAND_ROWS, band, strict=True):
        style_band_row(rec, f"{entity}/{row}", row)
        log_scalars(rec, f"{entity}/{row}", t[ok], values[ok])
    style_band_row(rec, f"{entity}/band", "band")
    log_scalars(rec, f"{entity}/band", *band_zigzag(t[ok], band[1][ok], band[3][ok]))
    if truth is not None:
        style_band_row(rec, f"{entity}/true", "true")
        log_scalars(rec, f"{entity}/true", t, np.full(t.size, truth))


def write_mc(result, path: str | os.PathLike, signals: dict, summary: str, traces=None, active_tab: int = 0) -> Path:
    """Write Monte Carlo statistics (and, with ``traces``, every run's errors) to an .rrd file."""

    def log(rec: rr.RecordingStream) -> None:
        log_config(rec, result.config, summary)
        for name, band in result.bands.items():
            truth = {"x0_hat": result.true["x0"], "xdot0_hat": result.true["xdot0"]}.get(name)
            log_band(rec, f"mc/{name}", result.t, band, truth)
            if name in (result.predicted_std or {}):
                log_predicted(rec, f"mc/{name}", result.t, result.predicted_std[name], truth or 0.0)
            if name in (result.coverage or {}):
                log_coverage(rec, f"coverage/{name}", result.t, result.coverage[name])
            if result.rms is None:  # a Monte Carlo split over processes: the table holds the RMS statistics
                continue
            runs = result.runs_with_rms()  # a run without an estimate in the window has no bar (no NaN bar)
            rec.log(f"rms_chart/{name}", rr.BarChart(result.rms[name][runs], color=(214, 39, 40)), static=True)
            log_scalars(rec, f"rms/{name}", runs, result.rms[name][runs], timeline="run")
        truth = (result.config or {}).get("plant") or {}
        for name, values in (result.identification or {}).items():
            # bars start at 0: drawn as the deviation from the true value, the spread shows (the
            # values themselves stay on per_run/identification/<name>)
            deviation = values - truth[name] if name in truth else values
            rec.log(f"per_run_chart/identification/{name}", rr.BarChart(deviation, color=(214, 39, 40)), static=True)
            log_scalars(rec, f"per_run/identification/{name}", np.arange(values.size), values, timeline="run")
        for k, tr in enumerate(traces or []):
            e = run_errors(tr)
            log_scalars(rec, f"runs/{k:04d}/x_err", e.t[e.valid], e.x_err[e.valid])

    return save_atomically(path, mc_blueprint(signals, result, active_tab), log, app_id("mc", path))
