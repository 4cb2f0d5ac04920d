"""The chain recording: entity paths per joint and sensor, values read back from the .rrd, a row per cart."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
from rerun.chunk import RrdReader
from viewer_layout import cut_titles

from accfb_mujoco.recording import chain as chain_rec
from accfb_mujoco.recording.reader import blueprint_layout, load
from accfb_mujoco.simulation.loop import simulate_trace
from accfb_mujoco.simulation.plant import load_plant
from accfb_mujoco.simulation.scenario import Scenario

MODELS = Path(__file__).resolve().parents[1] / "models"


def test_chain_recording_reads_back(tmp_path):
    sc = Scenario.for_chain(duration=1.0, eps=0.5, t_max=2.0, windows=2, noise_snr_db=40.0)
    tr = simulate_trace(load_plant(MODELS / "chain3.xml"), sc)
    out = chain_rec.write(tr, tmp_path / "chain3.rrd")
    rec = load(out)
    for j in ("slide1", "slide2", "slide3"):
        for quantity in ("position", "velocity", "position_integral", "initial_position", "initial_velocity"):
            assert f"state/{j}/{quantity}/true" in rec.series and f"state/{j}/{quantity}/estimate" in rec.series
    t, err = rec["state/slide3/position_error/error"]
    v = tr.est_valid
    np.testing.assert_allclose(t, tr.t[v], atol=1e-9)
    np.testing.assert_array_equal(err, tr.x[0, v, 2] - tr.est_x[0, v, 2])
    # the estimated initial state ± 2 predicted σ, the estimate's own instants
    t0, hi = rec["state/slide2/initial_position/plus_2sigma"]
    _, lo = rec["state/slide2/initial_position/minus_2sigma"]
    ok = v & np.isfinite(tr.est_x0_std[0, :, 1])
    np.testing.assert_allclose(t0, tr.t[ok], atol=1e-9)
    np.testing.assert_array_equal(hi, tr.est_x0[0, ok, 1] + 2.0 * tr.est_x0_std[0, ok, 1])
    np.testing.assert_array_equal(lo, tr.est_x0[0, ok, 1] - 2.0 * tr.est_x0_std[0, ok, 1])
    assert "state/slide1/initial_velocity/plus_2sigma" in rec.series
    _, y = rec["measurement/accel3/measured"]
    np.testing.assert_array_equal(y, tr.y_meas[0, :, 0])
    assert "reference/slide3/position" in rec.series and "control/u" in rec.series
    assert rec.config["joints"] == ["slide1", "slide2", "slide3"]
    layout = blueprint_layout(out)
    grids = {c["name"]: c for c in layout["containers"].values() if c["kind"] == 4}
    figure = grids["Figure: a column per cart"]
    assert figure["grid_columns"] == 3 and len(figure["contents"]) == 3 * len(chain_rec.COLUMNS)  # a column per cart
    assert len(grids["Accelerometers, force, initial state"]["contents"]) == 4
    titles = {v["name"] for v in layout["views"].values()}
    assert "initial positions x̂(0) (m), every cart: true blue, estimate red, ±2σ grey" in titles
    kinds = {v["kind"] for v in layout["views"].values()}
    assert "3D" in kinds
    assert cut_titles(layout) == []  # every title, and so every colour key, shows whole
    assert all(v["legend_visible"] is False for v in layout["views"].values() if v["kind"] == "TimeSeries")


def test_accfb_sim_takes_the_general_path_for_a_chain(tmp_path, capsys):
    from accfb_mujoco.cli.sim import main

    out = tmp_path / "chain2.rrd"
    assert main(["--model", str(MODELS / "chain2.xml"), "--duration", "1.5", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert f"wrote {out}" in text and "eps = 1.05 s" in text
    rec = load(out)
    assert "state/slide2/position_error/error" in rec.series
    assert np.max(np.abs(rec["state/slide2/position_error/error"][1])) <= 5e-11
    assert main(["--model", str(MODELS / "chain2.xml"), "--eps", "0.1", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "does not honour --eps" in err


def test_accfb_sim_on_a_chain_honours_no_error_bars(tmp_path, capsys):
    """--no-error-bars on a chain: no ±2σ lines, and the estimates the same bits as with them."""
    from accfb_mujoco.cli.sim import main

    base = ["--model", str(MODELS / "chain2.xml"), "--duration", "1.3", "--noise-snr", "25"]
    assert main([*base, "--out", str(tmp_path / "bars.rrd")]) == 0
    assert main([*base, "--no-error-bars", "--out", str(tmp_path / "none.rrd")]) == 0
    capsys.readouterr()
    bars, none = load(tmp_path / "bars.rrd"), load(tmp_path / "none.rrd")
    assert "state/slide2/position_error/plus_2sigma" in bars.series
    assert not [k for k in none.series if k.endswith("2sigma")]
    assert set(none.series) < set(bars.series)
    for key in none.series:
        assert np.array_equal(none[key][1], bars[key][1]), key


def _boxes(path, entity: str) -> tuple[list[str], np.ndarray]:
    """The components logged static at ``entity``, and the times (s) of its temporal box centres."""
    static, times = [], []
    for chunk in RrdReader(str(path)).stream():
        if str(chunk.entity_path) != f"/{entity}":
            continue
        batch = chunk.to_record_batch()
        if "time" in batch.schema.names:
            if "Boxes3D:centers" in batch.schema.names:
                assert "Boxes3D:half_sizes" in batch.schema.names  # sent with the centres
                times += (batch.column("time").cast(pa.int64()).to_numpy() * 1e-9).tolist()
        else:
            static += [n for n in batch.schema.names if n.startswith("Boxes3D:")]
    return static, np.array(times)


def test_no_estimate_frame_is_drawn_before_the_first_estimate(tmp_path):
    """A static half-size drew the x̂ frame at the origin until the first estimate (eps = 1.05 s)."""
    from accfb_mujoco.cli.sim import main

    out = tmp_path / "chain2.rrd"
    assert main(["--model", str(MODELS / "chain2.xml"), "--duration", "1.5", "--out", str(out)]) == 0
    first = recording_first_estimate(out)
    static, times = _boxes(out, "world/estimate")
    assert "Boxes3D:half_sizes" not in static and "Boxes3D:centers" not in static
    assert times.size and times.min() >= first - 1e-9
    slider = tmp_path / "slider.rrd"
    assert main(["--duration", "0.5", "--out", str(slider)]) == 0
    static, times = _boxes(slider, "world/estimate")
    assert (
        "Boxes3D:half_sizes" not in static and times.min() >= load(slider)["panels/04_position/estimate"][0][0] - 1e-9
    )


def recording_first_estimate(path) -> float:
    return float(load(path)["state/slide1/position/estimate"][0][0])


def test_every_chain_panel_labels_two_ticks_or_more(tmp_path):
    from accfb_mujoco.recording.axes import labelled_step

    tr = simulate_trace(load_plant(MODELS / "chain2.xml"), Scenario.for_chain(duration=1.5, noise_snr_db=25.0))
    layout = blueprint_layout(chain_rec.write(tr, tmp_path / "c.rrd"))
    grids = {c["name"]: c for c in layout["containers"].values() if c["kind"] == 4}
    rows = {"Figure: a column per cart": len(chain_rec.COLUMNS), "Accelerometers, force, initial state": 2}
    for name, n in rows.items():
        for view in grids[name]["contents"]:
            lo, hi = layout["views"][view]["y_range"]
            step = labelled_step(hi - lo, n)
            assert np.floor(hi / step) - np.ceil(lo / step) + 1 >= 2, (layout["views"][view]["name"], lo, hi)
