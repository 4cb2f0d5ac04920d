"""The paper's Figs. 2 and 3: twelve panels, their series from a trace, the blueprint and the writer."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from ..numerics.metrics import X_HAT, X_INT_HAT, XDOT_HAT, run_errors
from .axes import body_extent, data_range, readable, time_axis
from .scene import camera, log_scene, view_title
from .styles import COLORS, WIDTHS, key
from .writer import CONFIG_ENTITY, SUMMARY_ENTITY, TIMELINE, app_id, log_config, log_scalars, save_atomically

BIAS = "estimator/bias_estimate"
BIAS_TRUE = "estimator/bias_true"
BAND = ("plus_2sigma", "minus_2sigma")  # the predicted ±2 standard deviations, where they exist


@dataclass(frozen=True)
class Panel:
    """One panel of the paper's Figs. 2 and 3."""

    path: str
    numeral: str
    title: str
    y_range: tuple[float, float]  # as printed in the paper
    series: tuple[str, ...]

    @property
    def name(self) -> str:
        """The title the viewer shows: numeral, quantity and, with several series, their colours."""
        return self.name_with(self.series)

    def name_with(self, roles) -> str:
        """The title of the panel showing only the series ``roles`` (a log's has no reference)."""
        text = f"{self.numeral}. {self.title}"
        roles = [r for r in self.series if r in roles]
        return f"{text}: {key(roles)}" if len(roles) > 1 else text


PANELS = (
    Panel(
        "panels/01_position_integral", "I", "Position integral ∫x (m·s)", (-0.5, 1.5), ("reference", "true", "estimate")
    ),
    Panel(
        "panels/02_integral_estimation_error",
        "II",
        f"Integral estimation error ∫x − {X_INT_HAT} (m·s)",
        (-0.01, 0.01),
        ("error", *BAND),
    ),
    Panel(
        "panels/03_integral_tracking_error", "III", "Integral tracking error ∫x − ∫x* (m·s)", (-0.01, 0.01), ("error",)
    ),
    Panel("panels/04_position", "IV", "Position x (m)", (-0.5, 1.5), ("reference", "true", "estimate")),
    Panel(
        "panels/05_position_estimation_error",
        "V",
        f"Position estimation error x − {X_HAT} (m)",
        (-0.05, 0.05),
        ("error", *BAND),
    ),
    Panel("panels/06_position_tracking_error", "VI", "Position tracking error x − x* (m)", (-0.1, 0.1), ("error",)),
    Panel("panels/07_velocity", "VII", "Velocity ẋ (m/s)", (-2.0, 2.0), ("reference", "true", "estimate")),
    Panel(
        "panels/08_velocity_estimation_error",
        "VIII",
        f"Velocity estimation error ẋ − {XDOT_HAT} (m/s)",
        (-0.05, 0.05),
        ("error", *BAND),
    ),
    Panel("panels/09_velocity_tracking_error", "IX", "Velocity tracking error ẋ − ẋ* (m/s)", (-2.0, 2.0), ("error",)),
    Panel("panels/10_acceleration", "X", "Acceleration y = ẍ (m/s²)", (-20.0, 20.0), ("measured", "true")),
    Panel(
        "panels/11_initial_position_estimate",
        "XI",
        f"Initial position {X_HAT}(0) (m)",
        (0.0, 0.2),
        ("estimate", "true", *BAND),
    ),
    Panel(
        "panels/12_initial_velocity_estimate",
        "XII",
        f"Initial velocity {XDOT_HAT}(0) (m/s)",
        (-0.5, -0.3),
        ("estimate", "true", *BAND),
    ),
)
CONTROL = "control/u"
ESTIMATOR_PANELS = {  # entity: (title, unit, the least y span shown)
    "estimator/window_initial_position": (f"Supplying window's {X_HAT} at its start", "m", 0.02),
    "estimator/window_initial_velocity": (f"Supplying window's {XDOT_HAT} at its start", "m/s", 0.02),
    "estimator/window_start": ("Start of the supplying window", "s", 0.1),
    "estimator/bias": ("Accelerometer bias β̂", "m/s²", 0.02),
}


IDENTIFICATION = "identification"
IDENTIFIED = {  # Trace field: (entity under identification/, title, unit, the least y span shown)
    "id_mass": ("mass", "Mass m̂", "kg", 0.02),
    "id_damping": ("damping", "Damping ĉ", "N·s/m", 0.02),
    "id_stiffness": ("stiffness", "Stiffness k̂", "N/m", 0.02),
    "id_bias": ("bias", "Accelerometer bias b̂ₐ", "m/s²", 0.02),
}
EXCITED = f"{IDENTIFICATION}/excited"
# The panels that draw the predicted ±2σ: the trace's standard deviation field, and the estimate the
# band is centred on (None: on zero, the band of an error)
BANDS = {
    "panels/02_integral_estimation_error": ("est_x_int_std", None),
    "panels/05_position_estimation_error": ("est_x_std", None),
    "panels/08_velocity_estimation_error": ("est_xdot_std", None),
    "panels/11_initial_position_estimate": ("est_x0_std", "est_x0"),
    "panels/12_initial_velocity_estimate": ("est_xdot0_std", "est_xdot0"),
}


def identification_series(trace) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The identification of m, c, k (and b_a) of an --identify run; {} for other runs.

    Each estimate from the first instant it exists, against the true value (the plant's, the
    scenario's bias), with its ±2 standard errors where the trace has them (``id_mass_std`` and
    the rest); ``identification/excited`` is 1 where the identification is trusted, else 0.
    """
    if getattr(trace, "id_mass", None) is None:
        return {}
    config = trace.config or {}
    plant = config.get("plant") or {}
    truth = {
        "id_mass": plant.get("mass"),
        "id_damping": plant.get("damping"),
        "id_stiffness": plant.get("stiffness"),
        "id_bias": config.get("scenario", {}).get("accel_bias", 0.0),
    }
    t, s = trace.t, {}
    for field, (name, *_) in IDENTIFIED.items():
        values = getattr(trace, field)
        ok = np.isfinite(values)
        if not ok.any():
            continue  # no bias without the bias variant
        s[f"{IDENTIFICATION}/{name}/estimate"] = (t[ok], values[ok])
        std = getattr(trace, f"{field}_std", None)  # its standard error, where the trace has one
        if std is not None:
            with np.errstate(invalid="ignore"):
                has = ok & np.isfinite(std) & (std > 0)
            if has.any():
                s[f"{IDENTIFICATION}/{name}/plus_2sigma"] = (t[has], values[has] + 2.0 * std[has])
                s[f"{IDENTIFICATION}/{name}/minus_2sigma"] = (t[has], values[has] - 2.0 * std[has])
        if truth[field] is not None:
            s[f"{IDENTIFICATION}/{name}/true"] = (t, np.full(t.size, float(truth[field])))
    s[EXCITED] = (t, np.asarray(trace.id_excited, dtype=float))
    return s


def series_of(trace) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Every scalar series of the recording, as {entity path: (t in s, values)}.

    Estimates, and errors that involve them, are given only where an estimate exists; the
    measured acceleration only where the sample was not dropped. The errors are those of
    :func:`accfb_mujoco.numerics.metrics.run_errors`.
    """
    tr, v = trace, np.asarray(trace.est_valid, dtype=bool)
    e = run_errors(tr)
    t, tv = tr.t, tr.t[v]
    ones = np.ones_like(t)
    got = ~tr.dropped
    s = {
        "panels/01_position_integral/reference": (t, tr.x_int_ref),
        "panels/01_position_integral/true": (t, tr.x_int),
        "panels/01_position_integral/estimate": (tv, tr.est_x_int[v]),
        "panels/02_integral_estimation_error/error": (tv, e.x_int_err[v]),
        "panels/03_integral_tracking_error/error": (t, e.x_int_tracking_err),
        "panels/04_position/reference": (t, tr.x_ref),
        "panels/04_position/true": (t, tr.x),
        "panels/04_position/estimate": (tv, tr.est_x[v]),
        "panels/05_position_estimation_error/error": (tv, e.x_err[v]),
        "panels/06_position_tracking_error/error": (t, e.tracking_err),
        "panels/07_velocity/reference": (t, tr.xdot_ref),
        "panels/07_velocity/true": (t, tr.xdot),
        "panels/07_velocity/estimate": (tv, tr.est_xdot[v]),
        "panels/08_velocity_estimation_error/error": (tv, e.xdot_err[v]),
        "panels/09_velocity_tracking_error/error": (t, e.xdot_tracking_err),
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
    window = v & np.isfinite(tr.est_window_start)
    if window.any():
        # the supplying window's own initial state, against the true state at its start
        tw = t[window]
        start = np.searchsorted(t, tr.est_window_start[window] - 1e-9)
        s["estimator/window_start"] = (tw, tr.est_window_start[window])
        s["estimator/window_initial_position/estimate"] = (tw, tr.est_window_x0[window])
        s["estimator/window_initial_position/true"] = (tw, tr.x[start])
        s["estimator/window_initial_velocity/estimate"] = (tw, tr.est_window_xdot0[window])
        s["estimator/window_initial_velocity/true"] = (tw, tr.xdot[start])
    has_bias = v & np.isfinite(tr.est_bias)
    if has_bias.any():
        s[BIAS] = (t[has_bias], tr.est_bias[has_bias])
        s[BIAS_TRUE] = (t, (tr.config or {}).get("scenario", {}).get("accel_bias", 0.0) * ones)
    s.update(band_series(tr))
    s.update(identification_series(tr))
    return s


def band_series(trace) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The predicted ±2σ lines of panels II, V, VIII (around zero) and XI, XII (around the estimate).

    From the trace's standard deviations (``est_x_std`` and the rest), where an estimate exists and
    its standard deviation is finite and positive: a noise-free run, or one without them, draws none.
    """
    recorded = getattr(trace, "band_lines", None)
    if recorded is not None:  # a run read back from its recording: its lines as recorded, bit for bit
        return dict(recorded)
    return bands(trace.t, trace.est_valid, lambda field: getattr(trace, field, None))


def bands(t: np.ndarray, valid: np.ndarray, field_of) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """:func:`band_series` from ``field_of(name)``: the array of a trace's field (``est_x_std``,
    ``est_x0`` ...) on the instants ``t``, or None; ``valid`` where an estimate exists."""
    v, s = np.asarray(valid, dtype=bool), {}
    for path, (field, centre) in BANDS.items():
        std = field_of(field)
        if std is None:
            continue
        std = np.asarray(std, dtype=float)
        with np.errstate(invalid="ignore"):
            ok = v & np.isfinite(std) & (std > 0)
        if not ok.any():
            continue
        mid = 0.0 if centre is None else np.asarray(field_of(centre), dtype=float)[ok]
        s[f"{path}/plus_2sigma"] = (t[ok], mid + 2.0 * std[ok])
        s[f"{path}/minus_2sigma"] = (t[ok], mid - 2.0 * std[ok])
    return s


@dataclass
class RecordedTrace:
    """A run read back from its recording: the arrays of a :class:`~accfb_mujoco.simulation.loop.Trace`
    that the recording holds, on the instants ``t``; NaN where the recording has no value
    (``xddot_ref`` is not recorded)."""

    t: np.ndarray
    x: np.ndarray
    xdot: np.ndarray
    x_int: np.ndarray
    y_true: np.ndarray
    y_meas: np.ndarray
    dropped: np.ndarray
    u: np.ndarray
    x_ref: np.ndarray
    xdot_ref: np.ndarray
    xddot_ref: np.ndarray
    x_int_ref: np.ndarray
    est_valid: np.ndarray
    est_x: np.ndarray
    est_xdot: np.ndarray
    est_x_int: np.ndarray
    est_x0: np.ndarray
    est_xdot0: np.ndarray
    est_window_start: np.ndarray
    est_window_x0: np.ndarray
    est_window_xdot0: np.ndarray
    est_bias: np.ndarray
    x0: float
    xdot0: float
    config: dict
    # the predicted standard deviations, read back from the ±2σ lines (None where none was drawn)
    est_x_std: np.ndarray | None = None
    est_xdot_std: np.ndarray | None = None
    est_x_int_std: np.ndarray | None = None
    est_x0_std: np.ndarray | None = None
    est_xdot0_std: np.ndarray | None = None
    # the ±2σ lines as recorded ({path: (t, values)}; the std above are a quarter of their spread,
    # which gives a band around an estimate back only to rounding)
    band_lines: dict | None = None


def trace_of(series: dict[str, tuple[np.ndarray, np.ndarray]], config: dict) -> RecordedTrace:
    """The inverse of :func:`series_of`: a run's arrays from its recorded series.

    Raises ``ValueError`` if the series are not those of a run (no true position), or if a
    series lies on instants that are not the run's.
    """
    if "panels/04_position/true" not in series:
        raise ValueError("not the recording of a run: it has no panels/04_position/true series")
    t = series["panels/04_position/true"][0]

    def on_t(path: str, needed: bool = True) -> np.ndarray:
        out = np.full(t.size, np.nan)
        if path not in series:
            if needed:
                raise ValueError(f"the recording of a run lacks the series {path}")
            return out
        ts, values = series[path]
        k = np.searchsorted(t, ts)
        if np.any(k >= t.size) or np.any(t[np.minimum(k, t.size - 1)] != ts):
            raise ValueError(f"{path}: its times are not the run's sample times")
        out[k] = values
        return out

    est_x = on_t("panels/04_position/estimate")
    meas = on_t("panels/10_acceleration/measured")
    p = "panels/"
    return RecordedTrace(
        t=t,
        x=series[p + "04_position/true"][1],
        xdot=on_t(p + "07_velocity/true"),
        x_int=on_t(p + "01_position_integral/true"),
        y_true=on_t(p + "10_acceleration/true"),
        y_meas=meas,
        dropped=np.isnan(meas),
        u=on_t(CONTROL),
        x_ref=on_t(p + "04_position/reference"),
        xdot_ref=on_t(p + "07_velocity/reference"),
        xddot_ref=np.full(t.size, np.nan),
        x_int_ref=on_t(p + "01_position_integral/reference"),
        est_valid=np.isfinite(est_x),
        est_x=est_x,
        est_xdot=on_t(p + "07_velocity/estimate"),
        est_x_int=on_t(p + "01_position_integral/estimate"),
        est_x0=on_t(p + "11_initial_position_estimate/estimate"),
        est_xdot0=on_t(p + "12_initial_velocity_estimate/estimate"),
        est_window_start=on_t("estimator/window_start", needed=False),
        est_window_x0=on_t("estimator/window_initial_position/estimate", needed=False),
        est_window_xdot0=on_t("estimator/window_initial_velocity/estimate", needed=False),
        est_bias=on_t(BIAS, needed=False),
        x0=float(on_t(p + "11_initial_position_estimate/true")[0]),
        xdot0=float(on_t(p + "12_initial_velocity_estimate/true")[0]),
        config=config,
        **{
            field: 0.25 * (on_t(f"{path}/plus_2sigma") - on_t(f"{path}/minus_2sigma"))
            for path, (field, _) in BANDS.items()
            if f"{path}/plus_2sigma" in series
        },
        band_lines={
            f"{path}/{line}": series[f"{path}/{line}"]
            for path in BANDS
            for line in BAND
            if f"{path}/plus_2sigma" in series and f"{path}/{line}" in series
        },
    )


def _values(series: dict, paths) -> np.ndarray:
    got = [series[p][1] for p in paths if p in series]
    got = np.concatenate(got) if got else np.empty(0)
    return got[np.isfinite(got)]


def panel_range(
    panel: Panel, series: dict[str, tuple[np.ndarray, np.ndarray]] | None, rows: int = 4
) -> tuple[float, float]:
    """The paper's printed y-range, widened where the data would be clipped, readable (:func:`readable`).

    The data's extent is that of its body (:func:`body_extent`): an isolated early spike runs off
    the panel rather than squashing every other curve flat. The predicted ±2σ lines do not widen
    it: their start, where sigma is largest, runs off the panel as a spike would (the range is the
    one the panel has without them). ``rows``: the rows of the panel's grid (the paper's 4).
    """
    lo, hi = panel.y_range
    values = _values(series or {}, [f"{panel.path}/{s}" for s in panel.series if s not in BAND])
    if values.size:
        body_lo, body_hi = body_extent(values)
        lo, hi = min(lo, body_lo), max(hi, body_hi)
    return readable(lo, hi, rows)


def _roles(series: dict, panel: Panel) -> tuple[str, ...]:
    """The panel's roles that have a series (all of them for an empty recording's blueprint)."""
    if not series:
        return tuple(r for r in panel.series if r not in BAND)
    return tuple(r for r in panel.series if f"{panel.path}/{r}" in series)


def _time_axis(series: dict) -> rrb.TimeAxis | None:
    ends = [t[-1] for t, _ in series.values() if t.size]
    return time_axis(float(max(ends))) if ends else None


def time_panel() -> rrb.TimePanel:
    """Open on the ``time`` timeline with the cursor at the end of the run: the whole run shows."""
    return rrb.TimePanel(timeline=TIMELINE, play_state="following", state="collapsed")


def _agreement(series: dict, path: str, unit: str) -> str:
    """ "max abs(estimate − true) = 3e-14 m" for a view with an estimate and a truth."""
    if f"{path}/estimate" not in series or f"{path}/true" not in series:
        return ""
    (te, est), (tt, true) = series[f"{path}/estimate"], series[f"{path}/true"]
    k = np.clip(np.searchsorted(tt, te), 0, tt.size - 1)  # the truth at the estimate's instants
    gap = np.where(tt[k] == te, np.abs(est - true[k]), np.nan)
    gap = gap[np.isfinite(gap)]
    return f"; max abs(estimate − true) = {gap.max():.1e} {unit}" if gap.size else ""


def _estimator_views(series: dict, time_axis) -> list[rrb.TimeSeriesView]:
    views = []
    for path, (title, unit, least) in ESTIMATOR_PANELS.items():
        if path == "estimator/bias":
            if BIAS not in series:
                continue  # the set does not estimate a bias: no empty panel
            origin, contents, paths = "estimator", [BIAS, BIAS_TRUE], [BIAS, BIAS_TRUE]
            roles = ("bias_estimate", "bias_true")
            pair = {f"{path}/estimate": series[BIAS], f"{path}/true": series[BIAS_TRUE]}
            name = f"{title} and true β ({unit}): {key(roles)}" + _agreement(pair, path, unit)
        else:
            paths = [p for p in series if p == path or p.startswith(path + "/")]
            if not paths:
                continue
            origin, contents = path, "$origin/**"
            roles = ("estimate", "true") if len(paths) > 1 else ()
            name = f"{title} ({unit})" + (f": {key(roles)}" if roles else "") + _agreement(series, path, unit)
        views.append(
            rrb.TimeSeriesView(
                origin=origin,
                contents=contents,
                name=name,
                axis_x=time_axis,
                axis_y=rrb.ScalarAxis(range=data_range(_values(series, paths), least, rows=2)),
                plot_legend=rrb.PlotLegend(visible=False),
            )
        )
    return views


def _trusted(series: dict, path: str) -> dict:
    """The estimate and truth of ``path``, the estimate only where the identification is trusted."""
    (te, est), (tx, excited) = series[f"{path}/estimate"], series[EXCITED]
    k = np.clip(np.searchsorted(tx, te), 0, tx.size - 1)
    keep = (tx[k] == te) & (excited[k] == 1)
    out = {f"{path}/estimate": (te[keep], est[keep])}
    if f"{path}/true" in series:
        out[f"{path}/true"] = series[f"{path}/true"]
    return out


def identification_views(series: dict, time_axis) -> list[rrb.TimeSeriesView]:
    """One view per identified parameter and one of the trust flag. The y-range and the agreement
    figure in the title are those of the trusted estimates (the raw early ones can be far off)."""
    views = []
    for name, title, unit, least in IDENTIFIED.values():
        path = f"{IDENTIFICATION}/{name}"
        if f"{path}/estimate" not in series:
            continue
        trusted = _trusted(series, path)
        shown = trusted if trusted[f"{path}/estimate"][0].size else series
        paths = [p for p in (f"{path}/estimate", f"{path}/true") if p in shown]
        agreement = _agreement(trusted, path, unit).replace("; max abs", "; while trusted, max abs")
        roles = tuple(r for r in ("estimate", "true", "plus_2sigma") if f"{path}/{r}" in series)  # a rig's: no truth
        y_range = data_range(_values(shown, paths), least, rows=3)
        if "plus_2sigma" in roles:  # the final ±2σ shows whole (the early, wide band runs off the panel)
            ends = [float(series[f"{path}/{line}"][1][-1]) for line in BAND]
            y_range = readable(min(y_range[0], *ends), max(y_range[1], *ends), rows=3)
        views.append(
            rrb.TimeSeriesView(
                origin=path,
                name=f"{title} ({unit}): {key(roles)}" + agreement,
                axis_x=time_axis,
                axis_y=rrb.ScalarAxis(range=y_range),
                plot_legend=rrb.PlotLegend(visible=False),
            )
        )
    if EXCITED in series:
        views.append(
            rrb.TimeSeriesView(
                origin=EXCITED,
                name="Identification trusted (excited): 1 yes, 0 no (the prior or the last trusted model in use)",
                axis_x=time_axis,
                axis_y=rrb.ScalarAxis(range=readable(0.0, 1.0, rows=3)),
                plot_legend=rrb.PlotLegend(visible=False),
            )
        )
    return views


def eye(geometry: dict | None) -> rrb.EyeControls3D:
    """A camera in front of and above the middle of the rail, far enough back to see all of it."""
    if geometry and geometry.get("rail_start") is not None:
        start, end = np.array(geometry["rail_start"]), np.array(geometry["rail_end"])
    else:
        start, end = np.array([-1.0, 0.0, 0.0]), np.array([2.0, 0.0, 0.0])
    return camera(start, end)


def blueprint(
    series: dict[str, tuple[np.ndarray, np.ndarray]] | None = None, active_tab: int = 0, geometry: dict | None = None
) -> rrb.Blueprint:
    """A tab with the paper's 4 x 3 grid of panels, a tab with the slider in 3D, one with the estimator,
    and for an --identify run one with the identification of m, c, k.

    Each panel shows the paper's y-range, widened to fit ``series``. Legends are off: the titles
    name the colours. The estimator tab shows a bias panel only where a bias is estimated.
    """
    series = series or {}
    time_axis = _time_axis(series)
    grid = rrb.Grid(
        *[
            rrb.TimeSeriesView(
                origin=p.path,
                name=p.name_with(_roles(series, p)),
                axis_x=time_axis,
                axis_y=rrb.ScalarAxis(range=panel_range(p, series)),
                plot_legend=rrb.PlotLegend(visible=False),
            )
            for p in PANELS
        ],
        grid_columns=3,
        name="Figure (panels I–XII)",
    )
    scene = rrb.Horizontal(
        rrb.Spatial3DView(
            origin="world",
            name=view_title("Slider", "true cart"),
            eye_controls=eye(geometry),
        ),
        rrb.Vertical(
            rrb.TimeSeriesView(
                origin="control", name="Force u (N)", axis_x=time_axis, plot_legend=rrb.PlotLegend(visible=False)
            ),
            rrb.TextDocumentView(origin=SUMMARY_ENTITY, name="Error figures"),
            rrb.TextDocumentView(origin=CONFIG_ENTITY, name="Configuration"),
        ),
        column_shares=[2, 1],
        name="Slider 3D",
    )
    estimator = rrb.Grid(*_estimator_views(series, time_axis), grid_columns=2, name="Estimator windows and bias")
    tabs = [grid, scene, estimator]
    identified = identification_views(series, time_axis)
    if identified:  # --identify runs only
        tabs.append(rrb.Grid(*identified, grid_columns=2, name="Identification of m, c, k"))
    return rrb.Blueprint(rrb.Tabs(*tabs, active_tab=active_tab), time_panel(), collapse_panels=True)


def write(trace, path: str | os.PathLike, summary: str = "", active_tab: int = 0) -> Path:
    """Write the trace to ``path`` as an .rrd file; return the path (see :func:`save_atomically`).

    The recording's application id is its own (``accfb_mujoco/sim/<file name>``), so that it
    keeps its own layout and ranges when opened with others.
    """
    series = series_of(trace)
    geometry = ((trace.config or {}).get("plant") or {}).get("geometry")
    layout = blueprint(series, active_tab, geometry)
    return save_atomically(path, layout, lambda rec: _log(rec, trace, series, summary), app_id("sim", path))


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
