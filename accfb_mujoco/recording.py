"""Rerun recordings of a run: the paper's 12-panel figure, a 3D view, and a reader.

:func:`write` turns a :class:`~accfb_mujoco.loop.Trace` into an ``.rrd`` file, with columns
(``send_columns``), not one ``log`` call per sample. :func:`load` reads every scalar series of
a recording back as numpy arrays, with the configuration stored in it, so that tests (ours and
yours) can check the errors of a recording from the file itself.

Run:  accfb-sim && rerun recordings/*.rrd
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

APP_ID = "accfb_mujoco"
TIMELINE = "time"
CONFIG_ENTITY = "config"
SUMMARY_ENTITY = "summary"

# One colour per role, the same in every panel.
COLORS = {
    "reference": (120, 120, 120),
    "true": (31, 119, 180),
    "estimate": (214, 39, 40),
    "measured": (255, 127, 14),
    "error": (44, 160, 44),
    "u": (148, 103, 189),
    "dropped": (255, 215, 0),
    "window_start": (200, 200, 200),
    "bias_estimate": (214, 39, 40),
    "bias_true": (31, 119, 180),
}
# Line widths in points. Rerun draws a panel's series in name order (estimate, measured,
# reference, true), so the estimate is a wide band under a thin true line: where the two agree,
# the truth shows inside a red halo.
WIDTHS = {"estimate": 5.0, "measured": 1.5, "reference": 2.0, "true": 1.5, "bias_estimate": 5.0}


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
BIAS = "estimator/bias_estimate"
BIAS_TRUE = "estimator/bias_true"

# Geometry of the 3D view, in m.
_CART_HALF = (0.1, 0.08, 0.06)
_WALL_X = -0.8
_SPRING_POINTS = 24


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


def write(trace, path: str | os.PathLike, summary: str = "", spawn: bool = False) -> Path:
    """Write the trace to ``path`` as an .rrd file; return the path.

    The file is first written next to ``path`` under a temporary name and renamed when
    complete, so a failure never leaves a half-written recording behind.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".rrd.part", dir=path.parent)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the file the usual permissions
    try:
        rec = rr.RecordingStream(APP_ID)  # a fresh recording id: runs never merge in the viewer
        series = series_of(trace)
        rec.save(tmp, default_blueprint=blueprint(series))
        _log(rec, trace, series, summary)
        rec.flush()
        rec.disconnect()
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    if spawn:
        open_viewer(path)
    return path


def open_viewer(path: str | os.PathLike) -> None:
    """Open the recording in the Rerun viewer that ships with rerun-sdk, without waiting."""
    subprocess.Popen([sys.executable, "-m", "rerun", str(path)])


def _log(rec: rr.RecordingStream, trace, series: dict, summary: str) -> None:
    config = dict(trace.config)
    config["versions"] = dict(config.get("versions", {}), rerun=rr.__version__, numpy=np.__version__)
    rec.log(CONFIG_ENTITY, rr.TextDocument(json.dumps(config, indent=2), media_type="text/plain"), static=True)
    if summary:
        rec.log(SUMMARY_ENTITY, rr.TextDocument(summary, media_type=rr.MediaType.MARKDOWN), static=True)

    for path, (t, values) in series.items():
        role = path.rsplit("/", 1)[-1]
        if role == "dropped":
            style = rr.SeriesPoints(names="dropped sample", colors=COLORS[role], markers="cross", marker_sizes=6.0)
        else:
            style = rr.SeriesLines(names=role, colors=COLORS[role], widths=WIDTHS.get(role, 1.5))
        rec.log(path, style, static=True)
        if t.size:
            rec.send_columns(
                path,
                indexes=[rr.TimeColumn(TIMELINE, duration=t)],
                columns=rr.Scalars.columns(scalars=values),
            )
    _log_scene(rec, trace)


def _log_scene(rec: rr.RecordingStream, trace) -> None:
    """The slider in 3D: rail, wall, spring, the true cart, and ghosts at x* and x_hat."""
    hx, hy, hz = _CART_HALF
    rail_end = max(2.0, float(np.nanmax(trace.x)) + 0.5)
    rec.log(
        "world/rail",
        rr.LineStrips3D([[[_WALL_X, 0, -hz], [rail_end, 0, -hz]]], colors=(90, 90, 90), radii=0.005),
        static=True,
    )
    rec.log(
        "world/wall",
        rr.Boxes3D(
            centers=[[_WALL_X - 0.02, 0, 0]], half_sizes=[[0.02, 0.15, 0.15]], colors=(90, 90, 90), fill_mode="solid"
        ),
        static=True,
    )
    time = [rr.TimeColumn(TIMELINE, duration=trace.t)]

    def cart(entity: str, role: str, x: np.ndarray, t: list, fill: str) -> None:
        rec.log(entity, rr.Boxes3D(half_sizes=[[hx, hy, hz]], colors=COLORS[role], fill_mode=fill), static=True)
        centers = np.zeros((x.size, 3))
        centers[:, 0] = x
        rec.send_columns(entity, indexes=t, columns=rr.Boxes3D.columns(centers=centers))

    cart("world/cart", "true", trace.x, time, "solid")
    cart("world/reference", "reference", trace.x_ref, time, "majorwireframe")
    v = trace.est_valid
    if v.any():
        cart(
            "world/estimate",
            "estimate",
            trace.est_x[v],
            [rr.TimeColumn(TIMELINE, duration=trace.t[v])],
            "majorwireframe",
        )

    # the spring: a zigzag from the wall to the cart's left face
    n = _SPRING_POINTS
    frac = np.linspace(0.0, 1.0, n)
    zig = np.where(np.arange(n) % 2 == 0, -1.0, 1.0) * 0.04
    zig[[0, -1]] = 0.0
    left = trace.x - hx
    strips = np.zeros((trace.t.size, n, 3))
    strips[:, :, 0] = _WALL_X + frac[None, :] * (left - _WALL_X)[:, None]
    strips[:, :, 2] = zig[None, :]
    # static data would shadow temporal data of the same component: only style is static
    rec.log("world/spring", rr.LineStrips3D.from_fields(colors=(160, 160, 60), radii=0.004), static=True)
    rec.send_columns("world/spring", indexes=time, columns=rr.LineStrips3D.columns(strips=strips))


@dataclass(frozen=True)
class Recording:
    """A recording read back: ``series[path] = (t in s, values)`` and the stored ``config``."""

    series: dict[str, tuple[np.ndarray, np.ndarray]]
    config: dict
    summary: str

    def __getitem__(self, path: str) -> tuple[np.ndarray, np.ndarray]:
        return self.series[path]


def load(path: str | os.PathLike) -> Recording:
    """Read every scalar series of an .rrd file as numpy arrays, sorted by time.

    Returns a :class:`Recording`; its ``series`` is keyed by entity path without the leading
    slash (for example ``"panels/05_position_estimation_error/error"``).
    """
    parts: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    texts: dict[str, str] = {}
    for chunk in RrdReader(str(path)).stream():
        batch = chunk.to_record_batch()
        names = batch.schema.names
        entity = str(chunk.entity_path).lstrip("/")
        if "Scalars:scalars" in names and TIMELINE in names:
            t = batch.column(TIMELINE).cast(pa.int64()).to_numpy() * 1e-9
            values = pa.compute.list_flatten(batch.column("Scalars:scalars")).to_numpy(zero_copy_only=False)
            parts.setdefault(entity, []).append((t, values))
        elif "TextDocument:text" in names:
            texts[entity] = pa.compute.list_flatten(batch.column("TextDocument:text")).to_pylist()[-1]
    series = {}
    for entity, chunks in parts.items():
        t = np.concatenate([c[0] for c in chunks])
        values = np.concatenate([c[1] for c in chunks])
        order = np.argsort(t, kind="stable")
        series[entity] = (t[order], values[order])
    config = json.loads(texts[CONFIG_ENTITY]) if CONFIG_ENTITY in texts else {}
    return Recording(series=series, config=config, summary=texts.get(SUMMARY_ENTITY, ""))


def blueprint_layout(path: str | os.PathLike) -> dict:
    """The default blueprint stored in an .rrd file, as plain data.

    Returns ``{"views": {id: {"kind", "name", "origin"}}, "containers": {id: {"kind", "contents",
    "grid_columns"}}}``; container kinds follow Rerun's ContainerKind (4 is a grid).
    """
    reader = RrdReader(str(path))
    views: dict[str, dict] = {}
    containers: dict[str, dict] = {}

    def first(batch: pa.RecordBatch, name: str):
        if name not in batch.schema.names:
            return None
        value = batch.column(name).to_pylist()[-1]
        return value[0] if isinstance(value, list) and len(value) == 1 else value

    for store in reader.blueprints():
        for chunk in reader.stream(store=store):
            entity = str(chunk.entity_path).lstrip("/")
            batch = chunk.to_record_batch()
            if entity.startswith("view/") and entity.count("/") == 1:
                views[entity] = {
                    "kind": first(batch, "ViewBlueprint:class_identifier"),
                    "name": first(batch, "ViewBlueprint:display_name"),
                    "origin": first(batch, "ViewBlueprint:space_origin"),
                }
            elif entity.startswith("container/") and entity.count("/") == 1:
                contents = (
                    batch.column("ContainerBlueprint:contents").to_pylist()[-1]
                    if ("ContainerBlueprint:contents" in batch.schema.names)
                    else []
                )
                containers[entity] = {
                    "kind": first(batch, "ContainerBlueprint:container_kind"),
                    "contents": contents,
                    "grid_columns": first(batch, "ContainerBlueprint:grid_columns"),
                }
    return {"views": views, "containers": containers}
