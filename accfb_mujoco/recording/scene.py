"""Carts on a rail in 3D: the rail, the wall, the springs, the true carts, and ghosts at x* and x̂.

One drawing for any number of carts (:func:`log_carts` of a :class:`Scene`); the slider is the
chain of one cart. Each kind of trace gives its scene from the geometry it carries:

* the slider's (:func:`slider_scene`): ``trace.config["plant"]["geometry"]``, read from the compiled
  model by :func:`accfb_mujoco.simulation.plant.scene_geometry`: the cart's half-sizes and centre
  from its geom, the rail's ends from the rail geom (else the cart's travel), the wall at the
  rail's start. A trace without it gets no 3D scene;
* a chain's (:func:`chain_scene`): ``tr.config["geometry"]``, each cart's rest position and box and
  the springs as pairs of carts (-1 the wall); the wall 0.8 m before the first cart, the rail from
  the wall to 0.6 m past the furthest any cart went, under the carts.

Entity paths, on timeline ``time`` (users' scripts read them, so each kind keeps its own names):
``world/rail`` and ``world/wall`` (static), ``world/reference`` (the controlled cart at x*) and
``world/estimate`` (every cart at x̂, from the first estimate on), and the true carts and the
springs at ``world/cart`` and ``world/spring`` for the slider, ``world/carts`` and
``world/springs`` for a chain.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from ..numerics.metrics import X_HAT
from .styles import COLOR_NAMES, COLORS
from .writer import TIMELINE

SPRING_POINTS = 24
SCENE_RATE_HZ = 100.0
WALL_HALF_SIZE = (0.02, 0.15, 0.15)  # m: the picture's wall, a plate at the rail's start
GREY = (90, 90, 90)
SPRING_COLOR = (160, 160, 60)
SPRING_RADIUS = 0.004  # m
TRAVEL_RAIL_RADIUS = 0.005  # m: a rail drawn under the carts' travel, where the model has none
CHAIN_WALL_GAP = 0.8  # m: a chain's wall sits this far before the first cart's rest position
CHAIN_RAIL_PAST = 0.6  # m: a chain's rail ends this far past the furthest cart
CHAIN_ZIGZAG = 0.04  # m: half the height of a chain's springs' zigzag


def view_title(what: str, carts: str) -> str:
    """The 3D view's title, its colour key: ``view_title("Slider", "true cart")``."""
    grey, red, blue = (COLOR_NAMES[role] for role in ("reference", "estimate", "true"))
    return f"{what} in 3D: {carts} ({blue}), x* ({grey} frame), {X_HAT} ({red} frame)"


def camera(start, end) -> rrb.EyeControls3D:
    """A camera in front of and above the middle of the rail from ``start`` to ``end`` (m), far enough
    back to see all of it, the wall at its start included."""
    start, end = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    target, length = 0.5 * (start + end), float(np.linalg.norm(end - start))
    return rrb.EyeControls3D(
        position=tuple(target + [0.0, -0.9 * length, 0.35 * length]), look_target=tuple(target), eye_up=(0, 0, 1)
    )


@dataclass(frozen=True)
class Scene:
    """What the 3D view draws for c carts, in the world frame (m).

    ``origin`` (c, 3) is each cart's box centre at q = 0 and ``half`` (c, 3) its half-sizes;
    ``rail`` the rail's (start, end, radius), the wall at its start; ``springs`` pairs (a, b), a
    spring from cart a's right face (a = -1: the wall) to cart b's left face, zigzagging by
    ``zigzag`` about cart b's centre height; ``controlled`` the cart whose reference x* is drawn;
    ``carts`` and ``spring_entity`` the entity paths of the true carts and of the springs.
    """

    origin: np.ndarray
    half: np.ndarray
    rail: tuple[np.ndarray, np.ndarray, float]
    springs: tuple[tuple[int, int], ...]
    zigzag: float
    controlled: int
    carts: str
    spring_entity: str


def slider_scene(trace) -> Scene | None:
    """The slider's scene (one cart), from its configuration's model geometry; None without it."""
    geometry = ((trace.config or {}).get("plant") or {}).get("geometry")
    if not geometry or not trace.t.size:
        return None
    hx, hy, hz = geometry["cart_half_size"]
    ox, oy, oz = geometry["cart_offset"]
    if geometry.get("rail_start") is not None:
        rail = (np.array(geometry["rail_start"]), np.array(geometry["rail_end"]), geometry["rail_radius"])
    else:  # no rail in the model: the cart's travel, under the cart
        travel = np.concatenate([trace.x[np.isfinite(trace.x)], trace.x_ref[np.isfinite(trace.x_ref)]])
        start = np.array([travel.min() + ox - 2 * hx, oy, oz - hz]) if travel.size else np.array([ox - 2 * hx, oy, oz])
        end = start + [float(np.ptp(travel)) + 4 * hx if travel.size else 4 * hx, 0.0, 0.0]
        rail = (start, end, TRAVEL_RAIL_RADIUS)
    return Scene(
        origin=np.array([[ox, oy, oz]]),
        half=np.array([[hx, hy, hz]]),
        rail=rail,
        springs=((-1, 0),),
        zigzag=0.5 * hz,
        controlled=0,
        carts="world/cart",
        spring_entity="world/spring",
    )


def chain_scene(tr) -> Scene:
    """A chain's scene, from its configuration's layout and run 0's travel."""
    geo = tr.config["geometry"]
    rest, half = np.array(geo["rest_m"], dtype=float), np.array(geo["half_size_m"], dtype=float)
    c = rest.size
    wall = rest[0] - CHAIN_WALL_GAP
    hz = float(half[:, 2].max())
    end = float(np.nanmax(rest + tr.x[0, :, :c].max(axis=0))) + CHAIN_RAIL_PAST
    origin = np.zeros((c, 3))
    origin[:, 0] = rest
    return Scene(
        origin=origin,
        half=half,
        rail=(np.array([wall, 0.0, -hz]), np.array([end, 0.0, -hz]), TRAVEL_RAIL_RADIUS),
        springs=tuple((int(a), int(b)) for a, b in geo["springs"]),
        zigzag=CHAIN_ZIGZAG,
        controlled=int(tr.controlled),
        carts="world/carts",
        spring_entity="world/springs",
    )


def log_scene(rec: rr.RecordingStream, trace) -> None:
    """The slider in 3D (a :class:`~accfb_mujoco.simulation.trace.CartView` or a recorded trace)."""
    scene = slider_scene(trace)
    if scene is not None:
        log_carts(rec, scene, trace.t, trace.x[:, None], trace.x_ref, trace.est_valid, trace.est_x[:, None])


def log_chain_scene(rec: rr.RecordingStream, tr) -> None:
    """Run 0 of a chain's :class:`~accfb_mujoco.simulation.trace.Trace` in 3D."""
    c = len(tr.config["geometry"]["rest_m"])
    x_ref = tr.x_ref[:, tr.controlled]
    log_carts(rec, chain_scene(tr), tr.t, tr.x[0, :, :c], x_ref, tr.est_valid, tr.est_x[0, :, :c])


def log_carts(
    rec: rr.RecordingStream,
    scene: Scene,
    t: np.ndarray,
    x: np.ndarray,
    x_ref: np.ndarray,
    est_valid: np.ndarray,
    est_x: np.ndarray,
) -> None:
    """Draw ``scene`` over time: the carts at positions ``x`` (T, c) in m (0 at rest), the controlled
    cart's reference ``x_ref`` (T,), and the estimates ``est_x`` (T, c) where ``est_valid`` (T,)."""
    start, end, radius = scene.rail
    rec.log("world/rail", rr.LineStrips3D([[start, end]], colors=GREY, radii=radius), static=True)
    wall = start[0]
    wx = WALL_HALF_SIZE[0]
    _, wy, wz = scene.origin[0]
    rec.log(
        "world/wall",
        rr.Boxes3D(centers=[[wall - wx, wy, wz]], half_sizes=[WALL_HALF_SIZE], colors=GREY, fill_mode="solid"),
        static=True,
    )
    # The scene is for the eye: at most SCENE_RATE_HZ frames per second (the last sample always),
    # while every time series keeps every sample.
    step = max(1, int(round(1.0 / (SCENE_RATE_HZ * np.median(np.diff(t)))))) if t.size > 1 else 1
    keep = np.zeros(t.size, dtype=bool)
    keep[::step] = True
    keep[-1] = True
    time = [rr.TimeColumn(TIMELINE, duration=t[keep])]

    def boxes(entity: str, role: str, carts: np.ndarray, positions: np.ndarray, index: list, fill: str) -> None:
        # only the style is static: a static half-size would draw the box at the origin before its
        # first centre (the estimate's before eps)
        rec.log(entity, rr.Boxes3D.from_fields(colors=COLORS[role], fill_mode=fill), static=True)
        k, n = positions.shape
        centers = np.broadcast_to(scene.origin[carts], (k, n, 3)).copy()
        centers[:, :, 0] += positions
        sizes = np.broadcast_to(scene.half[carts], (k, n, 3)).reshape(-1, 3)
        columns = rr.Boxes3D.columns(centers=centers.reshape(-1, 3), half_sizes=sizes)
        rec.send_columns(entity, indexes=index, columns=columns.partition([n] * k))

    every = np.arange(scene.origin.shape[0])
    boxes(scene.carts, "true", every, x[keep], time, "solid")
    boxes("world/reference", "reference", np.array([scene.controlled]), x_ref[keep][:, None], time, "majorwireframe")
    v = est_valid & keep
    if v.any():
        boxes("world/estimate", "estimate", every, est_x[v], [rr.TimeColumn(TIMELINE, duration=t[v])], "majorwireframe")

    if not scene.springs:
        return
    # the springs: zigzags from the wall or a cart's right face to the next cart's left face
    n = SPRING_POINTS
    frac = np.linspace(0.0, 1.0, n)
    zig = np.where(np.arange(n) % 2 == 0, -1.0, 1.0) * scene.zigzag
    zig[[0, -1]] = 0.0
    pos = scene.origin[:, 0] + x[keep]  # each cart's centre along the rail, (K', c)
    strips = np.zeros((pos.shape[0], len(scene.springs), n, 3))
    for i, (a, b) in enumerate(scene.springs):
        left = np.full(pos.shape[0], wall) if a < 0 else pos[:, a] + scene.half[a, 0]
        right = pos[:, b] - scene.half[b, 0]
        strips[:, i, :, 0] = left[:, None] + frac[None, :] * (right - left)[:, None]
        strips[:, i, :, 1] = scene.origin[b, 1]
        strips[:, i, :, 2] = scene.origin[b, 2] + zig[None, :]
    # static data would shadow temporal data of the same component: only style is static
    rec.log(scene.spring_entity, rr.LineStrips3D.from_fields(colors=SPRING_COLOR, radii=SPRING_RADIUS), static=True)
    columns = rr.LineStrips3D.columns(strips=list(strips.reshape(-1, n, 3)))
    rec.send_columns(scene.spring_entity, indexes=time, columns=columns.partition([len(scene.springs)] * pos.shape[0]))
