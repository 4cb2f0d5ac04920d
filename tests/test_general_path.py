"""The general path end to end: accfb-mc on chains, --noise-snr / --drop-rate / --accel-bias on chains,
--equations general on the slider, the Monte Carlo library function, and bad input in one line."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from analytic import zoh as exact_zoh
from viewer_layout import cut_titles

from accfb_mujoco import recording
from accfb_mujoco.cli.compare import main as compare_main
from accfb_mujoco.cli.mc import mc_main
from accfb_mujoco.cli.sim import main as sim_main
from accfb_mujoco.numerics.chain_signals import CHAIN_SIGNALS
from accfb_mujoco.numerics.general_estimator import (
    GeneralEstimator,
    GeneralEstimatorConfig,
    choose_config,
    recommended_config,
)
from accfb_mujoco.numerics.noise import GaussianNoise, SampleDropper
from accfb_mujoco.numerics.statespace import from_mechanical
from accfb_mujoco.recording.reader import blueprint_layout
from accfb_mujoco.simulation.montecarlo import run_monte_carlo
from accfb_mujoco.simulation.plant import load_plant
from accfb_mujoco.simulation.scenario import Scenario

MODELS = Path(__file__).resolve().parents[1] / "models"
CHAIN2 = str(MODELS / "chain2.xml")
SHORT = GeneralEstimatorConfig(eps=0.5, t_max=2.0)  # a chain2 window this young is noisy, but exact noise-free


# --- the general estimator on the slider -----------------------------------------------------------


def test_equations_general_on_the_slider_is_exact_noise_free(record):
    """accfb-sim --equations general (the slider's own loop, figure and figures): exact to rounding
    (README: 7e-14 m, 1.6e-13 m/s; the issue's target 1e-11)."""
    rec = record("general", "--equations", "general")
    assert rec.config["scenario"]["equations"] == "general"
    tr = rec.trace()
    v = tr.est_valid
    assert tr.t[v][0] == pytest.approx(Scenario().eps)
    assert np.max(np.abs(tr.x[v] - tr.est_x[v])) <= 1e-12
    assert np.max(np.abs(tr.xdot[v] - tr.est_xdot[v])) <= 2e-12
    assert np.max(np.abs(tr.x_int[v] - tr.est_x_int[v])) <= 1e-12


def test_equations_general_on_the_slider_at_25_db_is_no_noisier_than_the_integral_set():
    """25 dB, seeds 1-10 (the same noise draws: the loops are the same until the estimates differ):
    RMS of x - x_hat over 0.5-2 s over all seeds, general at most the integral set's (1.69e-3 m against
    1.75e-3 m; README: seeds 1-20, 1.50e-3 against 1.56e-3, and 1000 seeds)."""
    rms = {  # the RMS only: no error bars (their covariance)
        eq: run_monte_carlo(Scenario(noise_snr_db=25.0, equations=eq, error_bars=False), 10)[0].rms["x_err"]
        for eq in ("integral", "general")
    }
    pooled = {eq: float(np.sqrt(np.mean(r**2))) for eq, r in rms.items()}
    assert pooled["general"] <= pooled["integral"]
    assert pooled["general"] > 0.5 * pooled["integral"]  # the same noise: the same order


@pytest.mark.parametrize(
    ("args", "option"),
    [
        (["--quadrature", "trapezoid"], "--quadrature"),
        (["--identify"], "--identify"),
        (["--windows", "3", "--t-max", "0.1"], "--windows"),
    ],
)
def test_equations_general_refuses_what_it_does_not_do(args, option, tmp_path, capsys):
    out = tmp_path / "x.rrd"
    assert sim_main(["--equations", "general", *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"accfb-sim: error: {option}") and not out.exists()


# --- chains: accfb-sim with noise, drops and bias --------------------------------------------------


def test_chain_sim_with_dropped_samples_stays_exact_noise_free(tmp_path, capsys):
    """5 % of chain2's samples dropped from the start, noise-free: predicted through the model (before
    eps, from a fit to the read samples, numerics/dropout.py), so the estimate stays exact: 1.9e-12 m
    (9.2e-10 m with the first window's young solution, before)."""
    out = tmp_path / "drop.rrd"
    assert (
        sim_main(["--model", CHAIN2, "--drop-rate", "0.05", "--duration", "1.2", "--seed", "4", "--out", str(out)]) == 0
    )
    text = capsys.readouterr().out
    assert "dropped samples:" in text
    rec = recording.load(out)
    assert rec.config["drop_rate"] == 0.05 and rec.config["dropped_samples"][0] > 30
    _, y = rec["measurement/accel2/measured"]
    assert np.isnan(y).sum() == rec.config["dropped_samples"][0]
    for j in ("slide1", "slide2"):
        assert np.max(np.abs(rec[f"state/{j}/position_error/error"][1])) <= 2e-11


def test_chain_sim_with_a_bias_estimates_it(tmp_path, capsys):
    """chain2, 0.2 m/s^2 on its accelerometer: estimated (the recording shows it), errors at rounding.
    eps follows the conditioning of the plant with its bias state (2.3 s at 1 kHz; at 10 ms per
    sample, to keep the test short, 2.8 s)."""
    out = tmp_path / "bias.rrd"
    assert (
        sim_main(
            ["--model", CHAIN2, "--accel-bias", "0.2", "--duration", "3", "--control-period", "0.01", "--out", str(out)]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "estimated accelerometer bias at the end: 0.2 m/s^2" in text and "eps = 2.8 s" in text
    rec = recording.load(out)
    _, b = rec["measurement/accel2/bias/estimate"]
    np.testing.assert_allclose(b, 0.2, rtol=0, atol=2e-11)
    assert np.max(np.abs(rec["state/slide1/position_error/error"][1])) <= 5e-12
    assert rec.config["estimator"]["bias"] is True


def test_noise_streams_of_several_accelerometers_are_independent():
    """Stream 0 is the slider's (default_rng(seed)); streams 1, 2, ... of the same seed differ."""
    a, b = GaussianNoise(1.0, [3, 4]), GaussianNoise(1.0, [3, 4], stream=1)
    first, second = a.draw(), b.draw()
    assert first[0] == np.random.default_rng(3).standard_normal()
    assert np.all(first != second)
    d0, d1 = SampleDropper(0.5, [3], stream=0), SampleDropper(0.5, [3], stream=1)
    assert not np.array_equal([d0.draw()[0] for _ in range(40)], [d1.draw()[0] for _ in range(40)])


def test_drops_before_the_first_estimate_are_predicted_through_the_model():
    """Open loop, two accelerometers on three carts, random held forces, 10 % drops from sample 1 on:
    predicted from a fit to the read samples (numerics/dropout.py; the few samples of the run's start
    are held, then found exactly). Measured 2.3e-10 m (the first window's young solution: 7.4e-7 m)."""
    M, Kc = np.diag([1.0, 0.7, 0.4]), np.array([[5.0, -2, 0], [-2, 3, -1], [0, -1, 1]])
    sys = from_mechanical(M, 0.1 * Kc, Kc, [1, 0, 0], [[0, 1, 0], [0, 0, 1]])
    h, runs = 2e-3, 2
    Phi, Gamma = exact_zoh(sys.A, sys.B, h)
    rng = np.random.default_rng(9)
    x = rng.normal(size=(runs, 6))
    est = GeneralEstimator(sys, h, GeneralEstimatorConfig(eps=0.4, t_max=1.6), runs)
    u_prev, worst = np.zeros(runs), 0.0
    for k in range(1000):
        y = x @ sys.C.T + u_prev[:, None] * sys.Dy
        if k > 0:
            y[rng.random((runs, 2)) < 0.1] = np.nan
        e = est.update(k * h, y, u_prev)
        if e is not None:
            worst = max(worst, float(np.max(np.abs(e.state - x))))
        u = rng.normal(size=runs)
        x, u_prev = x @ Phi.T + u[:, None] * Gamma, u
    assert est.dropped.min() > 100
    assert worst <= 2.5e-9


# --- chains: the Monte Carlo ------------------------------------------------------------------------


CHAIN_MC = pytest.mark.xdist_group("test_general_path_chain_mc")  # one worker: chain_mc made once under xdist too


@pytest.fixture(scope="module")
def chain_mc():
    """chain2, 25 dB, 5 % drops, 3 runs from seed 5 in blocks of 2 runs, kept; and seed 7 alone."""
    sc = Scenario.for_chain(
        duration=1.0, noise_snr_db=25.0, drop_rate=0.05, seed=5, eps=SHORT.eps, t_max=SHORT.t_max, windows=SHORT.windows
    )
    result, traces = run_monte_carlo(sc, 3, CHAIN2, keep_runs=True, block_runs=2)
    alone = run_monte_carlo(replace(sc, seed=7), 1, CHAIN2, keep_runs=True)
    return result, traces, alone


@CHAIN_MC
def test_chain_mc_run_k_is_the_single_run_with_seed_s_plus_k(chain_mc):
    """Run 2 of seeds 5-7 (in the second block) against the Monte Carlo of seed 7 alone: the same run,
    and the same per-run figures. So a sweep may split its seeds into blocks of its own."""
    result, traces, (alone, kept) = chain_mc
    assert result.config["blocks_of_runs"] == 2 and [tr.config["seeds"] for tr in traces] == [[5], [6], [7]]
    np.testing.assert_array_equal(traces[2].x, kept[0].x)  # bit for bit: a block of one run either way
    np.testing.assert_array_equal(traces[2].est_x, kept[0].est_x)
    np.testing.assert_array_equal(np.isnan(traces[2].y_meas), np.isnan(kept[0].y_meas))
    for name in ("slide1/x_err", "slide2/tracking_err", "slide2/x0_hat"):
        np.testing.assert_array_equal(result.rms[name][2], alone.rms[name][0])
    assert result.final["tracking_end_m"][2] == alone.final["tracking_end_m"][0]


@CHAIN_MC
def test_chain_mc_statistics_are_those_of_the_kept_runs(chain_mc):
    result, traces, _ = chain_mc
    t, v = traces[0].t, traces[0].est_valid
    err = np.stack([tr.x[0, :, 1] - tr.est_x[0, :, 1] for tr in traces])  # slide2 position error
    np.testing.assert_allclose(result.bands["slide2/x_err"][0, v], err[:, v].mean(axis=0), rtol=0, atol=1e-15)
    lo, hi = result.config["rms_window_s"]
    assert (lo, hi) == (0.5, 1.0)
    w = v & (t >= lo - 1e-12) & (t <= hi + 1e-12)
    np.testing.assert_allclose(result.rms["slide2/x_err"], np.sqrt(np.mean(err[:, w] ** 2, axis=1)), rtol=1e-12)
    x0 = np.stack([tr.est_xdot0[0, :, 0] for tr in traces])  # slide1's initial velocity
    truth = traces[0].xdot[0, 0, 0]
    np.testing.assert_allclose(
        result.rms["slide1/xdot0_hat"], np.sqrt(np.mean((x0[:, w] - truth) ** 2, axis=1)), rtol=1e-12
    )
    end = np.array([tr.x[0, -1, 1] - tr.x_ref[-1, 1] for tr in traces])
    np.testing.assert_allclose(result.final["tracking_end_m"], end, rtol=0, atol=0)
    assert result.final["stable"].all()
    assert result.config["dropped_samples"] == sum(int(np.isnan(tr.y_meas).sum()) for tr in traces) > 0


def test_accfb_mc_on_a_chain_records_bands_per_cart(tmp_path, capsys):
    out = tmp_path / "chain_mc.rrd"
    assert (
        mc_main(
            [
                "--model",
                CHAIN2,
                "--runs",
                "2",
                "--duration",
                "1.2",
                "--drop-rate",
                "0.1",
                "--keep-runs",
                "--seed",
                "3",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "RMS over 0.6–1.2 s, general, 25 dB, drop rate 0.1" in text and "stable runs: 2 of 2" in text
    rec = recording.load(out)
    for j in ("slide1", "slide2"):
        for s in CHAIN_SIGNALS:
            for row in ("mean", "p5", "p50", "p95"):
                assert f"mc/{j}/{s}/{row}" in rec.series
            runs, _ = rec[f"rms/{j}/{s}"]
            np.testing.assert_array_equal(runs, [0, 1])
            assert rec.timelines[f"rms/{j}/{s}"] == "run"
        assert f"runs/0001/{j}/x_err" in rec.series
        _, truth = rec[f"mc/{j}/x0_hat/true"]
        assert np.all(truth == truth[0])
    assert "per_run/tracking_end" in rec.series and "per_run/stable" in rec.series
    assert rec.config["seeds"] == [3, 4] and rec.config["drop_rate"] == 0.1 and rec.config["dropped_samples"] > 100
    grids = {c["name"]: c for c in blueprint_layout(out)["containers"].values()}
    for name in ("Bands over time: a column per cart", "Per-run RMS"):  # a column per cart, a row per signal
        assert grids[name]["grid_columns"] == 2 and len(grids[name]["contents"]) == 2 * len(CHAIN_SIGNALS)
    assert cut_titles(blueprint_layout(out)) == []


# --- bad input on the general path ----------------------------------------------------------------


@pytest.mark.parametrize(
    ("main", "args", "says"),
    [
        (sim_main, ["--duration", "0.5"], "--duration must exceed eps = 1.05 s"),
        (sim_main, ["--duration", "1.2345"], "--duration: duration 1.2345 s is not a whole number of control periods"),
        (sim_main, ["--noise-snr", "400"], "--noise-snr: the SNR must be"),
        (sim_main, ["--drop-rate", "1"], "--drop-rate: the drop rate must be a probability in [0, 1)"),
        (sim_main, ["--accel-bias", "1e11"], "--accel-bias: the accelerometer bias must be finite and at most"),
        (sim_main, ["--control-period", "0.5"], "--control-period 0.5 s is too long for the plant"),
        (sim_main, ["--memory-budget", "0.0001"], "would need about"),
        (mc_main, ["--runs", "2", "--eps", "0.2"], "the general path does not honour --eps"),
        (mc_main, ["--runs", "2", "--equations", "paper"], "does not honour --equations"),
        (mc_main, ["--runs", "2", "--memory-budget", "0.0001"], "would need about"),
        (compare_main, [], "accfb-compare's estimators"),
    ],
)
def test_the_general_path_refuses_bad_input_in_one_line(main, args, says, tmp_path, capsys):
    """The same one-line refusals as the slider's, from the library's checks of the Scenario."""
    out = tmp_path / "bad.rrd"
    assert main(["--model", CHAIN2, *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and says in err and "Traceback" not in err
    assert not out.exists()


def _edited(tmp_path, old: str, new: str) -> str:
    text = Path(CHAIN2).read_text()
    assert old in text
    path = tmp_path / "edited.xml"
    path.write_text(text.replace(old, new))
    return str(path)


def test_an_unobservable_chain_is_refused_naming_the_direction(tmp_path, capsys):
    model = _edited(tmp_path, 'stiffness="4" damping="2"/>', 'stiffness="0" damping="2"/>')
    for main in (sim_main, mc_main):
        assert main(["--model", model, "--out", str(tmp_path / "x.rrd")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "no measurement sees [1 slide1 position +1 slide2 position]" in err


def test_a_model_that_is_not_a_linear_horizontal_chain_is_refused(tmp_path, capsys):
    for old, new, says in [
        (
            '<joint name="slide2"/>',
            '<joint name="slide2" type="hinge" axis="0 0 1"/>',
            "every joint must be a cart's slide joint",
        ),
        ('axis="1 0 0"', 'axis="0 0 1"', "the rail must be horizontal"),
    ]:
        assert sim_main(["--model", _edited(tmp_path, old, new), "--out", str(tmp_path / "x.rrd")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and says in err


def test_a_nearly_unobservable_chain_runs_with_a_warning(tmp_path, capsys):
    """A wall spring and damper 1e-5 of chain2's: no age meets the noise-gain rule, so eps falls back to
    where the gain is within 1.5 times its best (2.05 s), with one warning line; noise-free it still runs
    (at 10 ms per sample, to keep the test short)."""
    model = _edited(tmp_path, 'stiffness="4" damping="2"/>', 'stiffness="1e-5" damping="1e-5"/>')
    sys = load_plant(model).system
    with pytest.raises(ValueError, match="too nearly unobservable"):
        recommended_config(sys, 1e-2)
    cfg, warning = choose_config(sys, 1e-2)
    assert cfg.eps == pytest.approx(2.05) and "nearly unobservable" in warning
    out = tmp_path / "weak.rrd"
    assert sim_main(["--model", model, "--duration", "2.2", "--control-period", "0.01", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "accfb-sim: warning:" in err and "eps = 2.05 s" in err


def test_the_command_dispatches_on_the_loaded_plant(tmp_path, capsys):
    """accfb-sim loads the model once; one cart with two accelerometers is not the slider loop's
    one reading, so it takes the general path, as a chain does (no probe of the file beforehand)."""
    text = (MODELS / "slider.xml").read_text()
    old = '<accelerometer name="accel" site="imu"/>'
    assert old in text
    path = tmp_path / "two_accelerometers.xml"
    path.write_text(text.replace(old, old + '<accelerometer name="accel_b" site="imu"/>'))
    out = tmp_path / "x.rrd"
    assert sim_main(["--model", str(path), "--duration", "3", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert out.is_file() and "chosen by conditioning" in text and "max position error" in text
