"""The slider in 3D: rail, wall, spring, the true cart, and ghosts at x* and x̂."""

from __future__ import annotations

import numpy as np
import rerun as rr

from .styles import COLORS
from .writer import TIMELINE

# Geometry of the 3D view, in m.
_CART_HALF = (0.1, 0.08, 0.06)
_WALL_X = -0.8
_SPRING_POINTS = 24
SCENE_RATE_HZ = 100.0


def log_scene(rec: rr.RecordingStream, trace) -> None:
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
