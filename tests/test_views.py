"""What the viewer shows: one viewer on loopback, a layout per recording, labels it can draw, every
panel's data in view, and the 3D scene drawn from the model."""

import re
import subprocess
import unicodedata
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from commands import RERUN
from rerun.chunk import RrdReader
from viewer_layout import cut_titles

from accfb_mujoco import recording
from accfb_mujoco.cli import sim as cli
from accfb_mujoco.cli.mc import mc_main
from accfb_mujoco.cli.sweep import sweep_main
from accfb_mujoco.numerics import metrics
from accfb_mujoco.numerics.statistics import SIGNALS
from accfb_mujoco.recording import viewer
from accfb_mujoco.simulation.loop import Scenario, simulate
from accfb_mujoco.simulation.plant import default_model_path, load_plant

FIGURES = ("fig2_noise_free", "fig2_paper_law", "fig3_snr25", "fig3_integral_snr25")
PACKAGE = Path(recording.__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bias_path(tmp_path_factory):
    """A short run of the bias-aware set, with a bias, recorded once."""
    out = tmp_path_factory.mktemp("bias") / "bias.rrd"
    assert (
        cli.main(["--out", str(out), "--equations", "integral-bias", "--accel-bias", "0.2", "--duration", "0.6"]) == 0
    )
    return out


@pytest.fixture(scope="module")
def mc_path(tmp_path_factory):
    """accfb-mc, 7 short runs, recorded once."""
    out = tmp_path_factory.mktemp("mc") / "mc.rrd"
    assert mc_main(["--runs", "7", "--duration", "0.4", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def sweep_path(tmp_path_factory):
    """accfb-sweep over two SNRs, 2 short runs each, recorded once."""
    out = tmp_path_factory.mktemp("sweep") / "sweep.rrd"
    assert (
        sweep_main(
            [
                "--snr",
                "20",
                "30",
                "--runs",
                "2",
                "--equations",
                "paper",
                "--duration",
                "0.6",
                "--scheduler",
                "none",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    return out


# ---- the viewer: loopback, one process, safe paths, no display ----------------------------------


class FakePopen:
    calls: list = []

    def __init__(self, argv, **kwargs):
        FakePopen.calls.append((argv, kwargs))


@pytest.fixture
def popen(monkeypatch):
    FakePopen.calls = []
    monkeypatch.setattr(viewer.subprocess, "Popen", FakePopen)
    monkeypatch.setattr(viewer.sys, "platform", "linux")
    monkeypatch.setenv("DISPLAY", ":99")
    return FakePopen.calls


def test_figures_mode_spawns_one_viewer_on_loopback_for_all_four(tmp_path, popen, monkeypatch):
    # the figures themselves are checked from the session's figures_dir: here they only need to exist
    short = {label: replace(sc, duration=2 * sc.eps) for label, sc in cli.FIGURES.items()}
    monkeypatch.setattr(cli, "FIGURES", short)
    assert cli.main(["--out-dir", str(tmp_path), "--spawn"]) == 0
    assert len(popen) == 1  # one viewer, not one per recording racing for the port
    argv, kwargs = popen[0]
    assert argv[argv.index("--bind") + 1] == "127.0.0.1" and "--new" in argv
    assert [Path(a).name for a in argv[-4:]] == [f"{n}.rrd" for n in FIGURES]
    assert kwargs["stdout"] == kwargs["stderr"] == subprocess.DEVNULL  # its log lines stay out of the terminal


def test_an_output_named_like_an_option_reaches_the_viewer_as_a_file(tmp_path, popen, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert cli.main(["--out=--new.rrd", "--duration", "0.2", "--noise-snr", "30", "--spawn"]) == 0
    argv, _ = popen[0]
    assert argv[-1] == str(tmp_path / "--new.rrd") and not argv[-1].startswith("-")
    assert argv.count("--new") == 1  # the viewer's own option, once: the file is not read as it


def test_spawn_without_a_display_is_one_line_and_exit_2_before_anything_runs(tmp_path, popen, monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert cli.main(["--out-dir", str(tmp_path / "out"), "--spawn"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "display" in err[0] and "127.0.0.1" in err[0]
    assert popen == [] and not (tmp_path / "out").exists()


# ---- several recordings at once: one application id, so one blueprint, per file ----------------


def test_each_figure_recording_has_its_own_application_id(figures_dir):
    ids = {}
    for name in FIGURES:
        reader = RrdReader(str(figures_dir / f"{name}.rrd"))
        (store,) = reader.recordings()
        ids[name] = store.application_id
        assert [b.application_id for b in reader.blueprints()] == [store.application_id]  # its own blueprint
        assert recording.load(figures_dir / f"{name}.rrd").application_id == store.application_id
    assert len(set(ids.values())) == len(FIGURES) and all(name in ids[name] for name in FIGURES)


def test_mc_sweep_and_compare_have_application_ids_of_their_own(mc_path, sweep_path, compare_recording):
    ids = {RrdReader(str(path)).recordings()[0].application_id for path in (mc_path, sweep_path, compare_recording)}
    assert len(ids) == 3 and recording.APP_ID not in ids


# ---- labels the viewer's font draws: one combining mark per letter ------------------------------


def _stacked_marks(text: str) -> list[str]:
    """Letters that carry two or more combining marks (the viewer draws only the first)."""
    bad, run = [], 0
    for i, ch in enumerate(text):
        run = run + 1 if unicodedata.combining(ch) else 0
        if run == 2:
            bad.append(text[max(0, i - 12) : i + 6])
    return bad


def test_no_label_anywhere_stacks_two_combining_marks(figures_dir, bias_path):
    for source in PACKAGE.rglob("*.py"):
        assert _stacked_marks(source.read_text(encoding="utf-8")) == [], source
    shown = [recording.load(bias_path).summary] + [recording.load(figures_dir / f"{n}.rrd").summary for n in FIGURES]
    for name in FIGURES:
        layout = recording.blueprint_layout(figures_dir / f"{name}.rrd")
        shown += [v["name"] or "" for v in layout["views"].values()]
        shown += [c["name"] or "" for c in layout["containers"].values()]
    shown += [label for label, _ in SIGNALS.values()]
    assert all(_stacked_marks(text) == [] for text in shown)
    assert any(metrics.XDOT_HAT in text for text in shown)  # the velocity estimate is labelled, as v̂


# ---- every panel shows its data ------------------------------------------------------------------


def _views(path) -> list[dict]:
    return list(recording.blueprint_layout(path)["views"].values())


def test_figure_views_open_at_the_end_without_legends_and_with_uncut_ranges(figures_dir, fig3):
    from accfb_mujoco.recording.styles import key

    layout = recording.blueprint_layout(figures_dir / "fig3_snr25.rrd")
    assert layout["time_panel"] == {"timeline": "time", "play_state": 3}  # following: the cursor at the end
    series = [v for v in layout["views"].values() if v["kind"] == "TimeSeries"]
    assert series and all(v["legend_visible"] is False for v in series)  # no legend box over the curves
    by_origin = {v["origin"]: v for v in series}
    for panel in recording.PANELS:
        lo, hi = by_origin[panel.path]["y_range"]
        assert lo < panel.y_range[0] and hi > panel.y_range[1]  # the end ticks lie inside the frame
        roles = [r for r in panel.series if f"{panel.path}/{r}" in fig3.series]
        assert set(panel.series) - set(roles) <= set(recording.figure.BAND)  # only a band may be missing
        for role in roles:  # every series of the panel lies inside its range
            if role in recording.figure.BAND:
                continue  # the band runs off the panel near eps, where it is wide
            values = fig3[f"{panel.path}/{role}"][1]
            assert lo < values.min() and values.max() < hi, (panel.path, role)
        if len(roles) > 1:
            assert by_origin[panel.path]["name"].endswith(key(roles))  # the title is the key


def test_measured_acceleration_is_drawn_as_a_band_around_the_true_one():
    from accfb_mujoco.recording.styles import WIDTHS

    # name order draws "measured" first: wider than "true", it shows around it
    assert WIDTHS["measured"] >= 2 * WIDTHS["true"]


def test_estimator_tab_has_no_empty_bias_panel_and_does_not_magnify_rounding(figures_dir, bias_path):
    views = _views(figures_dir / "fig2_noise_free.rrd")
    estimator = [v for v in views if (v["origin"] or "").startswith("estimator")]
    assert estimator and not any("bias" in v["name"] for v in estimator)  # the paper's set has no bias
    x0 = next(v for v in estimator if v["origin"] == "estimator/window_initial_position")
    lo, hi = x0["y_range"]
    assert hi - lo >= 0.02  # estimate and truth agree to 1e-13 and are drawn as one line, not as noise
    assert "max abs(estimate − true) = " in x0["name"]
    assert "estimator/bias_estimate" in recording.load(bias_path).series
    assert sum("bias" in (v["name"] or "") for v in _views(bias_path)) == 1


def test_mc_per_run_tab_shows_on_the_time_timeline_and_bands_are_filled(mc_path):
    out = mc_path
    layout = recording.blueprint_layout(out)
    assert layout["time_panel"]["timeline"] == "time"
    bars = [v for v in layout["views"].values() if (v["origin"] or "").startswith("rms_chart/")]
    assert len(bars) == len(SIGNALS) and all(v["kind"] == "BarChart" for v in bars)
    static = {}
    for chunk in RrdReader(str(out)).stream():
        entity = str(chunk.entity_path).lstrip("/")
        if entity.startswith("rms_chart/"):
            batch = chunk.to_record_batch()
            static[entity] = not any((f.metadata or {}).get(b"rerun:kind") == b"index" for f in batch.schema)
    assert len(static) == len(SIGNALS) and all(static.values())  # static: shown whichever timeline is open
    rec = recording.load(out)
    t, band = rec["mc/x_err/band"]
    tb, p5 = rec["mc/x_err/p5"]
    _, p95 = rec["mc/x_err/p95"]
    np.testing.assert_array_equal(t[::2], tb)
    np.testing.assert_array_equal(np.minimum(band[::2], band[1::2]), p5)  # the band runs p5 <-> p95
    np.testing.assert_array_equal(np.maximum(band[::2], band[1::2]), p95)


def test_compare_draws_log_abs_errors_and_sweep_log_rms(compare_recording, sweep_path):
    out = compare_recording
    rec = recording.load(out)
    t, signed = rec["compare/x_err/algebraic"]
    tl, logged = rec["compare_log10/x_err/algebraic"]
    np.testing.assert_array_equal(t, tl)
    np.testing.assert_allclose(logged, np.log10(np.abs(signed)), rtol=1e-15)
    names = [v["name"] for v in _views(out)]
    assert sum(n.startswith("log10 abs(") for n in names) == 3
    keys = [v for v in _views(out) if (v["origin"] or "").lstrip("/") == "compare_key"]
    assert len(keys) == 2  # the colour key on both tabs, the log10 and the signed errors
    key = next(
        chunk.to_record_batch().column("TextDocument:text").to_pylist()[-1][0]
        for chunk in RrdReader(str(out)).stream()
        if str(chunk.entity_path) == "/compare_key"
    )
    from accfb_mujoco.recording.styles import PALETTE
    from accfb_mujoco.simulation.compare import COLORS, ESTIMATORS

    assert not re.search(r"\(\d+, \d+, \d+\)", key)  # colours by name, never as (140, 86, 75)
    for name, color in zip(ESTIMATORS, COLORS, strict=True):
        assert f"{name} {PALETTE[tuple(color)]}" in key
    with pytest.raises(ValueError, match="no name"):
        recording.styles.color_name((1, 2, 3))
    out = sweep_path
    rec = recording.load(out)
    _, median = rec["sweep/noise_snr_db/x_err/s0/median"]
    snr, logged = rec["sweep_log10/noise_snr_db/x_err/s0/median"]
    np.testing.assert_array_equal(snr, [20, 30])
    np.testing.assert_allclose(logged, np.log10(median), rtol=1e-15)
    assert recording.blueprint_layout(out)["time_panel"]["timeline"] == "swept value"


# ---- metrics on a trace, the same from memory and from the file ---------------------------------


def test_figures_from_a_trace_equal_those_from_its_recording(tmp_path):
    trace = simulate(load_plant(), Scenario(noise_snr_db=25.0, seed=3, duration=1.0, equations="integral"))
    out = recording.write(trace, tmp_path / "run.rrd")
    back = recording.load(out)
    from_memory, from_file = metrics.error_figures(trace).as_dict(), metrics.error_figures(back.trace()).as_dict()
    assert from_memory.keys() == from_file.keys()
    for key in from_memory:
        np.testing.assert_array_equal(from_file[key], from_memory[key], err_msg=key)
    again = recording.series_of(back.trace())  # the recording's trace gives back the recording's series
    assert again.keys() == back.series.keys()
    for path, (t, values) in back.series.items():
        np.testing.assert_array_equal(again[path][0], t, err_msg=path)
        np.testing.assert_array_equal(again[path][1], values, err_msg=path)
    e = metrics.run_errors(trace)
    np.testing.assert_array_equal(e.x_err[trace.est_valid], (trace.x - trace.est_x)[trace.est_valid])
    assert np.all(np.isnan(e.x_err[~trace.est_valid]))


def test_labels_are_formatted_from_the_rms_window_and_the_settling_band():
    lo, hi = metrics.RMS_WINDOW
    assert metrics.RMS_LABEL == f"{lo:g}–{hi:g} s" and metrics.SETTLE_LABEL == f"{metrics.SETTLE_BAND * 1e3:g} mm"
    figures = metrics.ErrorFigures(*[0.5] * len(metrics.ErrorFigures.__dataclass_fields__))
    table = metrics.markdown_table({"run": figures})
    assert table.count(metrics.RMS_LABEL) == 5 and metrics.SETTLE_LABEL in table


# ---- the 3D scene's geometry comes from the model ------------------------------------------------


def _box_and_rail(path) -> tuple[list, list]:
    half, rail = None, None
    for chunk in RrdReader(str(path)).stream():
        batch = chunk.to_record_batch()
        entity = str(chunk.entity_path)
        if entity == "/world/cart" and "Boxes3D:half_sizes" in batch.schema.names:
            half = batch.column("Boxes3D:half_sizes").to_pylist()[-1][0]
        if entity == "/world/rail" and "LineStrips3D:strips" in batch.schema.names:
            rail = batch.column("LineStrips3D:strips").to_pylist()[-1][0]
    return half, rail


def test_the_scene_draws_the_models_cart_and_rail(tmp_path):
    xml = default_model_path().read_text()
    xml = xml.replace('size="0.1 0.08 0.06"', 'size="0.15 0.05 0.04"')
    xml = xml.replace('fromto="-1 0 -0.07 2 0 -0.07"', 'fromto="-0.6 0 -0.05 1.7 0 -0.05"')
    model = tmp_path / "wide.xml"
    model.write_text(xml)
    out = tmp_path / "wide.rrd"
    assert cli.main(["--model", str(model), "--out", str(out), "--duration", "0.2", "--noise-snr", "30"]) == 0
    half, rail = _box_and_rail(out)
    np.testing.assert_allclose(half, [0.15, 0.05, 0.04], rtol=1e-6)
    np.testing.assert_allclose(rail, [[-0.6, 0, -0.05], [1.7, 0, -0.05]], atol=1e-6)
    geometry = load_plant(model).params.geometry
    assert geometry.rail_start[0] == pytest.approx(-0.6) and geometry.cart_half_size == pytest.approx(
        (0.15, 0.05, 0.04)
    )


def test_rerun_verifies_every_kind_of_recording(
    tmp_path, figures_dir, bias_path, mc_path, sweep_path, compare_recording
):
    kinds = [*(figures_dir / f"{n}.rrd" for n in FIGURES), bias_path, mc_path, sweep_path, compare_recording]
    verify = subprocess.run([*RERUN, "rrd", "verify", *map(str, kinds)], capture_output=True)
    assert verify.returncode == 0, verify.stderr[-2000:]
    cut = tmp_path / "cut.rrd"  # and the check can fail: a file cut short among good ones
    cut.write_bytes(mc_path.read_bytes()[:-100])
    assert subprocess.run([*RERUN, "rrd", "verify", str(mc_path), str(cut)], capture_output=True).returncode != 0


# ---- axes the viewer labels ----------------------------------------------------------------------


def _labelled_ticks(lo: float, hi: float, rows: int = 4) -> int:
    """How many ticks of the power of ten the viewer labels in a grid of ``rows`` rows lie in [lo, hi]."""
    from accfb_mujoco.recording.axes import labelled_step

    step = labelled_step(hi - lo, rows)
    return int(np.floor(hi / step + 1e-9) - np.ceil(lo / step - 1e-9) + 1)


@pytest.mark.parametrize(
    ("lo", "hi"), [(-0.05, 0.05), (-1e-13, 1e-13), (-44.0, 56.0), (0.0, 5.1), (-0.4, 0.4), (0.99, 1.01), (3.0, 3.0001)]
)
def test_a_readable_range_holds_its_data_and_two_labelled_ticks(lo, hi):
    from accfb_mujoco.recording.axes import readable

    a, b = readable(lo, hi)
    assert a < lo and hi < b  # the data and its end ticks' labels inside the frame
    assert _labelled_ticks(a, b) >= 2


def test_no_figure_panel_reads_only_zero(figures_dir, mc_path):
    """Fig. 2's panels V and VIII (errors of 1e-13 in a range of ±0.05), Fig. 3's X, the velocity band."""
    for path, rows in ((figures_dir / "fig2_noise_free.rrd", 4), (figures_dir / "fig3_snr25.rrd", 4), (mc_path, 3)):
        for view in _views(path):
            if view.get("y_range"):
                assert _labelled_ticks(*view["y_range"], rows) >= 2, (path.name, view["name"], view["y_range"])


def test_an_isolated_spike_does_not_set_a_panels_range():
    t = np.linspace(0.0, 2.0, 2001)
    error = 0.02 * np.sin(7 * t)
    error[60] = 10.0  # one sample, 10 m, just after the start
    panel = next(p for p in recording.PANELS if p.numeral == "V")
    lo, hi = recording.panel_range(panel, {f"{panel.path}/error": (t, error)})
    assert hi < 1.0 and lo < -0.02 and hi > 0.02  # the spike runs off the panel; the rest fills it
    error[60:160] = 0.5  # a transient of 0.1 s is data, not a spike: it is shown
    lo, hi = recording.panel_range(panel, {f"{panel.path}/error": (t, error)})
    assert hi > 0.5


def test_no_title_or_row_of_tabs_is_cut_at_the_docs_size(
    figures_dir, bias_path, mc_path, sweep_path, compare_recording
):
    """Every title shows whole at 1600 points, so every colour key can be read (tests/viewer_layout.py)."""
    paths = [*(figures_dir / f"{name}.rrd" for name in FIGURES), bias_path, mc_path, sweep_path, compare_recording]
    for path in paths:
        assert cut_titles(recording.blueprint_layout(path)) == [], path.name
