"""``accfb-estimate``: the shipped example log, its outputs, and one line for every bad input."""

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from commands import call
from viewer_layout import cut_titles

from accfb_mujoco import EstimatorConfig, estimate, recording
from accfb_mujoco.cli.estimate import main
from accfb_mujoco.numerics.logdata import read_log
from accfb_mujoco.simulation.plant import default_model_path, load_plant

EXAMPLE = Path(__file__).resolve().parents[1] / "docs" / "example" / "slider_log.csv"
PARAMS = load_plant().params
PLANT = ["--mass", repr(PARAMS.mass), "--damping", repr(PARAMS.damping), "--stiffness", repr(PARAMS.stiffness)]
ERRORS = ("02_integral_estimation_error", "05_position_estimation_error", "08_velocity_estimation_error")


def read_csv(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], rows[1:]


def head(path: Path, rows: int, columns=None) -> Path:
    """The first ``rows`` data rows of the example, with only ``columns``, as a new CSV."""
    with open(EXAMPLE, newline="") as f:
        table = list(csv.reader(f))
    keep = [table[0].index(c) for c in (columns or table[0])]
    path.write_text("\n".join(",".join(r[i] for i in keep) for r in table[: rows + 1]) + "\n")
    return path


def test_example_log_is_estimated_to_rounding(tmp_path, capsys):
    out_csv, out_rrd = tmp_path / "est.csv", tmp_path / "est.rrd"
    assert (
        main([str(EXAMPLE), "--model", str(default_model_path()), "--out-csv", str(out_csv), "--out", str(out_rrd)])
        == 0
    )
    printed = capsys.readouterr().out
    assert f"wrote {out_csv}" in printed and f"wrote {out_rrd}" in printed and "| x |" in printed

    header, rows = read_csv(out_csv)
    stds = ["x_int_std", "x_std", "xdot_std", "x0_std", "xdot0_std", "cov_x_xdot"]
    assert header == ["t", "x_int", "x", "xdot", "x0", "xdot0", *stds]
    log = read_log(EXAMPLE)
    expected = estimate(
        log.t, log.acceleration, log.force, mass=PARAMS.mass, damping=PARAMS.damping, stiffness=PARAMS.stiffness
    )
    eps = EstimatorConfig.recommended().eps
    for k, row in enumerate(rows):
        assert float(row[0]) == log.t[k]
        if log.t[k] < eps - 1e-9:
            assert row[1:] == [""] * 11  # empty before eps
        else:
            assert [float(v) for v in row[1:]] == [expected[n][k] for n in header[1:]]  # round trip, exactly

    rec = recording.load(out_rrd)
    for panel in ERRORS:
        t, e = rec[f"panels/{panel}/error"]
        assert t[0] >= eps - 1e-9 and t.size == np.isfinite(expected.x).sum()
        assert np.abs(e).max() <= 5e-12  # the example is noise-free: rounding only (3.3e-13 measured)
    assert rec.config["plant"]["stiffness"] == PARAMS.stiffness and rec.config["truth"] == ["position", "velocity"]
    layout = recording.blueprint_layout(out_rrd)
    origins = {v["origin"] for v in layout["views"].values()}
    assert {f"panels/{p}" for p in ERRORS} <= origins
    assert not any("tracking" in o for o in origins)  # a log has no reference
    _titles_name_only_what_the_log_has(layout, log.t[-1])


def test_model_and_physical_options_agree(tmp_path):
    log = head(tmp_path / "log.csv", 200)
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    assert main([str(log), "--model", str(default_model_path()), "--out-csv", str(a)]) == 0
    assert main([str(log), *PLANT, "--out-csv", str(b)]) == 0
    assert a.read_bytes() == b.read_bytes()


def test_npz_input_equals_csv_input(tmp_path):
    log = read_log(head(tmp_path / "log.csv", 150))
    npz = tmp_path / "log.npz"
    np.savez(npz, t=log.t, acceleration=log.acceleration, force=log.force)
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    assert main([str(tmp_path / "log.csv"), *PLANT, "--out-csv", str(a)]) == 0
    assert main([str(npz), *PLANT, "--out-csv", str(b)]) == 0
    assert a.read_bytes() == b.read_bytes()


def test_irregular_log_without_truth_records_only_what_it_allows(tmp_path):
    """No truth: no error lines, no true curves, the error panels draw the predicted ±2σ alone; the
    bias set adds its column and its series."""
    m, c, k = 1.3, 0.8, 5.0
    t = np.concatenate([[0.0], np.cumsum(1e-3 * (1 + np.random.default_rng(3).uniform(-0.2, 0.2, 119)))])
    acc = 0.2 * np.cos(3 * t)
    acc[40] = np.nan
    log = tmp_path / "log.csv"
    log.write_text(
        "force,t,acceleration,note\n"
        + "".join(f"1.5,{a!r},{b!r},x\n" for a, b in zip(t.tolist(), acc.tolist(), strict=True))
    )
    log.write_text(log.read_text().replace("nan", ""))
    out_csv, out_rrd = tmp_path / "o.csv", tmp_path / "o.rrd"
    args = [str(log), "--mass", str(m), "--damping", str(c), "--stiffness", str(k), "--equations", "integral-bias"]
    assert main([*args, "--t-max", "0.3", "--out-csv", str(out_csv), "--out", str(out_rrd)]) == 0
    header, rows = read_csv(out_csv)
    assert header[6] == "bias" and header[-2:] == ["bias_std", "cov_x_xdot"]
    assert [float(r[0]) for r in rows] == t.tolist()
    rec = recording.load(out_rrd)
    assert not any(p.endswith(("/true", "/error")) for p in rec.series)
    assert "estimator/bias_estimate" in rec.series and "panels/04_position/estimate" in rec.series
    assert rec["panels/10_acceleration/measured"][0].size == t.size - 1  # the dropped sample is not drawn
    layout = recording.blueprint_layout(out_rrd)
    errors = {
        v["origin"]: v["name"] for v in layout["views"].values() if v["origin"] in {f"panels/{p}" for p in ERRORS}
    }
    assert len(errors) == 3 and all(
        name.endswith("(m·s): ±2σ grey") or name.endswith("): ±2σ grey") for name in errors.values()
    )
    _titles_name_only_what_the_log_has(layout, t[-1])
    assert not any("true" in (v["name"] or "") for v in layout["views"].values())  # no truth in this log


def test_the_recording_draws_the_csvs_standard_deviations_as_bands(tmp_path):
    """Panels II, V, VIII draw ±2σ around zero and XI, XII around the estimate: the CSV's std columns
    times two, exactly, where an estimate exists."""
    out_csv, out_rrd = tmp_path / "est.csv", tmp_path / "est.rrd"
    args = [str(EXAMPLE), "--model", str(default_model_path()), "--noise-std", "0.02"]
    assert main([*args, "--out-csv", str(out_csv), "--out", str(out_rrd)]) == 0
    header, rows = read_csv(out_csv)
    col = {name: np.array([float(r[i]) if r[i] else np.nan for r in rows]) for i, name in enumerate(header)}
    rec = recording.load(out_rrd)
    has = np.isfinite(col["x_std"])
    for panel, std, centre in (
        ("02_integral_estimation_error", "x_int_std", None),
        ("05_position_estimation_error", "x_std", None),
        ("08_velocity_estimation_error", "xdot_std", None),
        ("11_initial_position_estimate", "x0_std", "x0"),
        ("12_initial_velocity_estimate", "xdot0_std", "xdot0"),
    ):
        mid = 0.0 if centre is None else col[centre][has]
        for sign, line in ((1.0, "plus_2sigma"), (-1.0, "minus_2sigma")):
            t, values = rec[f"panels/{panel}/{line}"]
            np.testing.assert_allclose(t, col["t"][has], rtol=0, atol=1e-9)  # the recording keeps time in ns
            np.testing.assert_allclose(values, mid + sign * 2.0 * col[std][has], rtol=1e-15, atol=1e-300)
    titles = [v["name"] for v in recording.blueprint_layout(out_rrd)["views"].values()]
    assert sum("±2σ grey" in name for name in titles) == 5


def _titles_name_only_what_the_log_has(layout: dict, end: float) -> None:
    """No reference, no true acceleration, no legend; the time axis past the log's end, the cursor at the end."""
    series = [v for v in layout["views"].values() if v["kind"] == "TimeSeries"]
    assert series and not any("reference" in v["name"] for v in series)
    assert not any("true" in v["name"] for v in series if v["origin"].lstrip("/") == "panels/10_acceleration")
    assert all(v["legend_visible"] is False for v in series)
    assert all(v["x_range"][0] < 0 and v["x_range"][1] > 1.02 * end for v in series)  # the last tick's label fits
    assert layout["time_panel"] == {"timeline": "time", "play_state": 3}
    assert cut_titles(layout) == []


HEADER = "t,acceleration,force\n"
BAD_LOGS = {
    "missing column": ("t,acceleration\n0,1\n0.001,1\n", "line 1: missing column 'force'"),
    "non-numeric": (HEADER + "0,1,1\n0.001,1,1\n0.002,abc,1\n", "line 4 (row 2), column 'acceleration': not a number"),
    "empty force": (HEADER + "0,1,1\n0.001,1,\n", "line 3 (row 1), column 'force': empty"),
    "time repeats": (HEADER + "0,1,1\n0.001,1,1\n0.001,1,1\n", "line 4 (row 2), column 't': time must increase"),
    "time goes back": (HEADER + "0,1,1\n0.002,1,1\n0.001,1,1\n", "(row 2), column 't': time must increase"),
    "nan force": (HEADER + "0,1,1\n0.001,1,nan\n", "line 3 (row 1), column 'force': the force must be finite"),
    "infinite force": (HEADER + "0,1,1\n# note\n0.001,1,-inf\n", "line 4 (row 1), column 'force': the force must"),
    "nan time": (HEADER + "0,1,1\nnan,1,1\n", "line 3 (row 1), column 't': time must be finite"),
    "short row": (HEADER + "0,1,1\n0.001,1\n", "line 3 (row 1): 2 cells, the header has 3"),
    "empty file": ("", "is empty"),
    "header only": (HEADER, "no data rows"),
    "single row": (HEADER + "0,1,1\n", "only one data row"),
    "semicolons": ("t;acceleration;force\n0;1;1\n", "separated by commas"),
    "binary": ("\0\1\2garbage", "neither a CSV"),
    "broken zip": ("PK\3\4garbage", "neither a CSV file nor a readable NPZ"),
    "shorter than eps": (HEADER + "0,1,1\n0.001,1,1\n", "shorter than eps"),
}


@pytest.mark.parametrize("case", sorted(BAD_LOGS))
def test_bad_log_gets_one_line_and_leaves_the_old_output(tmp_path, capsys, case):
    text, message = BAD_LOGS[case]
    log = tmp_path / "log.csv"
    log.write_text(text)
    out = tmp_path / "est.csv"
    out.write_text("old\n")
    assert main([str(log), *PLANT, "--out-csv", str(out), "--out", str(tmp_path / "est.rrd")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("accfb-estimate: error: ") and message in err, err
    assert out.read_text() == "old\n" and sorted(p.name for p in tmp_path.iterdir()) == ["est.csv", "log.csv"]


def test_npz_with_bad_arrays_names_them(tmp_path, capsys):
    npz = tmp_path / "log.npz"
    np.savez(npz, t=np.arange(3.0), acceleration=np.zeros(3))
    assert main([str(npz), *PLANT, "--out-csv", str(tmp_path / "o.csv")]) == 2
    assert "missing array 'force'" in capsys.readouterr().err
    np.savez(npz, t=np.arange(3.0), acceleration=np.zeros(3), force=np.array([0.0, np.inf, 0.0]))
    assert main([str(npz), *PLANT, "--out-csv", str(tmp_path / "o.csv")]) == 2
    assert "array 'force', row 1: the force must be finite" in capsys.readouterr().err


@pytest.mark.parametrize(
    "args, message",
    [
        (["--out-csv", "o.csv"], "no plant"),
        (["--mass", "1", "--out-csv", "o.csv"], "missing --damping, --stiffness"),
        ([*PLANT, "--model", "m.xml", "--out-csv", "o.csv"], "alternatives"),
        (PLANT, "nothing to write"),
        ([*PLANT, "--out-csv", "o.rrd"], "--out-csv must name a .csv file"),
        ([*PLANT, "--out", "o.csv"], "--out must name a .rrd file"),
        ([*PLANT, "--out-csv", "LOG.csv"], "is the input file"),
        (["--mass", "0", "--damping", "1", "--stiffness", "1", "--out-csv", "o.csv"], "mass must be"),
        (["--mass", "1", "--damping", "1", "--stiffness", "0", "--out-csv", "o.csv"], "unobservable"),
        (["--mass", "1", "--damping", "-1", "--stiffness", "4", "--out-csv", "o.csv"], "--damping must be >= 0"),
        (["--mass", "1", "--damping", "2", "--stiffness", "-4", "--out-csv", "o.csv"], "--stiffness must be > 0"),
        ([*PLANT, "--eps", "0", "--out-csv", "o.csv"], "eps must be"),
        ([*PLANT, "--windows", "0", "--out-csv", "o.csv"], "windows must be"),
        (["--model", "missing.xml", "--out-csv", "o.csv"], "missing.xml"),
        ([*PLANT, "--out-csv", "o.csv"], "cannot read"),  # the log itself is missing: see below
    ],
)
def test_bad_options_get_one_line(tmp_path, capsys, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    log = head(tmp_path / "LOG.csv", 100) if message != "cannot read" else tmp_path / "absent.csv"
    code, _, err = call(main, [str(log), *args], capsys)  # refused by main, or by the option's type (--windows)
    assert code == 2 and len(err) == 1 and message in err[0], err
    assert not (tmp_path / "o.csv").exists() and not (tmp_path / "o.rrd").exists()


def test_a_failed_recording_write_leaves_no_output(tmp_path, capsys, monkeypatch):
    """The write fails inside save_atomically (disk full while logging): neither file appears."""
    import accfb_mujoco.recording.estimate as writer

    def full(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(writer, "log_scalars", full)
    log = head(tmp_path / "log.csv", 100)
    out_csv = tmp_path / "est.csv"
    out_csv.write_text("old\n")
    assert main([str(log), *PLANT, "--out-csv", str(out_csv), "--out", str(tmp_path / "est.rrd")]) == 1  # as accfb-sim
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.count("No space left on device") == 1 and err.count("cannot write") == 1, err
    assert out_csv.read_text() == "old\n" and sorted(p.name for p in tmp_path.iterdir()) == ["est.csv", "log.csv"]


def test_help_explains_every_option_with_units():
    out = subprocess.run(
        [sys.executable, "-m", "accfb_mujoco.cli.estimate", "--help"], capture_output=True, text=True, check=True
    ).stdout
    for option in (
        "--mass",
        "--damping",
        "--stiffness",
        "--model",
        "--out-csv",
        "--out",
        "--equations",
        "--eps",
        "--t-max",
        "--windows",
        "--quadrature",
    ):
        assert option in out
    for unit in ("kg", "N*s/m", "N/m", "m/s^2", "in s"):
        assert unit in out
    assert f"(default: {EstimatorConfig.recommended().equations.name})" in out
    pyproject = (Path(__file__).resolve().parents[1] / "pyproject.toml").read_text()
    assert 'accfb-estimate = "accfb_mujoco.cli.entry:estimate"' in pyproject


def test_header_units_and_case_are_read_and_a_wrong_unit_refused(tmp_path, capsys):
    log = read_log(head(tmp_path / "plain.csv", 80))
    text = (tmp_path / "plain.csv").read_text().splitlines()
    (tmp_path / "units.csv").write_text(
        "\n".join(["T (s),Acceleration [m/s^2],force (N),position (m),velocity (m/s)", *text[1:]]) + "\n"
    )
    with_units = read_log(tmp_path / "units.csv")
    assert np.array_equal(with_units.t, log.t) and np.array_equal(with_units.velocity, log.velocity)
    (tmp_path / "ms.csv").write_text("\n".join(["t (ms),acceleration,force", *[r[:3] for r in text[1:]]]) + "\n")
    assert main([str(tmp_path / "ms.csv"), *PLANT, "--out-csv", str(tmp_path / "o.csv")]) == 2
    assert "line 1: column 't (ms)' must be in s, not ms" in capsys.readouterr().err


def test_a_pipe_is_read_once(tmp_path):
    """A shell's process substitution, <(...), is a pipe: the log must be read in one pass."""
    import os

    text = head(tmp_path / "log.csv", 100).read_bytes()
    r, w = os.pipe()
    os.write(w, text)
    os.close(w)
    try:
        assert main([f"/dev/fd/{r}", *PLANT, "--out-csv", str(tmp_path / "pipe.csv")]) == 0
    finally:
        os.close(r)
    assert main([str(tmp_path / "log.csv"), *PLANT, "--out-csv", str(tmp_path / "file.csv")]) == 0
    assert (tmp_path / "pipe.csv").read_bytes() == (tmp_path / "file.csv").read_bytes()


def test_a_file_name_too_long_gets_one_line(tmp_path, capsys):
    log = head(tmp_path / "log.csv", 100)
    assert main([str(log), *PLANT, "--out-csv", str(tmp_path / ("x" * 300 + ".csv"))]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "File name too long" in err
    fits = tmp_path / ("y" * 250 + ".csv")  # the longest a name may be: its temporary file must fit too
    assert main([str(log), *PLANT, "--out-csv", str(fits)]) == 0 and fits.exists()


def test_a_failed_csv_write_keeps_the_old_file_and_creates_no_folder(tmp_path, capsys, monkeypatch):
    """The disk fills while the CSV is synced: the old file stays, no .part, no new folder."""
    import os

    import accfb_mujoco.numerics.logdata as logdata

    def full(fd):
        raise OSError(28, "No space left on device")

    log = head(tmp_path / "log.csv", 100)
    monkeypatch.setattr(logdata.os, "fsync", full)
    out = tmp_path / "est.csv"
    out.write_text("old\n")
    assert main([str(log), *PLANT, "--out-csv", str(out)]) == 1
    err = capsys.readouterr().err
    assert err == f"accfb-estimate: error: cannot write {out}: No space left on device; nothing was replaced\n"
    assert main([str(log), *PLANT, "--out-csv", str(tmp_path / "new" / "deeper" / "est.csv")]) == 1
    assert out.read_text() == "old\n" and sorted(os.listdir(tmp_path)) == ["est.csv", "log.csv"]


def test_a_nearly_unobservable_plant_is_warned_of_as_in_accfb_sim(tmp_path, capsys):
    """The same check (simulation.plant.conditioning) and the same line as accfb-sim's."""
    log, out = head(tmp_path / "log.csv", 1100), str(tmp_path / "o.csv")
    assert main([str(log), "--mass", "100", "--damping", "0", "--stiffness", "0.01", "--out-csv", out]) == 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("accfb-estimate: warning: the plant (m = 100 kg, c = 0 N*s/m")
    assert "nearly unobservable from acceleration" in err
    assert main([str(log), *PLANT, "--out-csv", str(tmp_path / "p.csv")]) == 0
    assert capsys.readouterr().err == ""  # the shipped plant: no warning


def test_noise_std_option_sets_the_sigma_of_the_std_columns(tmp_path, capsys):
    out_csv, given_csv = tmp_path / "est.csv", tmp_path / "given.csv"
    base = [str(EXAMPLE), "--model", str(default_model_path())]
    assert main([*base, "--out-csv", str(out_csv)]) == 0
    assert "estimated from the log" in capsys.readouterr().out
    assert main([*base, "--out-csv", str(given_csv), "--noise-std", "0.02"]) == 0
    assert "given accelerometer noise sigma = 0.02 m/s^2" in capsys.readouterr().out
    header, rows = read_csv(given_csv)
    log = read_log(EXAMPLE)
    expected = estimate(
        log.t,
        log.acceleration,
        log.force,
        mass=PARAMS.mass,
        damping=PARAMS.damping,
        stiffness=PARAMS.stiffness,
        noise_std=0.02,
    )
    i = header.index("x_std")
    got = np.array([float(r[i]) if r[i] else np.nan for r in rows])
    np.testing.assert_array_equal(got, expected.x_std)
    code, _, err = call(main, [*base, "--out-csv", str(given_csv), "--noise-std", "-1"], capsys)
    assert code == 2 and len(err) == 1 and "--noise-std" in err[0]
