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


def test_identification_records_its_standard_errors_and_no_state_variance(tmp_path):
    sc = Scenario(duration=1.0, noise_snr_db=25.0, seed=1, identify=True, probe_rms=0.5)
    tr = simulate_trace(load_plant(), sc)
    assert all(getattr(tr, name) is None for name in ERROR_BARS)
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
