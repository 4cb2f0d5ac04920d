"""The loop's own error bars: the slider's estimator carries its standard deviations into the trace,
the recording draws them, and they are honest over a seeded batch of closed loops."""

from __future__ import annotations

from dataclasses import fields

import numpy as np
import pytest

from accfb_mujoco import recording
from accfb_mujoco.numerics.estimator import AlgebraicEstimator
from accfb_mujoco.simulation.loop import Scenario, simulate_trace
from accfb_mujoco.simulation.plant import load_plant
from accfb_mujoco.simulation.trace import ERROR_BARS, IDENTIFICATION_STD

NOISY = dict(duration=0.6, noise_snr_db=25.0, seed=3)


@pytest.fixture(scope="module")
def plant():
    return load_plant()


@pytest.fixture(scope="module")
def noisy(plant):
    return simulate_trace(plant, Scenario(**NOISY, equations="paper"))


def test_the_trace_carries_the_estimators_own_standard_deviations(plant, noisy):
    """Fed the trace's samples and forces offline, the same estimator gives the same std, bit for bit."""
    tr, p = noisy, plant.params
    sigma = tr.config["noise_sigma"]
    assert sigma > 0 and tr.config["error_bars"].startswith("predicted standard deviations")
    sc = Scenario(**NOISY, equations="paper")
    est = AlgebraicEstimator.normalised(p.a, p.b, sc.estimator_config(), noise_std=sigma)
    got = {name: np.full(tr.t.size, np.nan) for name in ERROR_BARS}
    u_held = 0.0
    for k, t in enumerate(tr.t.tolist()):
        if est.update_values(t, float(tr.y_meas[0, k, 0]), u_held / p.mass) is not None:
            for name, value in zip(ERROR_BARS, est.std_values(), strict=True):
                got[name][k] = value
        u_held = float(tr.u[0, k])
    for name in ERROR_BARS:
        recorded = getattr(tr, name)
        assert recorded.shape == tr.est_x.shape, name
        np.testing.assert_array_equal(recorded[0, :, 0], got[name], err_msg=name)
    v = tr.est_valid
    assert np.all(np.isfinite(tr.est_x_std[0, v, 0])) and np.all(np.isnan(tr.est_x_std[0, ~v, 0]))
    assert np.all(np.isnan(tr.est_bias_std))  # the paper's set estimates no bias


def test_noise_free_or_switched_off_carries_none_and_changes_nothing_else(plant, noisy):
    quiet = simulate_trace(plant, Scenario(duration=0.6))
    off = simulate_trace(plant, Scenario(**NOISY, equations="paper", error_bars=False))
    for tr, why in ((quiet, "noise-free"), (off, "switched off")):
        assert all(getattr(tr, name) is None for name in ERROR_BARS)
        assert why in tr.config["error_bars"]
    for f in fields(off):  # every other array bit for bit the same with the error bars on
        a = getattr(off, f.name)
        if isinstance(a, np.ndarray):
            np.testing.assert_array_equal(getattr(noisy, f.name), a, err_msg=f.name)


@pytest.mark.parametrize("drop_rate", [0.0, 0.02])
def test_a_batch_records_each_runs_own_standard_deviations(plant, drop_rate):
    """The same as the run alone: bit for bit on the tabled path; with dropped samples each run's
    covariance is carried on its own, in a batch's vector arithmetic, equal to rounding."""
    sc = Scenario(**NOISY, equations="integral-bias", accel_bias=0.1, drop_rate=drop_rate)
    batch = simulate_trace(load_plant(n_runs=3), sc, [5, 6, 7])
    alone = simulate_trace(plant, sc, [6])
    for name in ERROR_BARS:
        a, b = getattr(batch, name)[1], getattr(alone, name)[0]
        if drop_rate == 0:
            np.testing.assert_array_equal(a, b, err_msg=name)
        else:
            np.testing.assert_allclose(a, b, rtol=1e-11, atol=0, err_msg=name)
    v = batch.est_valid
    assert np.all(np.isfinite(batch.est_bias_std[:, v])) and np.all(batch.est_bias_std[:, v] > 0)
    view = batch.view(2)
    np.testing.assert_array_equal(view.est_xdot_std, batch.est_xdot_std[2, :, 0])


def test_the_recorded_band_is_twice_the_standard_deviation(noisy, tmp_path):
    view = noisy.view()
    back = recording.load(recording.write(view, tmp_path / "run.rrd")).series
    v = view.est_valid
    for panel, field in (
        ("02_integral_estimation_error", "est_x_int_std"),
        ("05_position_estimation_error", "est_x_std"),
        ("08_velocity_estimation_error", "est_xdot_std"),
    ):
        t, hi = back[f"panels/{panel}/plus_2sigma"]
        _, lo = back[f"panels/{panel}/minus_2sigma"]
        np.testing.assert_allclose(t, view.t[v], rtol=0, atol=1e-9)  # the recording's times are whole ns
        np.testing.assert_array_equal(hi, 2.0 * getattr(view, field)[v])
        np.testing.assert_array_equal(lo, -2.0 * getattr(view, field)[v])
    t, hi = back["panels/11_initial_position_estimate/plus_2sigma"]
    np.testing.assert_array_equal(hi, view.est_x0[v] + 2.0 * view.est_x0_std[v])


def test_identification_records_its_standard_errors_and_the_state_variance(tmp_path):
    sc = Scenario(duration=1.0, noise_snr_db=25.0, seed=1, identify=True, probe_rms=0.5)
    tr = simulate_trace(load_plant(), sc)
    assert all(getattr(tr, name) is not None for name in ERROR_BARS)  # the self-tuning estimator's own
    v = tr.est_valid[0]
    assert np.all(tr.est_x_std[0, v, 0] > 0) and np.all(np.isnan(tr.est_x_std[0, ~v, 0]))
    assert "self-tuning" in tr.config["error_bars"]
    for name in IDENTIFICATION_STD[:3]:
        se = getattr(tr, name)[0]
        ok = np.isfinite(getattr(tr, name.removesuffix("_std"))[0])
        assert ok.any() and np.all(np.isfinite(se[ok])) and np.all(se[ok] > 0), name
        assert np.all(np.isnan(se[~ok])), name
        assert se[-1] < se[ok][0], name  # more samples, a smaller standard error
    assert np.all(np.isnan(tr.id_bias_std))  # no bias variant
    back = recording.load(recording.write(tr.view(), tmp_path / "id.rrd")).series
    t, hi = back["identification/mass/plus_2sigma"]
    k = np.rint(t / (tr.t[1] - tr.t[0])).astype(int)  # the recording's times are whole ns
    np.testing.assert_array_equal(hi, tr.id_mass[0, k] + 2.0 * tr.id_mass_std[0, k])


# ---- accfb-mc: the mean predicted sigma and the coverage of ±2 sigma, streamed ------------------


def _stats(block: int, runs: int = 12, block_runs: int | None = None):
    """The error bars' statistics of a small seeded batch at 25 dB, the loop's blocks of ``block``
    instants (and, with ``block_runs``, the runs in batches of that many)."""
    from accfb_mujoco.numerics.statistics import StreamingStats
    from accfb_mujoco.simulation import loop

    sc = Scenario(duration=0.4, noise_snr_db=25.0, seed=11)
    single = load_plant()
    sigma, n = loop.noise_sigma(single, sc), loop.samples(single, sc)
    p = single.params
    stats = StreamingStats(runs, n, p.x0, p.xdot0)
    size = runs if block_runs is None else block_runs
    for first in range(0, runs, size):
        stats.start_block(first, size)
        seeds = sc.seed + first + np.arange(size)
        loop.run_batch(load_plant(n_runs=size), sc, seeds, sigma, stats, block=block)
    return stats.result({}), sc, sigma


def test_the_error_bar_statistics_are_the_same_whatever_the_blocks():
    base, sc, sigma = _stats(64)
    small, _, _ = _stats(7)
    split, _, _ = _stats(64, block_runs=4)
    for name in base.coverage:
        for part in ("predicted_std", "coverage", "empirical_std"):
            np.testing.assert_array_equal(getattr(small, part)[name], getattr(base, part)[name], err_msg=(part, name))
        np.testing.assert_array_equal(split.coverage[name], base.coverage[name], err_msg=name)  # counts: exact
        np.testing.assert_allclose(split.predicted_std[name], base.predicted_std[name], rtol=1e-14, err_msg=name)
    # against the runs' own traces: the mean predicted sigma and the fraction inside, per instant
    tr = simulate_trace(load_plant(n_runs=12), sc, sc.seed + np.arange(12))
    v = tr.est_valid
    np.testing.assert_allclose(base.predicted_std["x_err"][v], tr.est_x_std[:, v, 0].mean(axis=0), rtol=1e-14)
    inside = np.abs(tr.x - tr.est_x)[:, v, 0] <= 2.0 * tr.est_x_std[:, v, 0]
    np.testing.assert_array_equal(base.coverage["x_err"][v], inside.mean(axis=0))
    assert np.all(np.isnan(base.coverage["x_err"][~v]))
    err = (tr.est_x0 - tr.x0[0])[:, v, 0]
    np.testing.assert_allclose(base.empirical_std["x0_hat"][v], err.std(axis=0, ddof=1), rtol=1e-9)


def test_the_closed_loop_error_bars_are_calibrated():
    """The default slider at 25 dB, 1000 seeded closed loops: the force cancels exactly, so the error
    stays linear in the noise and the predicted sigma is the error's. The bounds are 3 binomial
    (or chi-square) standard deviations of 1000 runs: a sigma 10 % off fails them."""
    from accfb_mujoco.numerics.statistics import error_bar_table
    from accfb_mujoco.simulation.montecarlo import run_monte_carlo

    n = 1000
    result, _ = run_monte_carlo(Scenario(noise_snr_db=25.0), n)
    t = result.t
    span = np.isfinite(result.coverage["x_err"])
    assert t[span][0] == pytest.approx(0.05) and t[span][-1] == pytest.approx(2.0)
    nominal = 0.9545
    bound = 3 * np.sqrt(nominal * (1 - nominal) / n)  # 2.0 %: the instants are correlated, not independent
    ratio_bound = 3 / np.sqrt(2 * (n - 1))  # 6.7 %: the sample standard deviation of n draws
    for name, cover in result.coverage.items():
        assert abs(np.mean(cover[span]) - nominal) < bound, name
        for at in (0.5, 1.0):
            k = int(np.argmin(np.abs(t - at)))
            ratio = result.empirical_std[name][k] / result.predicted_std[name][k]
            assert abs(ratio - 1) < ratio_bound, (name, at, ratio)
    table = error_bar_table(result)
    assert table.count("\n") == 2 + len(result.coverage) - 1 and "0.05–2 s" in table


def test_accfb_mc_prints_the_coverage_lines_and_records_them(tmp_path, capsys):
    from accfb_mujoco.cli.mc import mc_main

    out = tmp_path / "mc.rrd"
    assert mc_main(["--runs", "20", "--duration", "0.6", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "runs inside, 0.05–0.6 s (%)" in text and "empirical / predicted σ at 0.5 s" in text
    back = recording.load(out).series
    assert "mc/x_err/plus_2sigma" in back and "coverage/x_err/inside" in back
    assert mc_main(["--runs", "20", "--duration", "0.6", "--no-error-bars", "--out", str(out)]) == 0
    assert "runs inside" not in capsys.readouterr().out
    assert "coverage/x_err/inside" not in recording.load(out).series


# ---- accfb-compare: the algebraic sigma and the Kalman filter's own sqrt(P), against the seeds ----


def test_compare_sets_each_estimators_own_sigma_against_its_errors():
    from accfb_mujoco.simulation.compare import compare, error_bar_table, error_bars

    n = 300
    sc = Scenario(noise_snr_db=25.0, equations="integral")
    errors = compare(sc, np.arange(1, n + 1))
    bars = error_bars(errors)
    t = errors.t
    span = np.isfinite(bars["algebraic"]["x_err"]["coverage"])
    assert t[span][0] == pytest.approx(0.05)
    bound = 3 * np.sqrt(0.9545 * 0.0455 / n)  # 3.6 %
    for q in ("x_err", "xdot_err"):
        k = int(np.argmin(np.abs(t - 0.5)))
        for name in ("algebraic", "algebraic, bias-aware", "algebraic, self-tuning"):  # each its own sigma
            assert abs(np.mean(bars[name][q]["coverage"][span]) - 0.9545) < bound, (name, q)
        for name in ("algebraic", "algebraic, bias-aware"):  # linear in the samples: the ratio too
            assert abs(bars[name][q]["actual"][k] / bars[name][q]["predicted"][k] - 1) < 3 / np.sqrt(2 * n), (name, q)
        # the Kalman filter's sigma is its covariance's, the same for every run
        std = errors.std["Kalman"][q]
        assert np.all(std[:, span] == std[0, span]) and np.all(np.isfinite(std[:, span]))
    # the algebraic sigma of the shared loop is the loop's own (the slider's trace of the same seeds, 1-3: the
    # first three runs of the comparison, as a run is the same alone or in a batch)
    tr = simulate_trace(load_plant(n_runs=3), sc, [1, 2, 3])
    np.testing.assert_array_equal(errors.std["algebraic"]["x_err"][:3, tr.est_valid], tr.est_x_std[:, tr.est_valid, 0])
    table = error_bar_table(bars, t, n, "25 dB, ")
    head = (
        "| own ±2σ, 25 dB, 300 seeds, 0.05–2 s | algebraic | algebraic, bias-aware | algebraic, self-tuning | Kalman |"
    )
    assert head in table


def test_a_noise_free_compare_has_no_error_bars():
    from accfb_mujoco.simulation.compare import compare, error_bars

    assert error_bars(compare(Scenario(duration=0.5), [1])) is None


# ---- chains: the general estimator's standard deviations through the same loop ---------------------


def test_a_chain_records_each_carts_standard_deviations_and_they_are_honest(tmp_path):
    from accfb_mujoco.simulation.plant import default_model_path

    chain2 = default_model_path().parent / "chain2.xml"
    n = 150
    sc = Scenario.for_chain(noise_snr_db=25.0, duration=3.0)
    tr = simulate_trace(load_plant(chain2, n_runs=n), sc, np.arange(1, n + 1))
    alone = simulate_trace(load_plant(chain2), sc, [2])
    v = tr.est_valid
    assert tr.est_x_std.shape == tr.est_x.shape == (n, tr.t.size, 2) and tr.est_bias_std.shape == (n, tr.t.size, 1)
    assert np.all(np.isnan(tr.est_x_std[:, ~v])) and np.all(tr.est_x_std[:, v] > 0)
    for name in ERROR_BARS:
        np.testing.assert_allclose(getattr(tr, name)[1], getattr(alone, name)[0], rtol=1e-12, err_msg=name)
    bound = 3 * np.sqrt(0.9545 * 0.0455 / n)  # 5.1 %
    for est, true, std in ((tr.est_x, tr.x, tr.est_x_std), (tr.est_xdot, tr.xdot, tr.est_xdot_std)):
        inside = (np.abs(true - est)[:, v] <= 2.0 * std[:, v]).mean(axis=(0, 1))
        assert np.all(np.abs(inside - 0.9545) < bound), inside
    off = simulate_trace(load_plant(chain2), Scenario.for_chain(noise_snr_db=25.0, duration=3.0, error_bars=False), [2])
    assert off.est_x_std is None
    np.testing.assert_array_equal(off.est_x, alone.est_x)
    from accfb_mujoco.recording import chain as chain_recording

    back = recording.load(chain_recording.write(alone, tmp_path / "chain.rrd")).series
    joint = alone.config["joints"][1]
    _, hi = back[f"state/{joint}/position_error/plus_2sigma"]
    np.testing.assert_array_equal(hi, 2.0 * alone.est_x_std[0, v, 1])
