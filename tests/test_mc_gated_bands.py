"""accfb-mc's bands over time under eps auto: over the runs with an estimate at each instant, drawn where at
least BAND_MIN_SHARE of the runs have one; a fixed eps's bands unchanged (over every run, all or none).

The oracle is numpy over the kept runs: the position error x - x_hat of each run at each instant, NaN
where its estimate is not used.
"""

from __future__ import annotations

import numpy as np
import pytest

from accfb_mujoco import recording
from accfb_mujoco.numerics.statistics import QUANTILES, SIGNALS, band_min_runs
from accfb_mujoco.simulation.montecarlo import run_monte_carlo
from accfb_mujoco.simulation.scenario import Scenario
from accfb_mujoco.sweeps import engine as engine_mod
from accfb_mujoco.sweeps.large_mc import run_split_monte_carlo

RUNS = 8
# with drops the predicted std differs from run to run, so the gate opens at different instants (measured:
# the runs start between 0.745 s and 0.788 s at M = 2 mm); a fixed eps starts every run at eps
AUTO = Scenario(noise_snr_db=25.0, duration=1.2, drop_rate=0.2, eps="auto", max_std=0.002)
FIXED = Scenario(noise_snr_db=25.0, duration=1.2, drop_rate=0.2)


def errors(traces) -> np.ndarray:
    """x - x_hat, (instants, runs), NaN where a run has no estimate."""
    return np.stack([tr.x - tr.est_x for tr in traces], axis=1)


SHARED = pytest.mark.xdist_group("test_mc_gated_bands_gated")  # one worker: gated made once under xdist too


@pytest.fixture(scope="module")
def gated():
    return run_monte_carlo(AUTO, RUNS, keep_runs=True)


@SHARED
def test_the_bands_are_over_the_runs_with_an_estimate_where_enough_have_one(gated):
    result, traces = gated
    err = errors(traces)
    have = np.isfinite(err).sum(axis=1)
    need = band_min_runs(RUNS)
    assert need == 4 and result.config["band_min_runs"] == need
    some = (have > 0) & (have < RUNS)
    assert some.sum() > 10  # instants where only some runs have one: measured 43
    drawn = np.isfinite(result.bands["x_err"][0])
    np.testing.assert_array_equal(drawn, have >= need)  # before: have == RUNS
    assert (drawn & (have < RUNS)).any()
    band = result.bands["x_err"]
    np.testing.assert_array_equal(band[0, drawn], np.nanmean(err[drawn], axis=1))
    np.testing.assert_array_equal(band[1:, drawn], np.nanpercentile(err[drawn], QUANTILES, axis=1))
    full = have == RUNS  # there, exactly numpy's over every run
    np.testing.assert_array_equal(band[1:, full], np.percentile(err[full], QUANTILES, axis=1))
    # the error bars: the mean predicted sigma and the coverage over the same runs
    std = np.stack([tr.est_x_std for tr in traces], axis=1)
    np.testing.assert_allclose(result.predicted_std["x_err"][drawn], np.nanmean(std[drawn], axis=1), rtol=1e-12)
    assert np.isnan(result.predicted_std["x_err"][~drawn]).all()
    with np.errstate(invalid="ignore"):  # no run has one: 0 / 0, not drawn
        inside = np.sum(np.abs(err) <= 2 * std, axis=1) / have
    np.testing.assert_allclose(result.coverage["x_err"][drawn], inside[drawn], rtol=1e-12)


def test_a_fixed_eps_draws_every_run_or_none_as_before():
    result, traces = run_monte_carlo(FIXED, RUNS, keep_runs=True)
    err = errors(traces)
    has = np.isfinite(err)
    assert (has.all(axis=1) | ~has.any(axis=1)).all()
    assert "band_min_runs" not in result.config
    band, drawn = result.bands["x_err"], has.all(axis=1)
    np.testing.assert_array_equal(np.isfinite(band[0]), drawn)
    np.testing.assert_array_equal(band[1:, drawn], np.percentile(err[drawn], QUANTILES, axis=1))


@SHARED
def test_blocks_of_runs_and_a_split_monte_carlo_draw_the_same_instants_within_their_bound(gated):
    exact, _ = gated
    merged, _ = run_monte_carlo(AUTO, RUNS, block_runs=3)
    split = run_split_monte_carlo(engine_mod.Engine(), AUTO, RUNS, block_runs=3)
    for result in (merged, split):
        assert result.config["band_min_runs"] == 4
        for name, band in exact.bands.items():
            drawn = np.isfinite(band[0])
            np.testing.assert_array_equal(np.isfinite(result.bands[name][0]), drawn, err_msg=name)
            np.testing.assert_allclose(result.bands[name][0, drawn], band[0, drawn], rtol=1e-12, atol=1e-15)
            for row, q in enumerate(QUANTILES, start=1):
                gap = np.abs(result.bands[name][row, drawn] - band[row, drawn]).max()
                assert gap <= result.config["band_error_bound"][name][f"p{q:g}"] * (1 + 1e-12), (name, q)
        np.testing.assert_array_equal(np.isfinite(result.coverage["x_err"]), np.isfinite(exact.coverage["x_err"]))


@SHARED
def test_the_recording_draws_the_band_from_where_half_the_runs_have_an_estimate(gated, tmp_path):
    """Read back: the median, the mean predicted +2 sigma and the coverage from the first instant at which
    4 of the 8 runs have an estimate (before every run has one); the tab says how many runs it needs."""
    result, traces = gated
    have = np.isfinite(errors(traces)).sum(axis=1)
    path = recording.write_mc(result, tmp_path / "mc.rrd", SIGNALS, "summary")
    back = recording.load(path)
    drawn = have >= 4
    assert result.t[np.argmax(have == RUNS)] > result.t[np.argmax(drawn)]  # measured 0.788 s against 0.758 s
    for entity, values in (
        ("mc/x_err/p50", result.bands["x_err"][2]),
        ("mc/x_err/plus_2sigma", 2 * result.predicted_std["x_err"]),
        ("coverage/x_err/inside", result.coverage["x_err"]),
    ):
        t, v = back.series[entity]
        np.testing.assert_allclose(t, result.t[drawn], rtol=0, atol=1e-9, err_msg=entity)
        np.testing.assert_array_equal(v, values[drawn], err_msg=entity)
    assert back.config["band_min_runs"] == 4
    tabs = [c["name"] for c in recording.blueprint_layout(path)["containers"].values() if c["name"]]
    assert "Bands over time (eps auto: ≥ 4 of 8 runs)" in tabs, tabs
