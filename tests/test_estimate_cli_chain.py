"""``accfb-estimate --model chain2 LOG``: a chain's log, one acceleration column per accelerometer."""

import csv
from pathlib import Path

import numpy as np
import pytest
from test_estimate_system import run_of
from viewer_layout import cut_titles

from accfb_mujoco import estimate, recording
from accfb_mujoco.cli.estimate import main
from accfb_mujoco.model_files import model_file
from accfb_mujoco.numerics.general_estimator import recommended_config
from accfb_mujoco.numerics.logdata import format_csv
from accfb_mujoco.simulation.plant import load_plant

PLANT = load_plant(model_file("chain2"))
JOINTS, SENSORS = PLANT.params.joint_names, PLANT.params.sensor_names  # ("slide1", "slide2"), ("accel2",)


def chain_log(path, duration=1.6, truth=True, drop=(), bias=0.0, columns=None):
    """An exact noise-free log of chain2 (SciPy's ZOH, independent of the package), written as CSV."""
    t, u, acc, x, _ = run_of(PLANT.system, PLANT.params, duration, bias=bias)
    acc = acc.copy()
    acc[list(drop)] = np.nan
    cols = {"t": t, "force": u} | {f"acceleration:{s}": acc[:, r] for r, s in enumerate(SENSORS)}
    if truth:
        c = len(JOINTS)
        cols |= {f"position:{j}": x[:, k] for k, j in enumerate(JOINTS)}
        cols |= {f"velocity:{j}": x[:, c + k] for k, j in enumerate(JOINTS)}
    if columns is not None:
        cols = columns(cols)
    path.write_text(format_csv(cols))
    return path, t, u, acc, x


def read_csv(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], rows[1:]


def test_a_chain_log_is_estimated_per_cart(tmp_path, capsys):
    log, t, u, acc, x = chain_log(tmp_path / "chain.csv", drop=(5, 400))
    out_csv, out_rrd = tmp_path / "est.csv", tmp_path / "est.rrd"
    assert main([str(log), "--model", "chain2", "--out-csv", str(out_csv), "--out", str(out_rrd)]) == 0
    printed = capsys.readouterr().out
    assert "2 dropped samples" in printed and "eps = 1.05 s" in printed and "| x slide1 |" in printed
    header, rows = read_csv(out_csv)
    fields = ("x_int", "x", "xdot", "x0", "xdot0")
    stds = tuple(f"{f}_std" for f in fields) + ("cov_x_xdot",)
    assert header == ["t", *(f"{f}:{j}" for f in fields + stds for j in JOINTS)]
    assert "sigma = " in printed and "(accel2), estimated from the log" in printed
    expected = estimate(t, acc, u, system=PLANT.system, config=recommended_config(PLANT.system, 1e-3))
    cols = expected.columns()
    for k, row in enumerate(rows):
        assert float(row[0]) == t[k]
        got = [float(v) if v else np.nan for v in row[1:]]
        assert np.array_equal(got, [cols[name][k] for name in header[1:]], equal_nan=True)  # round trip, exactly
    c = len(JOINTS)
    v = expected.valid
    assert np.abs(expected.x[v] - x[v, :c]).max() < 3e-11  # noise-free, exact (7e-14 measured)

    rec = recording.load(out_rrd)
    for k, j in enumerate(JOINTS):
        t_e, e = rec[f"state/{j}/position_error/error"]
        assert t_e.size == v.sum() and np.abs(e).max() < 3e-11
        t_x, est = rec[f"state/{j}/position/estimate"]
        assert (est == expected.x[v, k]).all()
        assert f"state/{j}/velocity/true" in rec.series
    t_a, a = rec[f"measurement/{SENSORS[0]}/measured"]
    assert t_a.size == t.size - 2  # the dropped samples are not drawn
    assert rec.config["plant"]["joints"] == list(JOINTS) and rec.config["estimator"]["eps"] == 1.05
    layout = recording.blueprint_layout(out_rrd)
    assert not cut_titles(layout)


def test_a_chain_log_without_truth_and_with_a_bias(tmp_path, capsys):
    log, t, u, acc, _ = chain_log(tmp_path / "chain.csv", duration=2.5, truth=False, bias=0.2)
    out_csv = tmp_path / "est.csv"
    assert main([str(log), "--model", "chain2", "--equations", "integral-bias", "--out-csv", str(out_csv)]) == 0
    assert "|" not in capsys.readouterr().out  # no truth, no error table
    header, rows = read_csv(out_csv)
    k = header.index("bias:accel2")
    assert header[k - 1] == "xdot0:slide2" and header[-3:] == [
        "bias_std:accel2",
        "cov_x_xdot:slide1",
        "cov_x_xdot:slide2",
    ]
    assert abs(float(rows[-1][k]) - 0.2) < 1e-9


def test_a_slider_log_keeps_its_scheme(tmp_path, capsys):
    """--model slider is the one-cart path: its columns and output are the slider's (test_estimate_cli has the rest)."""
    log, *_ = chain_log(tmp_path / "chain.csv", truth=False)
    assert main([str(log), "--model", "slider", "--out-csv", str(tmp_path / "o.csv")]) == 2
    assert "missing column 'acceleration'" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("columns", "extra", "message"),
    [
        (
            lambda c: {"t": c["t"], "force": c["force"], "acceleration": c["acceleration:accel2"]},  # a slider's
            [],
            "missing column 'acceleration:accel2' (the header has 't', 'force', 'acceleration'; required: t, "
            "acceleration:accel2, force): one acceleration column per accelerometer of the model, named "
            "acceleration:<sensor>",
        ),
        (lambda c: c, ["--eps", "0.5"], "only --equations integral-bias applies; --eps does not"),
        (lambda c: c, ["--noise-std", "0.1,0.2"], "chain2.xml has one accelerometer: give one value, got 2"),
        (lambda c: c, ["--noise-std", "-0.1"], "--noise-std must be a standard deviation >= 0 m/s^2, got -0.1"),
        (lambda c: c, ["--mass", "1"], "--model and --mass are alternatives"),
        (lambda c: {k: v[:500] for k, v in c.items()}, [], "shorter than eps = 1.05 s"),
    ],
)
def test_bad_chain_logs_get_one_line(tmp_path, capsys, columns, extra, message):
    log, *_ = chain_log(tmp_path / "chain.csv", columns=columns)
    out = tmp_path / "o.csv"
    assert main([str(log), "--model", "chain2", "--out-csv", str(out), *extra]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1, err
    assert not out.exists()


def test_units_in_a_chain_header(tmp_path, capsys):
    def rename(c):
        return {("acceleration:accel2 (m/s^2)" if k == "acceleration:accel2" else k): v for k, v in c.items()}

    log, *_ = chain_log(tmp_path / "chain.csv", columns=rename)
    assert main([str(log), "--model", "chain2", "--out-csv", str(tmp_path / "o.csv")]) == 0
    capsys.readouterr()

    def wrong(c):
        return {("position:slide1 (mm)" if k == "position:slide1" else k): v for k, v in c.items()}

    log, *_ = chain_log(tmp_path / "chain.csv", columns=wrong)
    assert main([str(log), "--model", "chain2", "--out-csv", str(tmp_path / "o.csv")]) == 2
    assert "column 'position:slide1 (mm)' must be in m, not mm" in capsys.readouterr().err


def test_help_names_the_column_scheme(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "acceleration:<sensor>" in text and "state/<joint>/" in text and "x:<joint>" in text


def test_the_shipped_chain_log_is_estimated_to_rounding(tmp_path, capsys):
    """docs/example/chain2_log.csv (MuJoCo, open loop, scripts/make_chain_log.py): exact to rounding."""
    example = Path(__file__).resolve().parents[1] / "docs" / "example" / "chain2_log.csv"
    out = tmp_path / "est.csv"
    assert main([str(example), "--model", "chain2", "--out-csv", str(out)]) == 0
    rows = [
        line.split(" | ") for line in capsys.readouterr().out.splitlines() if line.startswith("| ") and "e-" in line
    ]
    assert len(rows) == 10  # five quantities of each of the two carts
    assert max(float(r[1]) for r in rows) < 1e-11  # measured 1.2e-12 (x(0) slide2)


def test_an_npz_chain_log_equals_its_csv(tmp_path, capsys):
    log, t, u, acc, x = chain_log(tmp_path / "chain.csv", duration=1.2)
    arrays = {"t": t, "force": u, "acceleration:accel2": acc[:, 0], "position:slide2": x[:, 1]}
    np.savez(tmp_path / "chain.npz", **arrays)
    out_csv, out_npz = tmp_path / "from_csv.csv", tmp_path / "from_npz.csv"
    assert main([str(log), "--model", "chain2", "--out-csv", str(out_csv)]) == 0
    assert main([str(tmp_path / "chain.npz"), "--model", "chain2", "--out-csv", str(out_npz)]) == 0
    assert out_csv.read_bytes() == out_npz.read_bytes()
    printed = capsys.readouterr().out
    assert "| x slide2 |" in printed and "| x slide1 |" not in printed.split("wrote")[-1]  # truth of slide2 only


def test_a_nearly_unobservable_chain_is_warned_of_and_other_sets_refused(tmp_path, capsys):
    text = Path(model_file("chain2")).read_text()
    old = 'name="slide1" stiffness="4" damping="2"'
    assert old in text
    weak = tmp_path / "weak.xml"
    weak.write_text(text.replace(old, 'name="slide1" stiffness="4e-5" damping="2e-5"'))
    log, *_ = chain_log(tmp_path / "chain.csv", duration=1.2)
    code = main([str(log), "--model", str(weak), "--out-csv", str(tmp_path / "o.csv")])
    err = capsys.readouterr().err
    assert "warning" in err and "nearly unobservable" in err and err.count("\n") <= 2, err
    assert code == 2 and "shorter than eps" in err  # eps by the fallback rule is longer than the log
    assert main([str(log), "--model", "chain2", "--equations", "paper", "--out-csv", str(tmp_path / "o.csv")]) == 2
    assert "--equations does not" in capsys.readouterr().err


def test_a_chain_log_with_noise_std(tmp_path, capsys):
    """--noise-std on a chain's log: the std columns are estimate(noise_std=)'s, exactly, and the
    recording draws each cart's position and velocity error with ±2 of them."""
    log, t, u, acc, x = chain_log(tmp_path / "chain.csv")
    out_csv, out_rrd = tmp_path / "est.csv", tmp_path / "est.rrd"
    assert (
        main([str(log), "--model", "chain2", "--out-csv", str(out_csv), "--out", str(out_rrd), "--noise-std", "0.05"])
        == 0
    )
    assert "given accelerometer noise sigma = 0.05 m/s^2 (accel2)" in capsys.readouterr().out
    header, rows = read_csv(out_csv)
    cfg = recommended_config(PLANT.system, 1e-3)
    cols = estimate(t, acc, u, system=PLANT.system, config=cfg, noise_std=0.05).columns()
    assert header == list(cols)
    got = np.array([[float(v) if v else np.nan for v in row[1:]] for row in rows])
    want = np.array([cols[name] for name in header[1:]]).T
    assert np.array_equal(got, want, equal_nan=True)
    k = header.index("x_std:slide1") - 1
    assert np.isfinite(got[:, k]).sum() > 100 and (got[np.isfinite(got[:, k]), k] > 1e-5).all()
    rec = recording.load(out_rrd)
    for j in JOINTS:
        for entity, name in (("position_error", f"x_std:{j}"), ("velocity_error", f"xdot_std:{j}")):
            std = got[:, header.index(name) - 1]
            has = np.isfinite(std)
            for sign, line in ((1.0, "plus_2sigma"), (-1.0, "minus_2sigma")):
                times, values = rec[f"state/{j}/{entity}/{line}"]
                np.testing.assert_allclose(times, t[has], rtol=0, atol=1e-9)  # the recording keeps time in ns
                assert values.tolist() == (sign * 2.0 * std[has]).tolist()
        for entity, name in (("initial_position", f"x0:{j}"), ("initial_velocity", f"xdot0:{j}")):
            est, std = (got[:, header.index(f) - 1] for f in (name, name.replace(":", "_std:")))
            has = np.isfinite(std) & np.isfinite(est)
            for sign, line in ((1.0, "plus_2sigma"), (-1.0, "minus_2sigma")):
                times, values = rec[f"state/{j}/{entity}/{line}"]
                np.testing.assert_allclose(times, t[has], rtol=0, atol=1e-9)
                assert values.tolist() == (est[has] + sign * 2.0 * std[has]).tolist()
    titles = [v["name"] for v in recording.blueprint_layout(out_rrd)["views"].values()]
    assert sum(name.endswith("estimate red, ±2σ grey") for name in titles) == 2  # the initial state's two panels
    assert sum(name.endswith("error green, ±2σ grey") for name in titles) == 2 * len(JOINTS)


def test_an_accelerometer_with_too_few_read_samples_is_named_when_no_sigma_can_be_estimated(tmp_path, capsys):
    """Two accelerometers, the second read at its first sample only (a dead sensor): its sigma cannot be
    estimated from the log, so no standard deviations; the line names which accelerometer lacks samples."""
    text = Path(model_file("chain2")).read_text()
    two = '<accelerometer name="accel1" site="cart1_site"/><accelerometer name="accel2" site="imu2"/>'
    model = tmp_path / "two.xml"
    model.write_text(text.replace('<accelerometer name="accel2" site="imu2"/>', two))
    plant = load_plant(model)
    t, u, acc, _, _ = run_of(plant.system, plant.params, 1.6)
    acc = acc.copy()
    acc[1:, 1] = np.nan
    log = tmp_path / "dead.csv"
    log.write_text(format_csv({"t": t, "force": u, "acceleration:accel1": acc[:, 0], "acceleration:accel2": acc[:, 1]}))
    out = tmp_path / "est.csv"
    assert main([str(log), "--model", str(model), "--out-csv", str(out)]) == 0
    printed = capsys.readouterr().out
    assert (
        "standard deviations: none (too few samples to estimate the noise sigma of accel2; give --noise-std)" in printed
    )
    header, rows = read_csv(out)
    column = header.index("x_std:slide1")
    assert all(row[column] == "" for row in rows) and any(row[header.index("x:slide1")] for row in rows)
