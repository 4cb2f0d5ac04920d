"""The paper's Figs. 2 and 3: twelve panels, their series from a trace, the blueprint and the writer."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from ..numerics.metrics import BIAS, BIAS_TRUE
from .scene import log_scene
from .styles import COLORS, WIDTHS
from .writer import CONFIG_ENTITY, SUMMARY_ENTITY, log_config, log_scalars, save_atomically


@dataclass(frozen=True)
class Panel:
    """One panel of the paper's Figs. 2 and 3."""

    path: str
    numeral: str
    title: str
    y_range: tuple[float, float]  # as printed in the paper (SPEC.md section 5)
    series: tuple[str, ...]

    @property
    def name(self) -> str:
        return f"{self.numeral}. {self.title}"


PANELS = (
    Panel(
        "panels/01_position_integral", "I", "Position integral ∫x (m·s)", (-0.5, 1.5), ("reference", "true", "estimate")
    ),
    Panel(
        "panels/02_integral_estimation_error",
        "II",
        "Integral estimation error ∫x − ∫x̂ (m·s)",
        (-0.01, 0.01),
        ("error",),
    ),
    Panel(
        "panels/03_integral_tracking_error", "III", "Integral tracking error ∫x − ∫x* (m·s)", (-0.01, 0.01), ("error",)
    ),
    Panel("panels/04_position", "IV", "Position x (m)", (-0.5, 1.5), ("reference", "true", "estimate")),
    Panel("panels/05_position_estimation_error", "V", "Position estimation error x − x̂ (m)", (-0.05, 0.05), ("error",)),
    Panel("panels/06_position_tracking_error", "VI", "Position tracking error x − x* (m)", (-0.1, 0.1), ("error",)),
    Panel("panels/07_velocity", "VII", "Velocity ẋ (m/s)", (-2.0, 2.0), ("reference", "true", "estimate")),
    Panel(
        "panels/08_velocity_estimation_error",
        "VIII",
        "Velocity estimation error ẋ − x̂̇ (m/s)",
        (-0.05, 0.05),
        ("error",),
    ),
    Panel("panels/09_velocity_tracking_error", "IX", "Velocity tracking error ẋ − ẋ* (m/s)", (-2.0, 2.0), ("error",)),
    Panel("panels/10_acceleration", "X", "Acceleration y = ẍ (m/s²)", (-20.0, 20.0), ("measured", "true")),
    Panel(
        "panels/11_initial_position_estimate",
        "XI",
        "Estimated initial position x̂(0) (m)",
        (0.0, 0.2),
        ("estimate", "true"),
    ),
    Panel(
        "panels/12_initial_velocity_estimate",
        "XII",
        "Estimated initial velocity x̂̇(0) (m/s)",
        (-0.5, -0.3),
        ("estimate", "true"),
    ),
)
CONTROL = "control/u"


def series_of(trace) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Every scalar series of the recording, as {entity path: (t in s, values)}.

    Estimates, and errors that involve them, are given only where an estimate exists; the
    measured acceleration only where the sample was not dropped.
    """
    tr, v = trace, trace.est_valid
    t, tv = tr.t, tr.t[v]
    ones = np.ones_like(t)
    got = ~tr.dropped
    s = {
        "panels/01_position_integral/reference": (t, tr.x_int_ref),
        "panels/01_position_integral/true": (t, tr.x_int),
        "panels/01_position_integral/estimate": (tv, tr.est_x_int[v]),
        "panels/02_integral_estimation_error/error": (tv, (tr.x_int - tr.est_x_int)[v]),
        "panels/03_integral_tracking_error/error": (t, tr.x_int - tr.x_int_ref),
        "panels/04_position/reference": (t, tr.x_ref),
        "panels/04_position/true": (t, tr.x),
        "panels/04_position/estimate": (tv, tr.est_x[v]),
        "panels/05_position_estimation_error/error": (tv, (tr.x - tr.est_x)[v]),
        "panels/06_position_tracking_error/error": (t, tr.x - tr.x_ref),
        "panels/07_velocity/reference": (t, tr.xdot_ref),
        "panels/07_velocity/true": (t, tr.xdot),
        "panels/07_velocity/estimate": (tv, tr.est_xdot[v]),
        "panels/08_velocity_estimation_error/error": (tv, (tr.xdot - tr.est_xdot)[v]),
        "panels/09_velocity_tracking_error/error": (t, tr.xdot - tr.xdot_ref),
        "panels/10_acceleration/measured": (t[got], tr.y_meas[got]),
        "panels/10_acceleration/true": (t, tr.y_true),
        "panels/11_initial_position_estimate/estimate": (tv, tr.est_x0[v]),
        "panels/11_initial_position_estimate/true": (t, tr.x0 * ones),
        "panels/12_initial_velocity_estimate/estimate": (tv, tr.est_xdot0[v]),
        "panels/12_initial_velocity_estimate/true": (t, tr.xdot0 * ones),
        CONTROL: (t, tr.u),
    }
    if tr.dropped.any():
        s["panels/10_acceleration/dropped"] = (t[tr.dropped], tr.y_true[tr.dropped])
    if v.any():
        # the supplying window's own initial state, against the true state at its start
        start = np.searchsorted(t, tr.est_window_start[v] - 1e-9)
        s["estimator/window_start"] = (tv, tr.est_window_start[v])
        s["estimator/window_initial_position/estimate"] = (tv, tr.est_window_x0[v])
        s["estimator/window_initial_position/true"] = (tv, tr.x[start])
        s["estimator/window_initial_velocity/estimate"] = (tv, tr.est_window_xdot0[v])
        s["estimator/window_initial_velocity/true"] = (tv, tr.xdot[start])
    has_bias = v & np.isfinite(tr.est_bias)
    if has_bias.any():
        s[BIAS] = (t[has_bias], tr.est_bias[has_bias])
        s[BIAS_TRUE] = (t, tr.config["scenario"]["accel_bias"] * ones)
    return s


def panel_range(panel: Panel, series: dict[str, tuple[np.ndarray, np.ndarray]] | None) -> tuple[float, float]:
    """The paper's printed y-range, widened where the data would be clipped."""
    lo, hi = panel.y_range
    if series:
        values = [series[f"{panel.path}/{s}"][1] for s in panel.series if f"{panel.path}/{s}" in series]
        values = np.concatenate([v[np.isfinite(v)] for v in values]) if values else np.empty(0)
        if values.size and (values.min() < lo or values.max() > hi):
            pad = 0.05 * (max(hi, values.max()) - min(lo, values.min()))
            lo, hi = min(lo, values.min() - pad), max(hi, values.max() + pad)
    return float(lo), float(hi)


def blueprint(series: dict[str, tuple[np.ndarray, np.ndarray]] | None = None, active_tab: int = 0) -> rrb.Blueprint:
    """A tab with the paper's 4 x 3 grid of panels, and a tab with the slider in 3D.

    Each panel shows the paper's y-range (SPEC.md section 5), widened to fit ``series``.
    """
    grid = rrb.Grid(
        *[
            rrb.TimeSeriesView(
                origin=p.path,
                name=p.name,
                axis_y=rrb.ScalarAxis(range=panel_range(p, series)),
                plot_legend=rrb.PlotLegend(corner=rrb.components.Corner2D.RightBottom),
            )
            for p in PANELS
        ],
        grid_columns=3,
        name="Figure (panels I–XII)",
    )
    scene = rrb.Horizontal(
        rrb.Spatial3DView(
            origin="world",
            name="Slider in 3D: true cart (blue), x* (grey frame), x̂ (red frame)",
            eye_controls=rrb.EyeControls3D(position=(0.4, -1.9, 0.9), look_target=(0.4, 0.0, 0.0), eye_up=(0, 0, 1)),
        ),
        rrb.Vertical(
            rrb.TimeSeriesView(origin="control", name="Force u (N)"),
            rrb.TextDocumentView(origin=SUMMARY_ENTITY, name="Error figures"),
            rrb.TextDocumentView(origin=CONFIG_ENTITY, name="Configuration"),
        ),
        column_shares=[2, 1],
        name="Slider 3D",
    )
    estimator = rrb.Grid(
        rrb.TimeSeriesView(origin="estimator/window_initial_position", name="Supplying window's x̂ at its start (m)"),
        rrb.TimeSeriesView(origin="estimator/window_initial_velocity", name="Supplying window's x̂̇ at its start (m/s)"),
        rrb.TimeSeriesView(origin="estimator/window_start", name="Start of the supplying window (s)"),
        rrb.TimeSeriesView(origin="estimator", contents=[BIAS, BIAS_TRUE], name="Accelerometer bias β (m/s²)"),
        grid_columns=2,
        name="Estimator windows and bias",
    )
    return rrb.Blueprint(rrb.Tabs(grid, scene, estimator, active_tab=active_tab), collapse_panels=True)


def write(trace, path: str | os.PathLike, summary: str = "") -> Path:
    """Write the trace to ``path`` as an .rrd file; return the path (see :func:`save_atomically`)."""
    series = series_of(trace)
    return save_atomically(path, blueprint(series), lambda rec: _log(rec, trace, series, summary))


def _log(rec: rr.RecordingStream, trace, series: dict, summary: str) -> None:
    log_config(rec, trace.config, summary)

    for path, (t, values) in series.items():
        role = path.rsplit("/", 1)[-1]
        if role == "dropped":
            style = rr.SeriesPoints(names="dropped sample", colors=COLORS[role], markers="cross", marker_sizes=6.0)
        else:
            style = rr.SeriesLines(names=role, colors=COLORS[role], widths=WIDTHS.get(role, 1.5))
        rec.log(path, style, static=True)
        log_scalars(rec, path, t, values)
    log_scene(rec, trace)
