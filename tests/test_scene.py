"""The 3D scene, one drawing for n carts (recording/scene.py): the slider is the chain of one cart.

Before the two scenes were one, the slider's (``recording/scene.py``) and a chain's
(``recording/chain.py``) each had their own drawing; both are kept here, as they were, as the
reference: every world/* entity the one drawing logs, for the slider and for chains of two and
three carts, holds the same values, instant for instant, under the same paths.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import rerun as rr
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

from accfb_mujoco.recording import chain as chain_rec
from accfb_mujoco.recording import scene
from accfb_mujoco.recording.reader import blueprint_layout
from accfb_mujoco.recording.styles import COLORS
from accfb_mujoco.recording.writer import TIMELINE, save_atomically
from accfb_mujoco.simulation.chain_loop import run_chain
from accfb_mujoco.simulation.loop import Scenario, simulate
from accfb_mujoco.simulation.plant import load_plant

MODELS = Path(__file__).resolve().parents[1] / "models"
SLIDER = {"/world/rail", "/world/wall", "/world/cart", "/world/reference", "/world/estimate", "/world/spring"}
GREY = (90, 90, 90)
CHAIN = {"/world/rail", "/world/wall", "/world/carts", "/world/reference", "/world/estimate", "/world/springs"}


def _keep(t):
    step = max(1, int(round(1.0 / (100.0 * np.median(np.diff(t)))))) if t.size > 1 else 1
    keep = np.zeros(t.size, dtype=bool)
    keep[::step] = True
    keep[-1] = True
    return keep


def former_slider_scene(rec, trace) -> None:  # recording/scene.log_scene before the scenes were one
    geometry = trace.config["plant"]["geometry"]
    hx, hy, hz = geometry["cart_half_size"]
    ox, oy, oz = geometry["cart_offset"]
    start, end = np.array(geometry["rail_start"]), np.array(geometry["rail_end"])
    rail = rr.LineStrips3D([[start, end]], colors=(90, 90, 90), radii=geometry["rail_radius"])
    rec.log("world/rail", rail, static=True)
    wall = start[0]
    rec.log(
        "world/wall",
        rr.Boxes3D(centers=[[wall - 0.02, oy, oz]], half_sizes=[(0.02, 0.15, 0.15)], colors=GREY, fill_mode="solid"),
        static=True,
    )
    keep = _keep(trace.t)
    time = [rr.TimeColumn(TIMELINE, duration=trace.t[keep])]

    def cart(entity, role, x, t, fill):
        rec.log(entity, rr.Boxes3D.from_fields(colors=COLORS[role], fill_mode=fill), static=True)
        centers = np.tile([ox, oy, oz], (x.size, 1))
        centers[:, 0] += x
        sizes = np.tile([hx, hy, hz], (x.size, 1))
        rec.send_columns(entity, indexes=t, columns=rr.Boxes3D.columns(centers=centers, half_sizes=sizes))

    cart("world/cart", "true", trace.x[keep], time, "solid")
    cart("world/reference", "reference", trace.x_ref[keep], time, "majorwireframe")
    v = trace.est_valid & keep
    cart("world/estimate", "estimate", trace.est_x[v], [rr.TimeColumn(TIMELINE, duration=trace.t[v])], "majorwireframe")
    n = 24
    frac = np.linspace(0.0, 1.0, n)
    zig = np.where(np.arange(n) % 2 == 0, -1.0, 1.0) * 0.5 * hz
    zig[[0, -1]] = 0.0
    left = trace.x[keep] + ox - hx
    strips = np.zeros((left.size, n, 3))
    strips[:, :, 0] = wall + frac[None, :] * (left - wall)[:, None]
    strips[:, :, 1] = oy
    strips[:, :, 2] = oz + zig[None, :]
    rec.log("world/spring", rr.LineStrips3D.from_fields(colors=(160, 160, 60), radii=0.004), static=True)
    rec.send_columns("world/spring", indexes=time, columns=rr.LineStrips3D.columns(strips=strips))


def former_chain_scene(rec, tr) -> None:  # recording/chain._log_scene before the scenes were one
    geo = tr.config["geometry"]
    rest, half = np.array(geo["rest_m"]), np.array(geo["half_size_m"])
    c = rest.size
    keep = _keep(tr.t)
    wall = rest[0] - 0.8
    hz = float(half[:, 2].max())
    end = float(np.nanmax(rest + tr.x[0, :, :c].max(axis=0))) + 0.6
    rec.log("world/rail", rr.LineStrips3D([[[wall, 0, -hz], [end, 0, -hz]]], colors=GREY, radii=0.005), static=True)
    rec.log(
        "world/wall",
        rr.Boxes3D(centers=[[wall - 0.02, 0, 0]], half_sizes=[[0.02, 0.15, 0.15]], colors=GREY, fill_mode="solid"),
        static=True,
    )
    time = [rr.TimeColumn(TIMELINE, duration=tr.t[keep])]
    pos = rest[None, :] + tr.x[0][keep][:, :c]

    def boxes(entity, role, x, index, fill):
        rec.log(entity, rr.Boxes3D.from_fields(colors=COLORS[role], fill_mode=fill), static=True)
        centers = np.zeros((x.shape[0], c, 3))
        centers[:, :, 0] = x
        sizes = np.broadcast_to(half, centers.shape).reshape(-1, 3)
        columns = rr.Boxes3D.columns(centers=centers.reshape(-1, 3), half_sizes=sizes)
        rec.send_columns(entity, indexes=index, columns=columns.partition([c] * x.shape[0]))

    boxes("world/carts", "true", pos, time, "solid")
    ci = tr.controlled
    ref = np.zeros((int(keep.sum()), 1, 3))
    ref[:, 0, 0] = rest[ci] + tr.x_ref[keep, ci]
    style = rr.Boxes3D.from_fields(colors=COLORS["reference"], fill_mode="majorwireframe")
    rec.log("world/reference", style, static=True)
    ref_sizes = np.broadcast_to(half[ci], (ref.shape[0], 3))
    rec.send_columns(
        "world/reference", indexes=time, columns=rr.Boxes3D.columns(centers=ref.reshape(-1, 3), half_sizes=ref_sizes)
    )
    v = tr.est_valid & keep
    est = rest[None, :] + tr.est_x[0][v][:, :c]
    boxes("world/estimate", "estimate", est, [rr.TimeColumn(TIMELINE, duration=tr.t[v])], "majorwireframe")
    n = 24
    frac = np.linspace(0.0, 1.0, n)
    zig = np.where(np.arange(n) % 2 == 0, -1.0, 1.0) * 0.04
    zig[[0, -1]] = 0.0
    strips = []
    for a, b in geo["springs"]:
        left = np.full(pos.shape[0], wall) if a < 0 else pos[:, a] + half[a, 0]
        right = pos[:, b] - half[b, 0]
        s = np.zeros((pos.shape[0], n, 3))
        s[:, :, 0] = left[:, None] + frac[None, :] * (right - left)[:, None]
        s[:, :, 2] = zig[None, :]
        strips.append(s)
    all_strips = np.stack(strips, axis=1)
    rec.log("world/springs", rr.LineStrips3D.from_fields(colors=(160, 160, 60), radii=0.004), static=True)
    columns = rr.LineStrips3D.columns(strips=list(all_strips.reshape(-1, n, 3)))
    rec.send_columns("world/springs", indexes=time, columns=columns.partition([len(strips)] * pos.shape[0]))


def world(path) -> dict[str, list[dict]]:
    """Every world/* chunk's columns (the time as ns, each component as Python values), by entity."""
    out: dict[str, list[dict]] = {}
    reader = RrdReader(str(path))
    for chunk in reader.stream(store=reader.recordings()[0]):
        entity = str(chunk.entity_path)
        if entity.startswith("/world"):
            batch = chunk.to_record_batch()
            columns = {
                name: (batch.column(name).cast(pa.int64()) if name == TIMELINE else batch.column(name)).to_pylist()
                for name in batch.schema.names
                if ":" in name or name == TIMELINE
            }
            out.setdefault(entity, []).append(columns)
    return out


def rows(chunks: dict[str, list[dict]]) -> dict[str, list[str]]:
    """Each entity's rows (its time and component values, one JSON text each), sorted: what is drawn,
    whichever chunks Rerun's SDK batched the calls into (its batching flushes on a timer)."""
    out = {}
    for entity, parts in chunks.items():
        texts = []
        for columns in parts:
            names = sorted(columns)
            for values in zip(*(columns[n] for n in names), strict=True):
                texts.append(json.dumps(dict(zip(names, values, strict=True)), sort_keys=True))
        out[entity] = sorted(texts)
    return out


def drawn(tmp_path, name, draw, trace) -> dict[str, list[dict]]:
    return world(save_atomically(tmp_path / f"{name}.rrd", rrb.Blueprint(), lambda rec: draw(rec, trace), name))


# the tests that draw chain_run's runs share one pytest worker, so each run is made once under xdist too
SHARED = pytest.mark.xdist_group("test_scene_chain_runs")


@functools.cache
def chain_run(model: str):
    """A chain's 3.5 s run at 25 dB, made once for the tests that draw it. The scene draws no standard
    deviation: error_bars=False spares their covariance (the run's states and estimates the same bits)."""
    return run_chain(
        load_plant(MODELS / f"{model}.xml"),
        Scenario.for_chain(duration=3.5, noise_snr_db=25.0, seed=2, error_bars=False),
    )


@pytest.fixture(scope="module")
def slider_run():
    return simulate(load_plant(), Scenario(noise_snr_db=25.0, seed=1, duration=1.0))


@SHARED
@pytest.mark.parametrize("model", ["chain2", "chain3"])
def test_a_chain_is_drawn_as_before(tmp_path, model):
    tr = chain_run(model)
    now = drawn(tmp_path, "now", scene.log_chain_scene, tr)
    assert set(now) == CHAIN
    assert rows(now) == rows(drawn(tmp_path, "before", former_chain_scene, tr))


def test_the_slider_is_drawn_as_before_as_a_chain_of_one_cart(tmp_path, slider_run):
    now = drawn(tmp_path, "now", scene.log_scene, slider_run)
    assert set(now) == SLIDER
    assert rows(now) == rows(drawn(tmp_path, "before", former_slider_scene, slider_run))
    s = scene.slider_scene(slider_run)
    assert s.origin.shape == s.half.shape == (1, 3) and s.springs == ((-1, 0),)


@SHARED
def test_the_scene_draws_what_each_cart_does(tmp_path):
    """Independently of either drawing: cart k's box at its rest position plus q_k, each spring from
    the face before it (the wall at the rail's start) to the next cart's left face."""
    tr = chain_run("chain3")
    chunks = drawn(tmp_path, "now", scene.log_chain_scene, tr)
    rest = np.array(tr.config["geometry"]["rest_m"])
    half = np.array(tr.config["geometry"]["half_size_m"])
    (carts,) = [c for c in chunks["/world/carts"] if TIMELINE in c]
    t = np.array(carts[TIMELINE]) * 1e-9
    rows = np.searchsorted(tr.t, t - 1e-12)
    centers = np.array(carts["Boxes3D:centers"])  # (instants, carts, 3)
    np.testing.assert_array_equal(centers[:, :, 0], (rest + tr.x[0, rows, :3]).astype(np.float32))  # stored as f32
    (springs,) = [c for c in chunks["/world/springs"] if TIMELINE in c]
    strips = springs["LineStrips3D:strips"]
    first = np.array(strips[0])  # (springs, points, 3) at t = 0
    wall = rest[0] - scene.CHAIN_WALL_GAP
    for (a, b), strip in zip(tr.config["geometry"]["springs"], first, strict=True):
        begin = wall if a < 0 else rest[a] + tr.x[0, 0, a] + half[a, 0]
        end = rest[b] + tr.x[0, 0, b] - half[b, 0]
        assert strip[0][0] == pytest.approx(begin) and strip[-1][0] == pytest.approx(end)
    (estimate,) = [c for c in chunks["/world/estimate"] if TIMELINE in c]
    assert min(estimate[TIMELINE]) * 1e-9 >= tr.t[tr.est_valid][0] - 1e-12  # no x̂ frame before the first estimate


@SHARED
def test_both_3d_views_name_their_colours(tmp_path, slider_run):
    from accfb_mujoco import recording

    tr = chain_run("chain2")
    titles = {}
    for name, path in (
        ("slider", recording.write(slider_run, tmp_path / "s.rrd")),
        ("chain", chain_rec.write(tr, tmp_path / "c.rrd")),
    ):
        (view,) = [v for v in blueprint_layout(path)["views"].values() if v["origin"].strip("/") == "world"]
        titles[name] = view["name"]
    assert titles == {
        "slider": "Slider in 3D: true cart (blue), x* (grey frame), x̂ (red frame)",  # as it was
        "chain": "Carts in 3D: true carts (blue), x* (grey frame), x̂ (red frame)",  # was "true (solid)"
    }
