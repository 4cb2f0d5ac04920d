"""Monte Carlo: streamed statistics equal those of the kept traces; bad input is refused."""

import subprocess

import numpy as np
import pytest
from commands import RERUN, call

from accfb_mujoco import recording
from accfb_mujoco.cli.mc import mc_main
from accfb_mujoco.cli.sweep import sweep_main
from accfb_mujoco.numerics.statistics import QUANTILES
from accfb_mujoco.simulation.loop import Scenario
from accfb_mujoco.simulation.montecarlo import run_monte_carlo

SHARED = pytest.mark.xdist_group("test_montecarlo_small_batch")  # one worker: small_batch made once under xdist too


@pytest.fixture(scope="module")
def small_batch():
    sc = Scenario(noise_snr_db=25.0, seed=7, equations="integral")
    return run_monte_carlo(sc, n_runs=9, keep_runs=True)


@SHARED
def test_streamed_statistics_equal_the_kept_traces(small_batch):
    result, traces = small_batch
    assert len(traces) == 9 and [tr.config["seed"] for tr in traces] == list(range(7, 16))
    x_err = np.stack([tr.x - tr.est_x for tr in traces])  # (runs, T), NaN before eps
    ok = ~np.isnan(x_err[0])
    band = result.bands["x_err"]
    np.testing.assert_allclose(band[0, ok], x_err[:, ok].mean(axis=0), rtol=0, atol=1e-15)
    np.testing.assert_allclose(band[1:, ok], np.percentile(x_err[:, ok], QUANTILES, axis=0), rtol=0, atol=1e-15)
    assert np.all(np.isnan(band[:, ~ok]))
    tracking = np.stack([tr.x - tr.x_ref for tr in traces])
    np.testing.assert_allclose(result.bands["tracking_err"][2], np.median(tracking, axis=0), atol=1e-15)
    t = traces[0].t
    window = (t >= 0.5 - 1e-12) & (t <= 2.0 + 1e-12)
    rms = np.sqrt(np.mean((x_err[:, window]) ** 2, axis=1))
    np.testing.assert_allclose(result.rms["x_err"], rms, rtol=1e-12)
    x0_rms = np.sqrt(np.mean((np.stack([tr.est_x0 for tr in traces])[:, window] - traces[0].x0) ** 2, axis=1))
    np.testing.assert_allclose(result.rms["x0_hat"], x0_rms, rtol=1e-12)


def test_mc_recording_holds_the_bands_and_the_rms(tmp_path):
    out = tmp_path / "mc.rrd"
    assert mc_main(["--runs", "5", "--noise-snr", "25", "--out", str(out)]) == 0
    rec = recording.load(out)
    for name in ("x_err", "xdot_err", "x_int_err", "tracking_err", "x0_hat", "xdot0_hat"):
        for row in ("mean", "p5", "p50", "p95"):
            t, v = rec[f"mc/{name}/{row}"]
            assert t[-1] == pytest.approx(2.0) and np.all(np.isfinite(v))
        runs, rms = rec[f"rms/{name}"]
        np.testing.assert_array_equal(runs, np.arange(5))
    assert rec.config["n_runs"] == 5 and "median" in rec.summary
    verify = subprocess.run([*RERUN, "rrd", "verify", str(out)], capture_output=True)
    assert verify.returncode == 0


@pytest.mark.parametrize(
    "main, args, message",
    [
        (mc_main, ["--runs", "0"], "--runs"),
        (mc_main, ["--runs", "-3"], "--runs"),
        (mc_main, ["--noise-snr", "nan"], "finite"),
        (mc_main, ["--noise-snr", "inf"], "finite"),
        (mc_main, ["--drop-rate", "1.5"], "drop rate"),
        (sweep_main, ["--snr"], "at least one"),
        (sweep_main, ["--snr", "10", "inf"], "finite"),
        (sweep_main, ["--runs", "0"], "--runs"),
        (mc_main, ["--duration", "2.0005"], "whole number of control periods"),
        (sweep_main, ["--snr", "20", "--duration", "2.0005"], "whole number of control periods"),
    ],
    ids=lambda v: v.__name__ if callable(v) else None,
)
def test_bad_input_is_one_clear_line(tmp_path, capsys, main, args, message):
    """In-process (``main(argv)``); test_safety runs both commands' console scripts as processes."""
    code, _, err = call(main, [*args, "--out", str(tmp_path / "x.rrd")], capsys)
    assert code == 2
    assert len(err) == 1 and message in err[0] and "Traceback" not in err[0]
    assert list(tmp_path.iterdir()) == []


@pytest.fixture(scope="module")
def in_blocks(small_batch):
    """The 9 runs of ``small_batch`` again, simulated in blocks of at most 4 runs (3 blocks of 3)."""
    sc = Scenario(noise_snr_db=25.0, seed=7, equations="integral")
    return run_monte_carlo(sc, n_runs=9, keep_runs=True, block_runs=4)


def test_blocks_of_runs_split_evenly():
    from accfb_mujoco.simulation.montecarlo import blocks

    assert blocks(9, 4) == [(0, 3), (3, 3), (6, 3)]
    assert blocks(100_000, 1000) == [(k * 1000, 1000) for k in range(100)]
    assert blocks(1, 1000) == [(0, 1)]


@SHARED
def test_runs_in_blocks_equal_the_runs_of_one_batch(small_batch, in_blocks):
    (one, traces), (many, block_traces) = small_batch, in_blocks
    assert many.config["blocks_of_runs"] == 3 and one.config["blocks_of_runs"] == 1
    for a, b in zip(traces, block_traces, strict=True):  # run k is the same run, whatever the blocks
        assert a.config["seed"] == b.config["seed"]
        np.testing.assert_array_equal(a.x, b.x)
        np.testing.assert_array_equal(a.est_x, b.est_x)
    for name in one.rms:
        np.testing.assert_array_equal(one.rms[name], many.rms[name])  # per-run sums: exact


@SHARED
def test_bands_merged_over_blocks_are_within_their_stated_bound(small_batch, in_blocks):
    one, many = small_batch[0], in_blocks[0]
    assert "band_error_bound" not in one.config and one.config["band_method"].startswith("exact")
    bounds = many.config["band_error_bound"]
    for name, band in one.bands.items():
        ok = np.isfinite(band[0])
        np.testing.assert_array_equal(np.isfinite(many.bands[name][0]), ok)
        np.testing.assert_allclose(many.bands[name][0, ok], band[0, ok], rtol=1e-12, atol=1e-15)  # the mean
        for row, q in enumerate(QUANTILES, start=1):
            err = np.abs(many.bands[name][row, ok] - band[row, ok]).max()
            assert err <= bounds[name][f"p{q:g}"] * (1 + 1e-12), (name, q)
    # the median of 9 runs lies inside the first block's range: its bound is finite and below the spread
    spread = np.nanmax(one.bands["x_err"][3] - one.bands["x_err"][1])
    assert 0 < bounds["x_err"]["p50"] < 10 * spread


def test_statistics_memory_does_not_grow_with_the_runs_but_for_their_rms():
    from accfb_mujoco.numerics.statistics import SIGNALS, StreamingStats

    a = StreamingStats.bytes_needed(10_000, 2001, block_runs=1000)
    b = StreamingStats.bytes_needed(100_000, 2001, block_runs=1000)
    assert b - a == len(SIGNALS) * 8 * 90_000  # one float per run and signal: the RMS sums
