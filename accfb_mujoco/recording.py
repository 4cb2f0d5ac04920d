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

from .metrics import BIAS, BIAS_TRUE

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

# Geometry of the 3D view, in m.
_CART_HALF = (0.1, 0.08, 0.06)
_WALL_X = -0.8
_SPRING_POINTS = 24
SCENE_RATE_HZ = 100.0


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


def save_atomically(path: str | os.PathLike, default_blueprint: rrb.Blueprint, log) -> Path:
    """Create a recording at ``path`` whose contents ``log(rec)`` writes.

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
        rec.save(tmp, default_blueprint=default_blueprint)
        log(rec)
        rec.flush()
        rec.disconnect()
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def log_config(rec: rr.RecordingStream, config: dict, summary: str = "") -> None:
    """Store the configuration (JSON, with versions) and a Markdown summary in the recording."""
    config = dict(config)
    config["versions"] = dict(config.get("versions", {}), rerun=rr.__version__, numpy=np.__version__)
    rec.log(CONFIG_ENTITY, rr.TextDocument(json.dumps(config, indent=2), media_type="text/plain"), static=True)
    if summary:
        rec.log(SUMMARY_ENTITY, rr.TextDocument(summary, media_type=rr.MediaType.MARKDOWN), static=True)


def log_scalars(
    rec: rr.RecordingStream, path: str, t: np.ndarray, values: np.ndarray, timeline: str = TIMELINE
) -> None:
    """One scalar series as columns; ``timeline`` "time" is a duration in s, any other a sequence."""
    if not t.size:
        return
    index = rr.TimeColumn(timeline, duration=t) if timeline == TIMELINE else rr.TimeColumn(timeline, sequence=t)
    rec.send_columns(path, indexes=[index], columns=rr.Scalars.columns(scalars=values))


def open_viewer(path: str | os.PathLike) -> None:
    """Open the recording in the Rerun viewer that ships with rerun-sdk, without waiting."""
    subprocess.Popen([sys.executable, "-m", "rerun", str(path)])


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
    # The scene is for the eye: at most SCENE_RATE_HZ frames per second (the last sample always),
    # while every time series keeps every sample.
    step = max(1, int(round(1.0 / (SCENE_RATE_HZ * np.median(np.diff(trace.t)))))) if trace.t.size > 1 else 1
    keep = np.zeros(trace.t.size, dtype=bool)
    keep[::step] = True
    keep[-1] = True
    time = [rr.TimeColumn(TIMELINE, duration=trace.t[keep])]

    def cart(entity: str, role: str, x: np.ndarray, t: list, fill: str) -> None:
        rec.log(entity, rr.Boxes3D(half_sizes=[[hx, hy, hz]], colors=COLORS[role], fill_mode=fill), static=True)
        centers = np.zeros((x.size, 3))
        centers[:, 0] = x
        rec.send_columns(entity, indexes=t, columns=rr.Boxes3D.columns(centers=centers))

    cart("world/cart", "true", trace.x[keep], time, "solid")
    cart("world/reference", "reference", trace.x_ref[keep], time, "majorwireframe")
    v = trace.est_valid & keep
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
    left = trace.x[keep] - hx
    strips = np.zeros((left.size, n, 3))
    strips[:, :, 0] = _WALL_X + frac[None, :] * (left - _WALL_X)[:, None]
    strips[:, :, 2] = zig[None, :]
    # static data would shadow temporal data of the same component: only style is static
    rec.log("world/spring", rr.LineStrips3D.from_fields(colors=(160, 160, 60), radii=0.004), static=True)
    rec.send_columns("world/spring", indexes=time, columns=rr.LineStrips3D.columns(strips=strips))


def _index_column(batch: pa.RecordBatch) -> np.ndarray | None:
    """The "time" timeline in s, or else the first other timeline (a sequence) as it is."""
    if TIMELINE in batch.schema.names:
        return batch.column(TIMELINE).cast(pa.int64()).to_numpy() * 1e-9
    for field in batch.schema:
        if (field.metadata or {}).get(b"rerun:kind") == b"index":
            return batch.column(field.name).cast(pa.int64()).to_numpy().astype(float)
    return None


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
    slash (for example ``"panels/05_position_estimation_error/error"``). Series on the ``time``
    timeline come with times in s; others (``run``, ``snr_db``) with their sequence numbers.
    """
    parts: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    texts: dict[str, str] = {}
    for chunk in RrdReader(str(path)).stream():
        batch = chunk.to_record_batch()
        names = batch.schema.names
        entity = str(chunk.entity_path).lstrip("/")
        if "Scalars:scalars" in names:
            index = _index_column(batch)
            if index is None:
                continue
            values = pa.compute.list_flatten(batch.column("Scalars:scalars")).to_numpy(zero_copy_only=False)
            parts.setdefault(entity, []).append((index, values))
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


# ---------------------------------------------------------------------------------------------
# Monte Carlo recordings: bands over time, per-run RMS, and sweeps over the SNR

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


def write_sweep(rows: list[dict], path: str | os.PathLike, signals: dict, summary: str, config: dict) -> Path:
    """Median and p95 of the per-run RMS against the SNR (timeline ``snr_db``), per equation set."""
    sets = sorted({r["equations"] for r in rows})
    palette = [(214, 39, 40), (31, 119, 180), (44, 160, 44), (148, 103, 189)]
    blueprint_ = rrb.Blueprint(
        rrb.Tabs(
            rrb.Grid(
                *[
                    rrb.TimeSeriesView(origin=f"sweep/{name}", name=f"RMS {label} ({unit}) against SNR (dB)")
                    for name, (label, unit) in signals.items()
                ],
                grid_columns=3,
                name="RMS against SNR",
            ),
            rrb.TextDocumentView(origin=SUMMARY_ENTITY, name="Table"),
        ),  # fmt: skip
        collapse_panels=True,
    )

    def log(rec: rr.RecordingStream) -> None:
        log_config(rec, config, summary)
        for name in signals:
            for i, eq in enumerate(sets):
                mine = sorted((r for r in rows if r["equations"] == eq), key=lambda r: r["snr_db"])
                snr = np.array([r["snr_db"] for r in mine], dtype=np.int64)
                for stat, width in (("median", 2.5), ("p95", 1.5)):
                    entity = f"sweep/{name}/{eq}_{stat}"
                    style = rr.SeriesLines(names=f"{eq} {stat}", colors=palette[i % 4], widths=width)
                    rec.log(entity, style, static=True)
                    log_scalars(rec, entity, snr, np.array([r[name][stat] for r in mine]), timeline="snr_db")

    return save_atomically(path, blueprint_, log)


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
