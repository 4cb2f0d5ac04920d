"""The recording of ``accfb-estimate``: the figure's panels that a log allows, in the figure's layout.

A log has no reference, so the tracking panels (III, VI, IX) never appear. The estimation-error
panels (II, V, VIII) show the error only when the log has the truth (``position``, ``velocity``),
and the predicted ±2σ (``plus_2sigma``, ``minus_2sigma``) whenever the estimates carry standard
deviations, truth or not; panels XI and XII draw x̂(0) ± 2σ and v̂(0) ± 2σ. Entity paths, titles,
colours and ranges are the figure's (:data:`accfb_mujoco.recording.PANELS`).

A chain's log (:func:`series_of_chain_estimate`, :func:`write_chain_estimate`) is recorded under
the chain recording's entity paths (:mod:`accfb_mujoco.recording.chain`):
``state/<joint>/{position,velocity,position_integral,initial_position,initial_velocity}/{estimate,true}``,
``state/<joint>/{position_error,velocity_error}/error``, their predicted
``state/<joint>/{position_error,velocity_error}/{plus_2sigma,minus_2sigma}``, ``measurement/<sensor>/measured``,
``measurement/<sensor>/bias/estimate`` and ``control/u``; a column of panels per cart.
"""

from __future__ import annotations

import os
from functools import partial
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from ..numerics.logdata import integral_of_position
from .axes import data_range, series_view, time_axis
from .chain import COLUMNS, error_bands, initial_bands, initial_roles
from .figure import BIAS, CONTROL, PANELS, bands, panel_range, time_panel
from .styles import COLORS, WIDTHS, key
from .writer import CONFIG_ENTITY, SUMMARY_ENTITY, app_id, log_config, log_scalars, save_atomically

P = "panels/"


def series_of_estimate(log, result) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Every scalar series of the recording, as {entity path: (t in s, values)}.

    ``log`` is a :class:`~accfb_mujoco.numerics.logdata.Log`, ``result`` the
    :class:`~accfb_mujoco.numerics.api.EstimationResult` of its samples. Errors are true minus
    estimate, as in the figures, where both exist.
    """
    t = log.t
    v = result.valid
    tv = t[v]
    got = ~np.isnan(log.acceleration)
    s = {
        P + "01_position_integral/estimate": (tv, result.x_int[v]),
        P + "04_position/estimate": (tv, result.x[v]),
        P + "07_velocity/estimate": (tv, result.xdot[v]),
        P + "10_acceleration/measured": (t[got], log.acceleration[got]),
        P + "11_initial_position_estimate/estimate": (tv, result.x0[v]),
        P + "12_initial_velocity_estimate/estimate": (tv, result.xdot0[v]),
        CONTROL: (t, log.force),
    }

    def truth(path: str, true: np.ndarray, est: np.ndarray | None, error_path: str | None) -> None:
        known = np.isfinite(true)
        s[path + "/true"] = (t[known], true[known])
        if error_path is not None:
            both = v & known
            s[error_path] = (t[both], (true - est)[both])

    if log.position is not None:
        x_int = integral_of_position(t, log.position, log.velocity)
        truth(P + "01_position_integral", x_int, result.x_int, P + "02_integral_estimation_error/error")
        truth(P + "04_position", log.position, result.x, P + "05_position_estimation_error/error")
        truth(P + "11_initial_position_estimate", np.full(t.size, log.position[0]), None, None)
    if log.velocity is not None:
        truth(P + "07_velocity", log.velocity, result.xdot, P + "08_velocity_estimation_error/error")
        truth(P + "12_initial_velocity_estimate", np.full(t.size, log.velocity[0]), None, None)
    if result.bias is not None:
        s[BIAS] = (tv, result.bias[v])
    # the predicted ±2σ, as in the figure (II, V, VIII around zero, with or without the truth; XI, XII
    # around the estimate), where the result has standard deviations (noise_std given or estimated)
    s.update(bands(t, v, lambda field: getattr(result, field.removeprefix("est_"), None)))
    return {path: (np.ascontiguousarray(a), np.ascontiguousarray(b)) for path, (a, b) in s.items()}


def estimate_blueprint(series: dict[str, tuple[np.ndarray, np.ndarray]]) -> rrb.Blueprint:
    """The figure's grid with only the panels that have data, then the force and the configuration.

    As in the figure: titles that name the colours of the series the log has (no reference, a
    truth only where the log holds one), no legends, readable y-ranges, the time axis a little
    past the log's end (so that its last tick's label is not cut), and the cursor at the end.
    """
    panels = [p for p in PANELS if any(f"{p.path}/{role}" in series for role in p.series)]
    ends = [t[-1] for t, _ in series.values() if t.size]
    axis_x = time_axis(float(max(ends))) if ends else None
    hidden = rrb.PlotLegend(visible=False)
    views = [
        rrb.TimeSeriesView(
            origin=p.path,
            name=p.name_with([role for role in p.series if f"{p.path}/{role}" in series]),
            axis_x=axis_x,
            axis_y=rrb.ScalarAxis(range=panel_range(p, series, rows=-(-len(panels) // 3))),
            plot_legend=hidden,
        )
        for p in panels
    ]
    grid = rrb.Grid(*views, grid_columns=3, name="Figure (the panels the log allows)")
    side = [rrb.TimeSeriesView(origin="control", name="Force u (N)", axis_x=axis_x, plot_legend=hidden)]
    if BIAS in series:
        side.append(
            rrb.TimeSeriesView(
                origin="estimator",
                contents=[BIAS],
                name="Accelerometer bias β̂ (m/s²)",
                axis_x=axis_x,
                axis_y=rrb.ScalarAxis(range=data_range(series[BIAS][1], 0.02, rows=4)),
                plot_legend=hidden,
            )
        )
    side += [
        rrb.TextDocumentView(origin=SUMMARY_ENTITY, name="Error figures"),
        rrb.TextDocumentView(origin=CONFIG_ENTITY, name="Configuration"),
    ]
    tabs = rrb.Tabs(grid, rrb.Vertical(*side, name="Force and configuration"))
    return rrb.Blueprint(tabs, time_panel(), collapse_panels=True)


def write_estimate(
    path: str | os.PathLike,
    series: dict[str, tuple[np.ndarray, np.ndarray]],
    config: dict,
    summary: str = "",
    blueprint: rrb.Blueprint | None = None,
) -> Path:
    """Write the series (:func:`series_of_estimate`) to ``path`` as an .rrd file (see :func:`save_atomically`),
    laid out by ``blueprint`` (default: :func:`estimate_blueprint`)."""

    def log(rec: rr.RecordingStream) -> None:
        log_config(rec, config, summary)
        for entity, (t, values) in series.items():
            role = entity.rsplit("/", 1)[-1]
            rec.log(entity, rr.SeriesLines(names=role, colors=COLORS[role], widths=WIDTHS.get(role, 1.5)), static=True)
            log_scalars(rec, entity, t, values)

    layout = estimate_blueprint(series) if blueprint is None else blueprint
    return save_atomically(path, layout, log, application_id=app_id("estimate", path))


def series_of_chain_estimate(log, result) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Every scalar series of a chain log's recording, as {entity path: (t in s, values)}.

    ``log`` is a chain's :class:`~accfb_mujoco.numerics.logdata.Log` (read with its sensors and
    joints), ``result`` the :class:`~accfb_mujoco.numerics.api.EstimationResult` of its
    samples. Errors are true minus estimate where both exist; the truth only where the log has it.
    """
    t, v = log.t, result.valid
    tv = t[v]
    s: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    position = log.position if log.position is not None else np.full(result.x.shape, np.nan)
    velocity = log.velocity if log.velocity is not None else np.full(result.x.shape, np.nan)
    for k, j in enumerate(result.joints):
        base = f"state/{j}"
        x_int = integral_of_position(t, position[:, k], None if log.velocity is None else velocity[:, k])
        for entity, est, true in (
            ("position", result.x, position[:, k]),
            ("velocity", result.xdot, velocity[:, k]),
            ("position_integral", result.x_int, x_int),
            ("initial_position", result.x0, np.full(t.size, position[0, k])),
            ("initial_velocity", result.xdot0, np.full(t.size, velocity[0, k])),
        ):
            s[f"{base}/{entity}/estimate"] = (tv, est[v, k])
            known = np.isfinite(true)
            if known.any():
                s[f"{base}/{entity}/true"] = (t[known], true[known])
        for entity, est, true in (
            ("position_error", result.x, position[:, k]),
            ("velocity_error", result.xdot, velocity[:, k]),
        ):
            both = v & np.isfinite(true)
            if both.any():
                s[f"{base}/{entity}/error"] = (t[both], true[both] - est[both, k])
    # the predicted ±2σ of each cart's errors, where the result has standard deviations (noise_std given
    # or estimated)
    s |= error_bands(t, v, result.joints, result.x_std, result.xdot_std)
    s |= initial_bands(t, v, result.joints, result.x0, result.xdot0, result.x0_std, result.xdot0_std)
    for r, name in enumerate(result.sensors):
        got = ~np.isnan(log.acceleration[:, r])
        s[f"measurement/{name}/measured"] = (t[got], log.acceleration[got, r])
        if result.bias is not None:
            s[f"measurement/{name}/bias/estimate"] = (tv, result.bias[v, r])
    s["control/u"] = (t, log.force)
    return {path: (np.ascontiguousarray(a), np.ascontiguousarray(b)) for path, (a, b) in s.items()}


def chain_estimate_blueprint(series: dict[str, tuple[np.ndarray, np.ndarray]], joints, sensors) -> rrb.Blueprint:
    """A column per cart with the rows of the chain recording's figure that have data, then a tab of the
    accelerometers, the force and the estimated initial state, and one of the error figures and the
    configuration. Titles name their colours, no legends, readable y-ranges, as in the chain's recording."""
    ends = [t[-1] for t, _ in series.values() if t.size]
    axis_x = time_axis(float(max(ends))) if ends else None

    view = partial(series_view, series, axis_x=axis_x)  # no legend, a readable y-range

    rows = [(entity, title, unit) for entity, title, unit in COLUMNS if any(f"/{entity}/" in p for p in series)]
    carts = []
    for entity, title, unit in rows:
        for j in joints:
            kinds = ("error", "plus_2sigma") if entity.endswith("_error") else ("true", "estimate")
            roles = [r for r in kinds if f"state/{j}/{entity}/{r}" in series]
            name = f"{j}: {title} ({unit})" + (f": {key(roles)}" if roles else "")
            carts.append(view(name, [f"state/{j}/{entity}/"], len(rows), origin=f"state/{j}/{entity}"))
    biased = any(p.endswith("/bias/estimate") for p in series)
    initial = [
        (q, label, unit)
        for q, label, unit in (
            ("initial_position", "initial positions x̂(0)", "m"),
            ("initial_velocity", "initial velocities v̂(0)", "m/s"),
        )
    ]
    truth = any(p.endswith("/true") for p in series)
    shared = [
        view(
            f"accelerometers {', '.join(sensors)} (m/s²): {key(('measured',))}"
            + ("; bias estimate red" if biased else ""),
            ["measurement/"],
            2,
            origin="measurement",
        ),
        view("force u (N)", ["control/"], 2, origin="control"),
    ] + [
        view(
            f"{label} ({unit}), every cart: "
            + key(initial_roles(series, joints, ("true", "estimate") if truth else ("estimate",))),
            [f"state/{j}/{q}/" for j in joints],
            2,
            origin="/",
            contents=[f"state/{j}/{q}/**" for j in joints],
        )
        for q, label, unit in initial
    ]
    figure = rrb.Grid(*carts, grid_columns=len(joints), name="Estimates: a column per cart")
    measurements = rrb.Grid(*shared, grid_columns=2, name="Accelerometers, force, initial state")
    text = rrb.Vertical(
        rrb.TextDocumentView(origin=SUMMARY_ENTITY, name="Error figures"),
        rrb.TextDocumentView(origin=CONFIG_ENTITY, name="Configuration"),
        name="Errors and configuration",
    )
    return rrb.Blueprint(rrb.Tabs(figure, measurements, text), time_panel(), collapse_panels=True)


def write_chain_estimate(path: str | os.PathLike, log, result, config: dict, summary: str = "") -> Path:
    """Write a chain log's estimates (:func:`series_of_chain_estimate`) to ``path`` as an .rrd file."""
    series = series_of_chain_estimate(log, result)
    layout = chain_estimate_blueprint(series, result.joints, result.sensors)
    return write_estimate(path, series, config, summary, blueprint=layout)
