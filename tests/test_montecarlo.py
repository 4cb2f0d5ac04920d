"""Monte Carlo: streamed statistics equal those of the kept traces; bad input is refused."""

import subprocess
import sys

import numpy as np
import pytest

from accfb_mujoco import recording
from accfb_mujoco.cli.mc import mc_main, sweep_main
from accfb_mujoco.numerics.statistics import QUANTILES
from accfb_mujoco.simulation.loop import Scenario
from accfb_mujoco.simulation.montecarlo import run_monte_carlo


@pytest.fixture(scope="module")
def small_batch():
    sc = Scenario(noise_snr_db=25.0, seed=7, equations="integral")
    return run_monte_carlo(sc, n_runs=9, keep_runs=True)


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
    verify = subprocess.run([sys.executable, "-m", "rerun", "rrd", "verify", str(out)], capture_output=True)
    assert verify.returncode == 0


def test_sweep_records_rms_against_snr(tmp_path):
    out = tmp_path / "sweep.rrd"
    assert sweep_main(["--snr", "20", "30", "--runs", "3", "--equations", "paper", "integral",
                       "--jobs", "2", "--out", str(out)]) == 0  # fmt: skip
    rec = recording.load(out)
    snr, paper = rec["sweep/x_err/paper_median"]
    _, integral = rec["sweep/x_err/integral_median"]
    np.testing.assert_array_equal(snr, [20, 30])
    assert np.all(integral < paper) and paper[1] < paper[0]  # less noise, less error


def _cli(entry: str) -> list[str]:
    return [sys.executable, "-c", f"import sys; from accfb_mujoco.cli.mc import {entry}; sys.exit({entry}())"]


@pytest.mark.parametrize(
    "entry, args, message",
    [
        ("mc_main", ["--runs", "0"], "--runs"),
        ("mc_main", ["--runs", "-3"], "--runs"),
        ("mc_main", ["--noise-snr", "nan"], "finite"),
        ("mc_main", ["--noise-snr", "inf"], "finite"),
        ("mc_main", ["--drop-rate", "1.5"], "drop rate"),
        ("sweep_main", ["--snr"], "at least one"),
        ("sweep_main", ["--snr", "10", "inf"], "finite"),
        ("sweep_main", ["--snr", "12.5"], "whole dB"),
        ("sweep_main", ["--runs", "0"], "--runs"),
        ("mc_main", ["--duration", "2.0005"], "whole number of control periods"),
        ("sweep_main", ["--snr", "20", "--duration", "2.0005"], "whole number of control periods"),
    ],
)
def test_bad_input_is_one_clear_line(tmp_path, entry, args, message):
    out = subprocess.run([*_cli(entry), *args, "--out", str(tmp_path / "x.rrd")], capture_output=True, text=True)
    assert out.returncode == 2
    err = out.stderr.strip().splitlines()
    assert len(err) == 1 and message in err[0] and "Traceback" not in out.stderr
    assert list(tmp_path.iterdir()) == []
