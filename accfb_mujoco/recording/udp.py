"""The two recordings of a rig over UDP: what the controller saw, and the rig's truth, on the figure's paths.

``accfb-control`` records the samples it took, the forces it sent, its estimates and the reference
on the entity paths of the run's figure (``panels/...`` for the slider, ``state/<joint>/...``
for a chain), the traffic counts (``udp/traffic/<kind>``, cumulative) and its timing
(``udp/timing/answer_s``: from a sample's arrival to its reply; ``udp/timing/arrival_interval_s``:
the wall-clock time since the previous sample's arrival, the period the rig achieved), and where its
estimates carry their standard deviations (``--noise-std``) their ±2σ lines as accfb-sim draws them
(``panels/<panel>/{plus_2sigma,minus_2sigma}``, ``state/<joint>/{position_error,velocity_error}/...``).
``accfb-rig`` records the truth on the same paths (``.../true``) and the force it held
(``rig/force_held``). Both carry one application id and the recording id both commands are given
(``--recording-id``, by default ``udp-<port>``), so that the viewer opens the two files as one
recording: each panel then shows the estimate over the truth, as an offline run's does.

Run:  rerun --bind 127.0.0.1 recordings/udp_control.rrd recordings/udp_rig.rrd
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from . import chain as chain_recording
from .axes import time_axis
from .figure import (
    BAND,
    BANDS,
    BIAS,
    CONTROL,
    PANELS,
    bands,
    identification_series,
    identification_views,
    panel_range,
    time_panel,
)
from .styles import COLORS, NOISE_STD_ENTITY, WIDTHS, color_name, line_color, sensor_color
from .writer import CONFIG_ENTITY, SUMMARY_ENTITY, log_config, log_scalars, save_atomically

APPLICATION_ID = "accfb_mujoco udp"
TRAFFIC = "udp/traffic"
TIMING = "udp/timing"
FORCE_HELD = "rig/force_held"
RIG_CONFIG = "rig/config"
RIG_SUMMARY = "rig/summary"
NOISE_STD = NOISE_STD_ENTITY  # the sigma estimated from the samples so far, m/s^2 (without --noise-std)


def controller_series(record, reference: dict, scalar: bool, joints=(), sensors=(), controlled: int = 0) -> dict:
    """The controller's series {entity: (t, values)} from its :class:`~accfb_mujoco.simulation.udp_controller.Record`.

    ``reference``: the slider's x*, xdot*, int x* at the record's instants ({"x", "xdot", "x_int"});
    a chain's x* (rows, n) under "x".
    """
    t = record["t"]
    if not t.size:
        return {}
    got = record["dropped"] == 0
    s: dict[str, tuple[np.ndarray, np.ndarray]] = {CONTROL: (t, record["u"])}
    if scalar:
        v = np.isfinite(record["est_window_start"])
        tv = t[v]
        s |= {
            "panels/01_position_integral/reference": (t, reference["x_int"]),
            "panels/01_position_integral/estimate": (tv, record["est_x_int"][v]),
            "panels/04_position/reference": (t, reference["x"]),
            "panels/04_position/estimate": (tv, record["est_x"][v]),
            "panels/07_velocity/reference": (t, reference["xdot"]),
            "panels/07_velocity/estimate": (tv, record["est_xdot"][v]),
            "panels/10_acceleration/measured": (t[got], record["y"][got]),
            "panels/11_initial_position_estimate/estimate": (tv, record["est_x0"][v]),
            "panels/12_initial_velocity_estimate/estimate": (tv, record["est_xdot0"][v]),
            "estimator/window_start": (tv, record["est_window_start"][v]),
            "estimator/window_initial_position/estimate": (tv, record["est_window_x0"][v]),
            "estimator/window_initial_velocity/estimate": (tv, record["est_window_xdot0"][v]),
        }
        bias = v & np.isfinite(record["est_bias"])
        if bias.any():
            s[BIAS] = (t[bias], record["est_bias"][bias])
        # the predicted ±2σ, as accfb-sim draws them, where the estimates carry their std (--noise-std)
        s |= bands(t, v, lambda field: record[field] if field in record.columns else None)
        if "id_excited" in record.columns:  # --identify: m, c, k (and the bias) with their ±2 standard errors
            fields = {name: record[name] for name in record.columns if name.startswith("id_")}
            # as accfb-sim's, without the truth (the model's m, c, k are not the rig's: it records none)
            s |= identification_series(SimpleNamespace(t=t, config={"scenario": {"accel_bias": None}}, **fields))
    else:
        v = np.isfinite(record["est_window_start"])
        tv, c = t[v], len(joints)
        x, q_int, x0 = record["est_x"], record["est_q_int"], record["est_x0"]
        for k, j in enumerate(joints):
            base = f"state/{j}"
            s[f"{base}/position/estimate"] = (tv, x[v, k])
            s[f"{base}/velocity/estimate"] = (tv, x[v, c + k])
            s[f"{base}/position_integral/estimate"] = (tv, q_int[v, k])
            s[f"{base}/initial_position/estimate"] = (tv, x0[v, k])
            s[f"{base}/initial_velocity/estimate"] = (tv, x0[v, c + k])
        if "est_x_std" in record.columns:  # the predicted ±2σ of each cart's errors, as accfb-sim draws them
            x_std, xdot_std = (record[f].reshape(t.size, -1) for f in ("est_x_std", "est_xdot_std"))
            s |= chain_recording.error_bands(t, v, joints, x_std, xdot_std)
            if "est_x0_std" in record.columns:
                x0_std, xdot0_std = (record[f].reshape(t.size, -1) for f in ("est_x0_std", "est_xdot0_std"))
                s |= chain_recording.initial_bands(t, v, joints, x0[:, :c], x0[:, c:], x0_std, xdot0_std)
        s[f"reference/{joints[controlled]}/position"] = (t, reference["x"][:, controlled])
        y, bias = record["y"].reshape(t.size, -1), record["est_bias"].reshape(t.size, -1)
        for r, name in enumerate(sensors):
            ok = np.isfinite(y[:, r])
            s[f"measurement/{name}/measured"] = (t[ok], y[ok, r])
            if np.any(np.isfinite(bias[v, r])):
                s[f"measurement/{name}/bias/estimate"] = (tv, bias[v, r])
    if "noise_std" in record.columns:  # the sensors' sigma as the samples gave it, where it was not stated
        sigma = record["noise_std"].reshape(t.size, -1)
        for r in range(sigma.shape[1]):  # one accelerometer: NOISE_STD itself; several: one child each
            known = np.isfinite(sigma[:, r])
            path = NOISE_STD if sigma.shape[1] == 1 else f"{NOISE_STD}/{sensors[r]}"
            s[path] = (t[known], sigma[known, r])
    for name in record.columns:
        if name.startswith("count_"):
            s[f"{TRAFFIC}/{name.removeprefix('count_')}"] = (t, record[name])
    answered = np.isfinite(record["latency_s"])
    s[f"{TIMING}/answer_s"] = (t[answered], record["latency_s"][answered])
    arrived = record["arrived_s"]
    if answered.sum() > 1:  # the wall-clock period the rig achieved, at each sample after the first
        s[f"{TIMING}/arrival_interval_s"] = (t[answered][1:], np.diff(arrived[answered]))
    return s


def rig_series(run, initial=None) -> dict:
    """The rig's truth {entity: (t, values)} from its :class:`~accfb_mujoco.simulation.udp_rig.RigRun`, on the
    controller's paths with the role ``true``. ``initial``: the run's true initial state (q0, qdot0)
    when ``run`` holds some of its instants only (a live view); by default its first row's."""
    t = run.t
    q0, qdot0 = (run.q[0], run.qdot[0]) if initial is None else initial
    s: dict[str, tuple[np.ndarray, np.ndarray]] = {FORCE_HELD: (t, run.u)}
    if len(run.joints) == 1 and len(run.sensors) == 1:
        s |= {
            "panels/01_position_integral/true": (t, run.q_int[:, 0]),
            "panels/04_position/true": (t, run.q[:, 0]),
            "panels/07_velocity/true": (t, run.qdot[:, 0]),
            "panels/10_acceleration/true": (t, run.y[:, 0]),
            "panels/11_initial_position_estimate/true": (t, np.full(t.size, q0[0])),
            "panels/12_initial_velocity_estimate/true": (t, np.full(t.size, qdot0[0])),
        }
        return s
    for k, j in enumerate(run.joints):
        base = f"state/{j}"
        s[f"{base}/position/true"] = (t, run.q[:, k])
        s[f"{base}/velocity/true"] = (t, run.qdot[:, k])
        s[f"{base}/position_integral/true"] = (t, run.q_int[:, k])
        s[f"{base}/initial_position/true"] = (t, np.full(t.size, q0[k]))
        s[f"{base}/initial_velocity/true"] = (t, np.full(t.size, qdot0[k]))
    for r, name in enumerate(run.sensors):
        s[f"measurement/{name}/true"] = (t, run.y[:, r])
    return s


# the figure's panels one side or the other records: the errors (II, III, V, VI, VIII, IX) need
# the truth (the rig's) and the estimate or reference (the controller's) in one process, and have none
SIDED_PANELS = tuple(p for p in PANELS if "error" not in p.series)
# the estimation errors' panels (II, V, VIII), beside their quantity's: the controller's predicted ±2σ
# around zero, where its estimates carry their standard deviations (the error itself needs both sides)
BAND_PANELS = tuple(p for p in PANELS if p.path in BANDS and "error" in p.series)


def slider_blueprint(series: dict) -> rrb.Blueprint:
    """The figure's panels of quantities (I, IV, VII, X, XI, XII: the truth, the reference, the
    estimates and the samples, each from its side), with the controller's predicted ±2σ where it
    records them (XI, XII around the estimates, and panels II, V, VIII of the band alone beside I,
    IV, VII), and a tab of the link: force, traffic, timing, configuration."""
    ends = [t[-1] for t, _ in series.values() if t.size]
    axis_x = time_axis(float(max(ends))) if ends else None
    banded = any(f"{p.path}/plus_2sigma" in series for p in PANELS)

    def view(p):  # titled by the roles either side draws (no side draws an error), the band where it is
        roles = tuple(r for r in p.series if r not in (*BAND, "error") or (banded and f"{p.path}/{r}" in series))
        return rrb.TimeSeriesView(
            origin=p.path,
            name=p.name_with(roles),
            axis_x=axis_x,
            axis_y=rrb.ScalarAxis(range=panel_range(p, series)),
            plot_legend=rrb.PlotLegend(visible=False),
        )

    if banded:  # each quantity beside its estimation error's band, as in the paper's rows; then X, XI, XII
        quantities, bottom = SIDED_PANELS[:3], SIDED_PANELS[3:]  # I, IV, VII; X, XI, XII
        pairs = [view(p) for quantity, error in zip(quantities, BAND_PANELS, strict=True) for p in (quantity, error)]
        grid = rrb.Vertical(
            rrb.Grid(*pairs, grid_columns=2),
            rrb.Grid(*[view(p) for p in bottom], grid_columns=3),
            row_shares=[3, 1],
            name="Figure: panels I, II, IV, V, VII, VIII, X–XII (II, V, VIII: the controller's ±2σ; the errors need "
            "both sides in one process)",
        )
    else:
        grid = rrb.Grid(
            *[view(p) for p in SIDED_PANELS],
            grid_columns=3,
            name="Figure: panels I, IV, VII, X–XII (the errors need both sides in one process)",
        )
    tabs = [grid, _link_tab(axis_x, NOISE_STD in series)]
    identified = identification_views(series, axis_x)  # as accfb-sim's tab: ±2σ, trusted ranges
    if identified:
        tabs.append(rrb.Grid(*identified, grid_columns=2, name="Identification of m, c, k"))
    return rrb.Blueprint(rrb.Tabs(*tabs), time_panel(), collapse_panels=True)


def _link_tab(axis_x, sigma: bool = False) -> rrb.Grid:
    noise = [rrb.TimeSeriesView(origin=NOISE_STD, name="Noise σ̂ estimated from the samples (m/s²)", axis_x=axis_x)]
    return rrb.Grid(
        rrb.TimeSeriesView(origin="control", name="Force u sent (N)", axis_x=axis_x),
        *(noise if sigma else []),
        rrb.TimeSeriesView(origin="rig", name="Force held by the rig (N)", axis_x=axis_x),
        rrb.TimeSeriesView(origin=TRAFFIC, name="Traffic refused or remarked, cumulative counts", axis_x=axis_x),
        rrb.TimeSeriesView(origin=TIMING, name="Time from a sample's arrival to its reply (s)", axis_x=axis_x),
        rrb.TextDocumentView(origin=SUMMARY_ENTITY, name="Traffic and timing"),
        rrb.TextDocumentView(origin=CONFIG_ENTITY, name="Configuration"),
        rrb.TextDocumentView(origin=RIG_SUMMARY, name="The rig's replies"),
        rrb.TextDocumentView(origin=RIG_CONFIG, name="The rig's configuration"),
        grid_columns=2,
        name="UDP link",
    )


def band_marks(chain: dict | None = None) -> dict:
    """Empty series on the paths of the ±2σ lines the controller draws, for a layout that has their
    panels and titles without their data: a noisy rig's (``--noise-std``). Opened together, the
    viewer shows the layout of the file it happens to load last; with these, the rig's is the one
    of a controller that states the sensor's sigma. ``chain``: a chain's ``joints``, else the slider's."""
    empty = (np.empty(0), np.empty(0))
    if chain is None:
        return {f"{path}/{line}": empty for path in BANDS for line in BAND}
    entities = ("position_error", "velocity_error")
    return {f"state/{j}/{e}/{line}": empty for j in chain["joints"] for e in entities for line in BAND}


def chain_layout(series: dict, chain: dict) -> rrb.Blueprint:
    """:func:`chain_blueprint` of a chain's ``joints``, ``sensors``, ``controlled`` and ``geometry``."""
    return chain_blueprint(series, chain["joints"], chain["sensors"], chain["controlled"], chain["geometry"])


def chain_blueprint(series: dict, joints, sensors, controlled: int, geometry: dict) -> rrb.Blueprint:
    # the scene's camera frames run 0's travel: the true positions where this side has them (the
    # rig's), else the estimates (the controller's), else the carts at rest
    travel = []
    for j in joints:
        got = series.get(f"state/{j}/position/true") or series.get(f"state/{j}/position/estimate")
        travel.append(got[1] if got is not None and got[1].size else np.zeros(1))
    n = min(a.size for a in travel)
    x = np.stack([a[:n] for a in travel], axis=1)[None]  # (1, K, c)
    tr = SimpleNamespace(
        config={"joints": list(joints), "sensors": list(sensors), "geometry": geometry}, controlled=controlled, x=x
    )
    # the sensors' sigma estimated from the samples (accfb-control without --noise-std), in the measurements' tab
    if len(sensors) > 1:  # a line per accelerometer: the title says whose colour is whose
        which = ", ".join(f"{name} {color_name(sensor_color(r))}" for r, name in enumerate(sensors))
        title = f"noise σ̂ estimated from the samples (m/s²): {which}"
    else:
        title = f"noise σ̂ of {sensors[0]} estimated from the samples (m/s²)"
    noise = [(title, NOISE_STD)]
    has_noise = any(path == NOISE_STD or path.startswith(NOISE_STD + "/") for path in series)
    return chain_recording.blueprint(tr, series, measurements=noise if has_noise else ())


def write(
    path: str | os.PathLike,
    series: dict,
    config: dict,
    recording_id: str,
    summary: str = "",
    chain: dict | None = None,
    side: str = "control",
    banded: bool = False,
) -> Path:
    """Write ``series`` to the .rrd file ``path`` (atomically) under the UDP application id and
    ``recording_id``; ``chain``: for a chain, its ``joints``, ``sensors``, ``controlled`` and ``geometry``.

    ``side`` "control" keeps the configuration and summary on the figures' entities; "rig" under
    ``rig/`` (the two files open as one recording: each keeps its own). ``banded``: the layout has
    the controller's ±2σ panels and titles (:func:`band_marks`), those a noisy rig's controller draws.
    """
    shown = series | band_marks(chain) if banded else series
    layout = slider_blueprint(shown) if chain is None else chain_layout(shown, chain)

    def log(rec: rr.RecordingStream) -> None:
        if side == "rig":
            rec.log(RIG_CONFIG, rr.TextDocument(json.dumps(config, indent=2), media_type="text/plain"), static=True)
            if summary:
                rec.log(RIG_SUMMARY, rr.TextDocument(summary, media_type=rr.MediaType.MARKDOWN), static=True)
        else:
            log_config(rec, config, summary)
        sensors = list(chain["sensors"]) if chain is not None else []
        for entity, (t, values) in series.items():
            role = entity.rsplit("/", 1)[-1]
            role = "reference" if entity.startswith("reference/") else role
            color = line_color(entity, role, COLORS["u"], sensors)  # a sensor's sigma-hat: its own colour
            style = rr.SeriesLines(names=role, colors=color, widths=WIDTHS.get(role, 1.5))
            rec.log(entity, style, static=True)
            log_scalars(rec, entity, np.asarray(t, dtype=float), np.asarray(values, dtype=float))

    return save_atomically(path, layout, log, APPLICATION_ID, recording_id)
