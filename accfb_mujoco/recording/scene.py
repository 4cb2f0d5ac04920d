"""The slider in 3D: rail, wall, spring, the true cart, and ghosts at x* and x̂.

The geometry is the model's (``trace.config["plant"]["geometry"]``, read from the compiled
model by :func:`accfb_mujoco.simulation.plant.scene_geometry`): the cart's half-sizes from its
geom, the rail's ends from the rail geom, and the wall at the rail's start. A trace without it
gets no 3D scene.
"""

from __future__ import annotations

import numpy as np
import rerun as rr

from .styles import COLORS
from .writer import TIMELINE

SPRING_POINTS = 24
SCENE_RATE_HZ = 100.0
WALL_HALF_SIZE = (0.02, 0.15, 0.15)  # m: the picture's wall, a plate at the rail's start
GREY = (90, 90, 90)


def log_scene(rec: rr.RecordingStream, trace) -> None:
    """The slider in 3D: rail, wall, spring, the true cart, and ghosts at x* and x_hat."""
    geometry = ((trace.config or {}).get("plant") or {}).get("geometry")
    if not geometry or not trace.t.size:
        return
    hx, hy, hz = geometry["cart_half_size"]
    ox, oy, oz = geometry["cart_offset"]
    travel = np.concatenate([trace.x[np.isfinite(trace.x)], trace.x_ref[np.isfinite(trace.x_ref)]])
    if geometry.get("rail_start") is not None:
        start, end = np.array(geometry["rail_start"]), np.array(geometry["rail_end"])
        radius = geometry["rail_radius"]
        rec.log("world/rail", rr.LineStrips3D([[start, end]], colors=GREY, radii=radius), static=True)
    else:  # no rail in the model: the cart's travel, under the cart
        start = np.array([travel.min() + ox - 2 * hx, oy, oz - hz]) if travel.size else np.array([ox - 2 * hx, oy, oz])
        end = start + [float(np.ptp(travel)) + 4 * hx if travel.size else 4 * hx, 0.0, 0.0]
        rec.log("world/rail", rr.LineStrips3D([[start, end]], colors=GREY, radii=0.005), static=True)
    wall = start[0]
    wx = WALL_HALF_SIZE[0]
    rec.log(
        "world/wall",
        rr.Boxes3D(centers=[[wall - wx, oy, oz]], half_sizes=[WALL_HALF_SIZE], colors=GREY, fill_mode="solid"),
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
        # only the style is static: a static half-size would draw the box at the origin before its
        # first centre (the estimate's before eps)
        rec.log(entity, rr.Boxes3D.from_fields(colors=COLORS[role], fill_mode=fill), static=True)
        centers = np.tile([ox, oy, oz], (x.size, 1))
        centers[:, 0] += x
        sizes = np.tile([hx, hy, hz], (x.size, 1))
        rec.send_columns(entity, indexes=t, columns=rr.Boxes3D.columns(centers=centers, half_sizes=sizes))

    cart("world/cart", "true", trace.x[keep], time, "solid")
    cart("world/reference", "reference", trace.x_ref[keep], time, "majorwireframe")
    v = trace.est_valid & keep
    if v.any():
        t_est = [rr.TimeColumn(TIMELINE, duration=trace.t[v])]
        cart("world/estimate", "estimate", trace.est_x[v], t_est, "majorwireframe")

    # the spring: a zigzag from the wall to the cart's left face
    n = SPRING_POINTS
    frac = np.linspace(0.0, 1.0, n)
    zig = np.where(np.arange(n) % 2 == 0, -1.0, 1.0) * 0.5 * hz
    zig[[0, -1]] = 0.0
    left = trace.x[keep] + ox - hx
    strips = np.zeros((left.size, n, 3))
    strips[:, :, 0] = wall + frac[None, :] * (left - wall)[:, None]
    strips[:, :, 1] = oy
    strips[:, :, 2] = oz + zig[None, :]
    # static data would shadow temporal data of the same component: only style is static
    rec.log("world/spring", rr.LineStrips3D.from_fields(colors=(160, 160, 60), radii=0.004), static=True)
    rec.send_columns("world/spring", indexes=time, columns=rr.LineStrips3D.columns(strips=strips))
