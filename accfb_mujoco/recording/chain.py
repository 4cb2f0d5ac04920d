"""A chain of carts in Rerun: every cart's state, true and estimated, in a row of panels, and a 3D view.

Entity paths, on timeline ``time``, with <joint> the joint's name in the MJCF:

* ``state/<joint>/{position,velocity,position_integral}/{true,estimate}``
* ``state/<joint>/{initial_position,initial_velocity}/{true,estimate}``, and with error bars
  ``.../{plus_2sigma,minus_2sigma}`` (the estimate ± 2 predicted σ)
* ``state/<joint>/{position_error,velocity_error}/error`` (true - estimate)
* ``reference/<joint>/position`` for the controlled cart, ``control/u``
* ``measurement/<sensor>/{measured,true}`` for every accelerometer, and when the estimator estimates
  its bias, ``measurement/<sensor>/bias/estimate`` and ``measurement/<sensor>/bias/reference`` (the true
  bias, m/s^2)
* ``world/{rail,wall,carts,springs,reference,estimate}``: the 3D scene (:mod:`.scene`, the slider's
  drawing for c carts): the rail, the wall, the carts, the springs, ghosts of x* and x̂

The blueprint generalises the paper's figure: a column per cart with its position, position error,
velocity, velocity error and position integral; a second tab holds the measurements, the force and
the estimated initial state, a third the 3D view and the configuration.

Run:  accfb-sim --model models/chain2.xml
"""

from __future__ import annotations

import os
from functools import partial
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from .axes import series_view, time_axis
from .figure import time_panel
from .scene import camera, chain_scene, log_chain_scene, view_title
from .styles import COLORS, WIDTHS, key
from .writer import CONFIG_ENTITY, app_id, log_config, log_scalars, save_atomically

COLUMNS = (  # (entity under state/<joint>, panel title, unit)
    ("position", "position", "m"),
    ("position_error", "position error x − x̂", "m"),
    ("velocity", "velocity", "m/s"),
    ("velocity_error", "velocity error ẋ − v̂", "m/s"),
    ("position_integral", "position integral", "m·s"),
)


def series_of(tr) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Every time series of run 0 of a chain's :class:`~accfb_mujoco.simulation.trace.Trace`, every cart, by entity."""
    joints, sensors = tr.config["joints"], tr.config["sensors"]
    t, v = tr.t, tr.est_valid
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for k, j in enumerate(joints):
        base = f"state/{j}"
        out[f"{base}/position/true"] = (t, tr.x[0, :, k])
        out[f"{base}/position/estimate"] = (t[v], tr.est_x[0, v, k])
        out[f"{base}/velocity/true"] = (t, tr.xdot[0, :, k])
        out[f"{base}/velocity/estimate"] = (t[v], tr.est_xdot[0, v, k])
        out[f"{base}/position_integral/true"] = (t, tr.x_int[0, :, k])
        out[f"{base}/position_integral/estimate"] = (t[v], tr.est_x_int[0, v, k])
        out[f"{base}/initial_position/true"] = (t, np.full(t.size, tr.x[0, 0, k]))
        out[f"{base}/initial_position/estimate"] = (t[v], tr.est_x0[0, v, k])
        out[f"{base}/initial_velocity/true"] = (t, np.full(t.size, tr.xdot[0, 0, k]))
        out[f"{base}/initial_velocity/estimate"] = (t[v], tr.est_xdot0[0, v, k])
        out[f"{base}/position_error/error"] = (t[v], tr.x[0, v, k] - tr.est_x[0, v, k])
        out[f"{base}/velocity_error/error"] = (t[v], tr.xdot[0, v, k] - tr.est_xdot[0, v, k])
    x_std, xdot_std, x0_std, xdot0_std = (
        None if getattr(tr, field, None) is None else getattr(tr, field)[0]
        for field in ("est_x_std", "est_xdot_std", "est_x0_std", "est_xdot0_std")
    )
    out |= error_bands(t, v, joints, x_std, xdot_std)
    out |= initial_bands(t, v, joints, tr.est_x0[0], tr.est_xdot0[0], x0_std, xdot0_std)
    ci = tr.controlled
    out[f"reference/{joints[ci]}/position"] = (t, tr.x_ref[:, ci])
    out["control/u"] = (t, tr.u[0])
    bias = tr.config.get("accel_bias", 0.0)
    for r, s in enumerate(sensors):
        out[f"measurement/{s}/measured"] = (t, tr.y_meas[0, :, r])
        out[f"measurement/{s}/true"] = (t, tr.y_true[0, :, r])
        if np.any(np.isfinite(tr.est_bias[0, v, r])):  # the estimator estimates a bias per accelerometer
            out[f"measurement/{s}/bias/estimate"] = (t[v], tr.est_bias[0, v, r])
            out[f"measurement/{s}/bias/reference"] = (t, np.full(t.size, bias))
    return out


def initial_bands(t: np.ndarray, valid: np.ndarray, joints, x0, xdot0, x0_std, xdot0_std) -> dict:
    """The estimated initial state ± 2 predicted σ of every cart
    (``state/<joint>/{initial_position,initial_velocity}/{plus_2sigma,minus_2sigma}``), from the
    estimates ``x0`` (m), ``xdot0`` (m/s) and their standard deviations, (instants, carts) on the
    instants ``t`` (a std None: no band); where an estimate exists (``valid``) and its standard
    deviation is finite and positive, as :func:`error_bands`."""
    return _bands(t, valid, joints, (("initial_position", x0, x0_std), ("initial_velocity", xdot0, xdot0_std)))


def initial_roles(series: dict, joints, roles: tuple) -> tuple:
    """The roles an initial-state panel's title names: ``roles``, and the band where a cart has one."""
    banded = any(f"state/{j}/initial_{q}/plus_2sigma" in series for j in joints for q in ("position", "velocity"))
    return (*roles, "plus_2sigma") if banded else roles


def error_bands(t: np.ndarray, valid: np.ndarray, joints, x_std, xdot_std) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The predicted ±2σ lines around zero of every cart's position and velocity errors
    (``state/<joint>/{position_error,velocity_error}/{plus_2sigma,minus_2sigma}``), from the standard
    deviations ``x_std`` (m) and ``xdot_std`` (m/s), (instants, carts) on the instants ``t``, or None;
    where an estimate exists (``valid``) and its standard deviation is finite and positive: a
    noise-free run draws none."""
    return _bands(t, valid, joints, (("position_error", None, x_std), ("velocity_error", None, xdot_std)))


def _bands(t: np.ndarray, valid: np.ndarray, joints, lines) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``state/<joint>/<entity>/{plus_2sigma,minus_2sigma}``: centre ± 2 std of every cart, for each
    (entity, centre, std) of ``lines`` (centre None: zero; std None: no band), (instants, carts) on
    the instants ``t``, where ``valid`` and the std is finite and positive (and the centre finite)."""
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for k, j in enumerate(joints):
        for entity, centre, std in lines:
            if std is None:
                continue
            std_k = np.asarray(std, dtype=float)[:, k]
            with np.errstate(invalid="ignore"):
                ok = valid & np.isfinite(std_k) & (std_k > 0)
            if centre is None:
                plus, minus = 2.0 * std_k[ok], -2.0 * std_k[ok]
            else:
                centre_k = np.asarray(centre, dtype=float)[:, k]
                ok &= np.isfinite(centre_k)
                plus, minus = centre_k[ok] + 2.0 * std_k[ok], centre_k[ok] - 2.0 * std_k[ok]
            if ok.any():
                out[f"state/{j}/{entity}/plus_2sigma"] = (t[ok], plus)
                out[f"state/{j}/{entity}/minus_2sigma"] = (t[ok], minus)
    return out


def blueprint(tr, series: dict | None = None, active_tab: int = 0, measurements=()) -> rrb.Blueprint:
    """A column per cart (a row per quantity of the paper's figure), a tab of the measurements, the
    force and the estimated initial state, and a 3D tab with the configuration. ``measurements``:
    (title, entity) of further time-series views for the measurements' tab.

    As in the slider's figure: no legends (each title names its colours, in a title short enough
    to show whole), readable y-ranges that fit the data, the time axis a little past the run, and
    the cursor at the end. A column per cart leaves each panel wide enough for the time axis to
    label its seconds (the viewer labels a tick about 60 points from the next).
    """
    joints, sensors = tr.config["joints"], tr.config["sensors"]
    ci = tr.controlled
    series = series_of(tr) if series is None else series
    ends = [t[-1] for t, _ in series.values() if t.size]
    axis_x = time_axis(float(max(ends))) if ends else None

    view = partial(series_view, series, axis_x=axis_x)  # no legend, a readable y-range

    carts = []
    for entity, title, unit in COLUMNS:
        for k, j in enumerate(joints):
            contents = [f"state/{j}/{entity}/**"]
            roles = ("true", "estimate") if not entity.endswith("_error") else ()
            if f"state/{j}/{entity}/plus_2sigma" in series:  # (a rig's controller draws the band alone)
                roles = tuple(r for r in ("error", "plus_2sigma") if f"state/{j}/{entity}/{r}" in series)
            if entity == "position" and k == ci:
                contents.append(f"reference/{j}/position")
                roles = ("reference", *roles)
            name = f"{j}: {title} ({unit})" + (f": {key(roles)}" if roles else "")
            carts.append(
                view(name, [c.removesuffix("/**") for c in contents], len(COLUMNS), origin="/", contents=contents)
            )
    biased = any(p.endswith("/bias/estimate") for p in series)
    shared = [
        view(
            f"accelerometers {', '.join(sensors)} (m/s²): {key(('measured', 'true'))}"
            + ("; bias: estimate red, true grey" if biased else ""),
            ["measurement/"],
            2,
            origin="measurement",
        ),
        view("force u (N)", ["control/"], 2, origin="control"),
        view(
            f"initial positions x̂(0) (m), every cart: {key(initial_roles(series, joints, ('true', 'estimate')))}",
            [f"state/{j}/initial_position" for j in joints],
            2,
            origin="/",
            contents=[f"state/{j}/initial_position/**" for j in joints],
        ),
        view(
            f"initial velocities v̂(0) (m/s), every cart: {key(initial_roles(series, joints, ('true', 'estimate')))}",
            [f"state/{j}/initial_velocity" for j in joints],
            2,
            origin="/",
            contents=[f"state/{j}/initial_velocity/**" for j in joints],
        ),
    ]
    shared += [view(title, [entity], 3, origin=entity) for title, entity in measurements]  # a caller's own
    figure = rrb.Grid(*carts, grid_columns=len(joints), name="Figure: a column per cart")
    measurements = rrb.Grid(*shared, grid_columns=2, name="Accelerometers, force, initial state")
    start, end, _ = chain_scene(tr).rail  # the camera sees the whole rail, the wall included
    scene = rrb.Horizontal(
        rrb.Spatial3DView(
            origin="world",
            name=view_title("Carts", "true carts"),
            eye_controls=camera(start, end),
        ),
        rrb.TextDocumentView(origin=CONFIG_ENTITY, name="Configuration"),
        column_shares=[2, 1],
        name="Carts in 3D",
    )
    return rrb.Blueprint(
        rrb.Tabs(figure, measurements, scene, active_tab=active_tab), time_panel(), collapse_panels=True
    )


def write(tr, path: str | os.PathLike, active_tab: int = 0) -> Path:
    """Write run 0 of the chain trace to ``path`` as an .rrd file (atomically), opening on tab
    ``active_tab``; return the path."""
    series = series_of(tr)

    def log(rec: rr.RecordingStream) -> None:
        config = {k: v for k, v in tr.config.items()}
        log_config(rec, config)
        for entity, (t, values) in series.items():
            role = entity.rsplit("/", 1)[-1]
            role = "reference" if entity.startswith("reference/") else role
            rec.log(
                entity,
                rr.SeriesLines(names=role, colors=COLORS.get(role, COLORS["true"]), widths=WIDTHS.get(role, 1.5)),
                static=True,
            )
            log_scalars(rec, entity, t, values)
        log_chain_scene(rec, tr)

    return save_atomically(path, blueprint(tr, series, active_tab), log, application_id=app_id("chain", path))
