"""The recording itself: valid file, every entity path, the blueprint, the stored configuration."""

import subprocess

import numpy as np
import pytest
from commands import RERUN

from accfb_mujoco import recording

PATHS = [
    f"panels/{p}/{s}"
    for p, ss in [
        ("01_position_integral", "reference true estimate"),
        ("02_integral_estimation_error", "error"),
        ("03_integral_tracking_error", "error"),
        ("04_position", "reference true estimate"),
        ("05_position_estimation_error", "error"),
        ("06_position_tracking_error", "error"),
        ("07_velocity", "reference true estimate"),
        ("08_velocity_estimation_error", "error"),
        ("09_velocity_tracking_error", "error"),
        ("10_acceleration", "measured true"),
        ("11_initial_position_estimate", "estimate true"),
        ("12_initial_velocity_estimate", "estimate true"),
    ]
    for s in ss.split()
] + ["control/u"]


@pytest.mark.parametrize("name", ["fig2_noise_free", "fig2_paper_law", "fig3_snr25"])
def test_rerun_verifies_the_file(figures_dir, name):
    out = subprocess.run(
        [*RERUN, "rrd", "verify", str(figures_dir / f"{name}.rrd")],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr[-2000:]


def test_every_entity_path_is_present_and_estimates_start_at_eps(fig2):
    assert set(PATHS) <= set(fig2.series)
    for path in PATHS:
        t, v = fig2[path]
        assert t.size == v.size > 0 and np.all(np.isfinite(v)), path
        assert np.all(np.diff(t) > 0), path
        first = 0.05 if (path.endswith("/estimate") or "estimation_error" in path) else 0.0
        assert t[0] == pytest.approx(first), path
        assert t[-1] == pytest.approx(2.0), path


def test_errors_are_true_minus_estimate_and_true_minus_reference(fig3):
    t, true = fig3["panels/04_position/true"]
    te, est = fig3["panels/04_position/estimate"]
    _, ref = fig3["panels/04_position/reference"]
    _, est_err = fig3["panels/05_position_estimation_error/error"]
    _, trk_err = fig3["panels/06_position_tracking_error/error"]
    np.testing.assert_allclose(est_err, true[np.searchsorted(t, te)] - est, atol=1e-15)
    np.testing.assert_allclose(trk_err, true - ref, atol=1e-15)


def test_blueprint_is_the_papers_grid_plus_a_3d_view(figures_dir):
    layout = recording.blueprint_layout(figures_dir / "fig2_noise_free.rrd")
    views, containers = layout["views"], layout["containers"]
    grids = [c for c in containers.values() if c["kind"] == 4 and c["grid_columns"] == 3]
    assert len(grids) == 1
    panels = [views[v] for v in grids[0]["contents"]]
    assert [p["kind"] for p in panels] == ["TimeSeries"] * 12
    assert [p["origin"] for p in panels] == [p.path for p in recording.PANELS]
    numerals = "I II III IV V VI VII VIII IX X XI XII".split()
    assert [p["name"].split(".")[0] for p in panels] == numerals
    assert any(v["kind"] == "3D" and v["origin"] == "world" for v in views.values())
    tabs = [c for c in containers.values() if c["kind"] == 1]
    assert len(tabs) == 1 and len(tabs[0]["contents"]) == 3  # figure, 3D, estimator windows


def test_configuration_is_stored(fig3):
    cfg = fig3.config
    assert cfg["scenario"]["seed"] == 1 and cfg["scenario"]["law"] == "exact"
    assert cfg["plant"]["model_path"].endswith("slider.xml")
    from accfb_mujoco.simulation.plant import load_plant

    assert cfg["plant"]["stiffness"] == load_plant().params.stiffness
    assert set(cfg["versions"]) >= {"mujoco", "rerun", "numpy", "accfb_mujoco"}
    assert cfg["noise_sigma"] > 0
    assert "RMS" in fig3.summary


def test_the_slider_moves_in_3d(figures_dir):
    from rerun.chunk import RrdReader

    centers = []
    for chunk in RrdReader(str(figures_dir / "fig2_noise_free.rrd")).stream():
        batch = chunk.to_record_batch()
        if str(chunk.entity_path) == "/world/cart" and "Boxes3D:centers" in batch.schema.names:
            centers += [c[0][0] for c in batch.column("Boxes3D:centers").to_pylist()]
    from accfb_mujoco.recording.scene import SCENE_RATE_HZ

    duration = recording.load(figures_dir / "fig2_noise_free.rrd").config["scenario"]["duration"]
    assert len(centers) == round(duration * SCENE_RATE_HZ) + 1  # the scene at its frame rate, the last sample too
    assert min(centers) < 0.2 and max(centers) > 0.9


# ---- load refuses what it cannot read without guessing ------------------------------------------


def _rrd(path, log):
    """A small recording written directly with Rerun: ``log(rec)`` fills it."""
    import rerun as rr

    rec = rr.RecordingStream("accfb_mujoco test")
    rec.save(str(path))
    log(rec)
    rec.flush()
    rec.disconnect()
    return path


def _scalars(rec, entity, index, values):
    import rerun as rr

    rec.send_columns(entity, indexes=[index], columns=rr.Scalars.columns(scalars=values))


def test_load_refuses_a_configuration_that_is_not_json(tmp_path):
    import rerun as rr

    path = _rrd(tmp_path / "c.rrd", lambda rec: rec.log("config", rr.TextDocument("{not json"), static=True))
    with pytest.raises(recording.RecordingError, match="configuration is not JSON"):
        recording.load(path)
    assert issubclass(recording.RecordingError, ValueError)


def test_load_refuses_several_scalars_at_one_time(tmp_path):
    import rerun as rr

    def log(rec):
        rec.set_time("time", duration=0.5)
        rec.log("a", rr.Scalars([1.0, 2.0]))

    with pytest.raises(recording.RecordingError, match="2 scalars at one time"):
        recording.load(_rrd(tmp_path / "m.rrd", log))


def test_load_refuses_two_recordings_in_one_file_unless_one_is_chosen(tmp_path, figures_dir):
    a, b = figures_dir / "fig2_noise_free.rrd", figures_dir / "fig3_snr25.rrd"
    merged = tmp_path / "merged.rrd"
    out = subprocess.run([*RERUN, "rrd", "merge", str(a), str(b), "-o", str(merged)], capture_output=True)
    assert out.returncode == 0, out.stderr[-2000:]
    with pytest.raises(recording.RecordingError, match="holds 2 recordings"):
        recording.load(merged)
    from rerun.chunk import RrdReader

    wanted = RrdReader(str(b)).recordings()[0].recording_id
    chosen = recording.load(merged, recording_id=wanted)
    np.testing.assert_array_equal(
        chosen.series["panels/04_position/true"][1], recording.load(b)["panels/04_position/true"][1]
    )
    joined = tmp_path / "joined.rrd"
    joined.write_bytes(a.read_bytes() + b.read_bytes())  # two files concatenated byte by byte
    with pytest.raises(recording.RecordingError, match="not a complete Rerun recording"):
        recording.load(joined)


def test_load_reads_other_timelines_explicitly_and_refuses_ambiguous_ones(tmp_path):
    import rerun as rr

    def sequence(rec):
        _scalars(rec, "per_run", rr.TimeColumn("run", sequence=[0, 1, 2]), [1.0, 2.0, 3.0])
        _scalars(rec, "over_time", rr.TimeColumn("time", duration=[0.0, 0.5]), [4.0, 5.0])

    rec = recording.load(_rrd(tmp_path / "s.rrd", sequence))
    assert rec.timelines == {"per_run": "run", "over_time": "time"}
    np.testing.assert_array_equal(rec["per_run"][0], [0, 1, 2])
    np.testing.assert_array_equal(rec["over_time"][0], [0.0, 0.5])

    def two_without_time(rec):
        rec.send_columns(
            "a",
            indexes=[rr.TimeColumn("run", sequence=[0, 1]), rr.TimeColumn("step", sequence=[5, 6])],
            columns=rr.Scalars.columns(scalars=[1.0, 2.0]),
        )

    with pytest.raises(recording.RecordingError, match="several timelines"):
        recording.load(_rrd(tmp_path / "two.rrd", two_without_time))

    def split(rec):
        _scalars(rec, "a", rr.TimeColumn("time", duration=[0.0]), [1.0])
        _scalars(rec, "a", rr.TimeColumn("run", sequence=[3]), [2.0])

    with pytest.raises(recording.RecordingError, match="two timelines"):
        recording.load(_rrd(tmp_path / "split.rrd", split))

    def time_as_sequence(rec):
        _scalars(rec, "a", rr.TimeColumn("time", sequence=[1, 2]), [1.0, 2.0])

    with pytest.raises(recording.RecordingError, match="not durations"):
        recording.load(_rrd(tmp_path / "seq.rrd", time_as_sequence))


def test_load_refuses_a_file_that_is_not_a_recording(tmp_path):
    bad = tmp_path / "bad.rrd"
    bad.write_text("hello")
    with pytest.raises(recording.RecordingError, match="not a complete Rerun recording"):
        recording.load(bad)
    with pytest.raises(recording.RecordingError, match="no such file"):
        recording.load(tmp_path / "missing.rrd")


def test_load_refuses_damaged_and_self_joined_files_in_its_own_error(tmp_path, figures_dir):
    import struct

    good = (figures_dir / "fig2_noise_free.rrd").read_bytes()
    cases = {
        "self_joined": (good + good, "holds chunk .* twice"),  # cat a.rrd a.rrd
        "huge_length": (good[:20] + struct.pack("<Q", 2**62) + good[28:], "a damaged Rerun recording"),
        "empty_2gb": (good[:20] + struct.pack("<Q", 2**31) + good[28:], "holds no data"),
        "flipped_bit": (good[:20] + bytes([good[20] ^ 0x10]) + good[21:], "a damaged Rerun recording"),
        "bad_crc": (good[:-100] + bytes([good[-100] ^ 0x10]) + good[-99:], "CRC check failed"),
    }
    for name, (data, message) in cases.items():
        path = tmp_path / f"{name}.rrd"
        path.write_bytes(data)
        with pytest.raises(recording.RecordingError, match=message):
            recording.load(path)


def test_load_refuses_a_configuration_nested_too_deeply(tmp_path):
    import rerun as rr

    deep = "[" * 100_000 + "]" * 100_000
    path = _rrd(tmp_path / "d.rrd", lambda rec: rec.log("config", rr.TextDocument(deep), static=True))
    with pytest.raises(recording.RecordingError, match="nested too deeply"):
        recording.load(path)
