"""A chain's Monte Carlo in Rerun: bands over time, a row per cart, and every run's figures.

The chain recording's layout (:mod:`.chain`: a column per cart) with the slider Monte Carlo's bands
(:mod:`.montecarlo`: the p5–p95 band filled, the mean gold, the median red, the truth blue).
Entity paths, with <joint> the joint's name in the MJCF and <signal> one of
:data:`~accfb_mujoco.numerics.chain_signals.CHAIN_SIGNALS`:

* ``mc/<joint>/<signal>/{mean,p5,p50,p95,band}`` on timeline ``time`` (and ``.../true`` for the
  estimated initial state); with error bars, ``mc/<joint>/<signal>/{plus_2sigma,minus_2sigma}``, the
  mean predicted ±2σ around 0 (around the truth for x̂(0), v̂(0)), for every signal but the tracking
  error, and ``coverage/<joint>/<signal>/{inside,nominal}``: the fraction of runs inside their own
  ±2σ and the 95 % line, in the tab "Coverage of ±2σ";
* ``rms/<joint>/<signal>`` on timeline ``run``: each run's RMS over the second half of the run,
  and ``rms_chart/<joint>/<signal>`` the same as a bar chart;
* ``per_run/tracking_end`` (the controlled cart's x − x* at the end, m) and ``per_run/stable``
  (1 or 0) on timeline ``run``, with bar charts at ``per_run_chart/...``;
* with kept runs, ``runs/<k>/<joint>/x_err`` on timeline ``time``: run k's position error.

A Monte Carlo split over processes (``accfb-mc --scheduler``, ``result.rms`` None) keeps no per-run
arrays: it has the bands and the table (which holds the RMS statistics), no per-run tabs.

Run:  accfb-mc --model models/chain2.xml --runs 100 --out recordings/chain2_mc.rrd
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from ..numerics.chain_signals import CHAIN_SIGNALS, RMS_LABELS, RMS_SYMBOLS, SYMBOLS, is_initial
from ..numerics.statistics import ERROR_BARS_OF
from .axes import data_range, time_axis
from .figure import time_panel
from .montecarlo import (
    KEY,
    NOMINAL_COVERAGE,
    PREDICTED_KEY,
    bands_tab,
    coverage_range,
    log_band,
    log_coverage,
    log_predicted,
)
from .writer import CONFIG_ENTITY, SUMMARY_ENTITY, app_id, log_config, log_scalars, save_atomically

PER_RUN = {  # per_run/<name>: (title, unit); {cart} and {end} are the controlled cart and the run's end
    "tracking_end": ("{cart} (controlled) x − x* at {end:g} s", "m"),
    "stable": ("stable (1) or not (0)", ""),
}


def blueprint(result, active_tab: int = 0) -> rrb.Blueprint:
    """Band views in a column per cart (a row per signal), per-run RMS in the same grid, per-run
    figures and the table. y-ranges hold each band and its truth, readably; a column per cart
    leaves each panel wide enough for its time axis to label the seconds."""
    joints = result.joints
    axis = time_axis(float(result.t[-1])) if result.t.size else None
    hidden = rrb.PlotLegend(visible=False)

    predicted = result.predicted_std or {}

    def y_axis(name: str):
        band = result.bands[name]
        values = band[1:][np.isfinite(band[1:])]
        truth = result.true[name] if is_initial(name) else 0.0
        if is_initial(name):
            values = np.append(values, [truth])
        if name in predicted:  # the predicted ±2σ lines too
            std = predicted[name][np.isfinite(predicted[name])]
            values = np.concatenate([values, truth + 2 * std, truth - 2 * std])
        return rrb.ScalarAxis(range=data_range(values, 1e-12, rows=len(CHAIN_SIGNALS)))

    bands = rrb.Grid(
        *[
            rrb.TimeSeriesView(
                origin=f"mc/{j}/{s}",
                name=f"{j} {SYMBOLS[s]} ({unit}): {KEY}"
                + (", true blue" if s in RMS_LABELS else "")
                + (PREDICTED_KEY if f"{j}/{s}" in predicted else ""),
                axis_x=axis,
                axis_y=y_axis(f"{j}/{s}"),
                plot_legend=hidden,
            )
            for s, (_, unit) in CHAIN_SIGNALS.items()
            for j in joints
        ],
        grid_columns=len(joints),
        name=bands_tab("Bands over time: a column per cart", result),
    )
    table = rrb.Horizontal(
        rrb.TextDocumentView(origin=SUMMARY_ENTITY, name="RMS distribution"),
        rrb.TextDocumentView(origin=CONFIG_ENTITY, name="Configuration"),
        name="Table",
    )
    coverage = result.coverage or {}
    covered = [] if not coverage else [_coverage_tab(coverage, joints, axis)]
    if result.rms is None:  # split over processes: no per-run arrays
        tabs = rrb.Tabs(bands, *covered, table, active_tab=active_tab)
        return rrb.Blueprint(tabs, time_panel(), collapse_panels=True)
    n = result.final["stable"].size
    have = result.rms_runs()[0]  # eps "auto": a run without an estimate in the window has no bar
    which = f" (0–{n - 1})" if have == n else f" ({result.rms_runs_label()})"
    lo, hi = result.config["rms_window_s"]
    cart = joints[result.config["controlled"]]
    end = float(result.t[-1]) if result.t.size else 0.0
    rms = rrb.Grid(
        *[
            rrb.BarChartView(
                origin=f"rms_chart/{j}/{s}",
                plot_legend=hidden,
                name=f"{j} {RMS_SYMBOLS[s]} ({unit}): RMS over {lo:g}–{hi:g} s of each run{which}",
            )
            for s, (_, unit) in CHAIN_SIGNALS.items()
            for j in joints
        ],
        grid_columns=len(joints),
        name="Per-run RMS",
    )
    figures = rrb.Grid(
        *[
            rrb.BarChartView(
                origin=f"per_run_chart/{name}",
                plot_legend=hidden,
                name=title.format(cart=cart, end=end) + (f" ({unit})" if unit else "") + f", each run (0–{n - 1})",
            )
            for name, (title, unit) in PER_RUN.items()
        ],
        grid_columns=2,
        name="Per-run figures",
    )
    return rrb.Blueprint(
        rrb.Tabs(bands, rms, figures, *covered, table, active_tab=active_tab), time_panel(), collapse_panels=True
    )


def _coverage_tab(coverage: dict[str, np.ndarray], joints, axis) -> rrb.Grid:
    """The fraction of runs inside their own ±2σ over time: a column per cart, a row per signal with error bars."""
    return rrb.Grid(
        *[
            rrb.TimeSeriesView(
                origin=f"coverage/{j}/{s}",
                name=f"{j} {SYMBOLS[s]}: runs inside their ±2σ predicted (fraction): inside green, "
                f"{NOMINAL_COVERAGE:.0%} grey",
                axis_x=axis,
                axis_y=rrb.ScalarAxis(range=coverage_range(coverage[f"{j}/{s}"], rows=len(ERROR_BARS_OF))),
                plot_legend=rrb.PlotLegend(visible=False),
            )
            for s in ERROR_BARS_OF
            for j in joints
            if f"{j}/{s}" in coverage
        ],
        grid_columns=len(joints),
        name="Coverage of ±2σ",
    )


def write(result, path: str | os.PathLike, summary: str, traces=None, active_tab: int = 0) -> Path:
    """Write a :class:`~accfb_mujoco.simulation.montecarlo.ChainMcResult` (and, with ``traces``,
    every kept run's position errors) to an .rrd file, atomically; return the path."""

    def log(rec: rr.RecordingStream) -> None:
        log_config(rec, result.config, summary)
        for name, band in result.bands.items():
            truth = result.true[name] if is_initial(name) else None  # an estimated initial state: its truth too
            log_band(rec, f"mc/{name}", result.t, band, truth)
            if name in (result.predicted_std or {}):
                log_predicted(rec, f"mc/{name}", result.t, result.predicted_std[name], truth or 0.0)
            if name in (result.coverage or {}):
                log_coverage(rec, f"coverage/{name}", result.t, result.coverage[name])
            if result.rms is None:  # split over processes: the table holds the RMS statistics
                continue
            runs = result.runs_with_rms()  # a run without an estimate in the window has no bar (no NaN bar)
            rec.log(f"rms_chart/{name}", rr.BarChart(result.rms[name][runs], color=(214, 39, 40)), static=True)
            log_scalars(rec, f"rms/{name}", runs, result.rms[name][runs], timeline="run")
        if result.final is None:
            return
        per_run = {"tracking_end": result.final["tracking_end_m"], "stable": result.final["stable"].astype(float)}
        for name, values in per_run.items():
            rec.log(f"per_run_chart/{name}", rr.BarChart(values, color=(214, 39, 40)), static=True)
            log_scalars(rec, f"per_run/{name}", np.arange(values.size), values, timeline="run")
        for k, tr in enumerate(traces or []):
            v = tr.est_valid
            for i, j in enumerate(result.joints):
                log_scalars(rec, f"runs/{k:04d}/{j}/x_err", tr.t[v], tr.x[0, v, i] - tr.est_x[0, v, i])

    return save_atomically(path, blueprint(result, active_tab), log, app_id("chain_mc", path))
