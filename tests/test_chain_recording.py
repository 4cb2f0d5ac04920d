"""The chain recording: entity paths per joint and sensor, values read back from the .rrd, a row per cart."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from accfb_mujoco.recording import chain as chain_rec
from accfb_mujoco.recording.reader import blueprint_layout, load
from accfb_mujoco.simulation.chain_loop import run_chain
from accfb_mujoco.simulation.plant import load_plant
from accfb_mujoco.simulation.scenario import Scenario

MODELS = Path(__file__).resolve().parents[1] / "models"


def test_chain_recording_reads_back(tmp_path):
    sc = Scenario.for_chain(duration=1.0, eps=0.5, t_max=2.0, windows=2, noise_snr_db=40.0)
    tr = run_chain(load_plant(MODELS / "chain3.xml"), sc)
    out = chain_rec.write(tr, tmp_path / "chain3.rrd")
    rec = load(out)
    for j in ("slide1", "slide2", "slide3"):
        for quantity in ("position", "velocity", "position_integral", "initial_position", "initial_velocity"):
            assert f"state/{j}/{quantity}/true" in rec.series and f"state/{j}/{quantity}/estimate" in rec.series
    t, err = rec["state/slide3/position_error/error"]
    v = tr.est_valid
    np.testing.assert_allclose(t, tr.t[v], atol=1e-9)
    np.testing.assert_array_equal(err, tr.x[0, v, 2] - tr.est_x[0, v, 2])
    _, y = rec["measurement/accel3/measured"]
    np.testing.assert_array_equal(y, tr.y_meas[0, :, 0])
    assert "reference/slide3/position" in rec.series and "control/u" in rec.series
    assert rec.config["joints"] == ["slide1", "slide2", "slide3"]
    layout = blueprint_layout(out)
    grids = [c for c in layout["containers"].values() if c["grid_columns"] == len(chain_rec.COLUMNS)]
    assert len(grids) == 1 and len(grids[0]["contents"]) == 3 * len(chain_rec.COLUMNS) + 5  # a row per cart + 1
    kinds = {v["kind"] for v in layout["views"].values()}
    assert "3D" in kinds


def test_accfb_sim_takes_the_general_path_for_a_chain(tmp_path, capsys):
    from accfb_mujoco.cli.sim import main

    out = tmp_path / "chain2.rrd"
    assert main(["--model", str(MODELS / "chain2.xml"), "--duration", "1.5", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert f"wrote {out}" in text and "eps = 1.05 s" in text
    rec = load(out)
    assert "state/slide2/position_error/error" in rec.series
    assert np.max(np.abs(rec["state/slide2/position_error/error"][1])) <= 1e-9
    assert main(["--model", str(MODELS / "chain2.xml"), "--eps", "0.1", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "does not honour --eps" in err
