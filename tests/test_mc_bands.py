"""accfb-mc's predicted ±2σ and its coverage on chains and on --scheduler (issue 18, section 4).

A chain's Monte Carlo carries, per cart, the mean predicted sigma, the coverage of ±2 sigma and the
empirical sigma of every signal with error bars, as the slider's does: checked against its kept
runs. The split Monte Carlo (``sweeps.large_mc``: blocks of runs as tasks) hands on the per-instant
sums and counts, added in block order: the same bits as one process running the same blocks, on
the slider and on chain2, through the library and through ``accfb-mc --scheduler``.
"""

from __future__ import annotations

import numpy as np
import pytest

from accfb_mujoco import recording
from accfb_mujoco.model_files import model_file
from accfb_mujoco.numerics.general_slider import GENERAL
from accfb_mujoco.numerics.statistics import ERROR_BARS_OF, error_bar_table
from accfb_mujoco.recording import chain_montecarlo
from accfb_mujoco.simulation.montecarlo import run_monte_carlo
from accfb_mujoco.simulation.scenario import Scenario
from accfb_mujoco.sweeps import engine as engine_mod
from accfb_mujoco.sweeps.large_mc import run_split_monte_carlo

CHAIN2 = model_file("chain2")
CHAIN = Scenario(noise_snr_db=25.0, seed=3, duration=1.5, equations=GENERAL, eps=None, t_max=None)
SLIDER = Scenario(noise_snr_db=25.0, seed=4, duration=0.6)
RUNS, BLOCK = 5, 2  # three blocks of runs: 2, 2, 1
FIELDS = ("predicted_std", "coverage", "empirical_std")
KEPT = pytest.mark.xdist_group("test_mc_bands_chain_kept")  # one worker: chain_kept made once under xdist too
# each signal's error from a kept run's trace: (true field, estimated field), or the estimate alone
ERRORS = {
    "x_err": ("x", "est_x"),
    "xdot_err": ("xdot", "est_xdot"),
    "x_int_err": ("x_int", "est_x_int"),
    "x0_hat": (None, "est_x0"),
    "xdot0_hat": (None, "est_xdot0"),
}


@pytest.fixture(scope="module")
def chain_kept():
    return run_monte_carlo(CHAIN, RUNS, CHAIN2, keep_runs=True, block_runs=BLOCK)


@KEPT
def test_a_chains_monte_carlo_has_each_carts_predicted_sigma_and_coverage(chain_kept):
    """Per cart and signal, the statistics equal those computed from the kept runs' traces."""
    result, traces = chain_kept
    joints = result.joints
    names = [f"{j}/{s}" for j in joints for s in ERROR_BARS_OF]
    for field in FIELDS:
        assert list(getattr(result, field)) == names, field
    valid = traces[0].est_valid
    assert valid.any() and not valid.all()  # before eps there is no estimate, hence no figure
    for k, j in enumerate(joints):
        for signal, (true, est) in ERRORS.items():
            name = f"{j}/{signal}"
            std = np.stack([getattr(tr, ERROR_BARS_OF[signal])[0, :, k] for tr in traces])  # (runs, T)
            value = np.stack([getattr(tr, est)[0, :, k] for tr in traces])
            err = (
                value - result.true[name]
                if true is None
                else np.stack([getattr(tr, true)[0, :, k] for tr in traces]) - value
            )
            assert np.isnan(result.coverage[name][~valid]).all() and np.isnan(result.predicted_std[name][~valid]).all()
            np.testing.assert_allclose(result.predicted_std[name][valid], std.mean(axis=0)[valid], rtol=1e-12)
            inside = (np.abs(err) <= 2.0 * std).sum(axis=0)[valid]
            assert (result.coverage[name][valid] == inside / RUNS).all(), name  # counts: exact
            np.testing.assert_allclose(
                result.empirical_std[name][valid], err.std(axis=0, ddof=1)[valid], rtol=1e-6, err_msg=name
            )


@KEPT
def test_a_chains_table_and_recording_show_them(chain_kept, tmp_path):
    result, _ = chain_kept
    joints = result.joints
    table = error_bar_table(result, ratio_at=1.2)
    lines = table.splitlines()
    assert len(lines) == 2 + len(joints) * len(ERROR_BARS_OF)
    assert lines[2].startswith(f"| {joints[0]}: position estimation error x − x̂ (m) |")
    assert lines[-1].startswith(f"| {joints[1]}: initial velocity v̂(0) − ẋ(0) (m/s) |")
    t, has = result.t, np.isfinite(result.coverage[f"{joints[0]}/x_err"])
    start = t[np.argmax(has)]
    k = int(np.argmin(np.abs(t - 1.2)))
    assert start < t[k] and lines[0] == (
        f"| predicted ±2σ | runs inside, {start:g}–1.5 s (%) | empirical / predicted σ at {t[k]:g} s |"
    )
    name = f"{joints[1]}/xdot_err"
    ratio = result.empirical_std[name][k] / result.predicted_std[name][k]
    cover = 100 * np.mean(result.coverage[name][has])
    assert f"| {joints[1]}: velocity estimation error ẋ − v̂ (m/s) | {cover:.2f} | {ratio:.3f} |" in lines
    # asked for an instant before eps (accfb-mc asks for the RMS window's start, 0.75 s here): the first estimate
    before = error_bar_table(result, ratio_at=result.config["rms_window_s"][0]).splitlines()[0]
    assert start > 0.75 and before.endswith(f"empirical / predicted σ at {start:g} s |")

    out = chain_montecarlo.write(result, tmp_path / "chain_mc.rrd", table)
    back = recording.load(out).series
    for name, std in result.predicted_std.items():
        truth = result.true[name] if name.endswith("0_hat") else 0.0
        ok = np.isfinite(std)
        np.testing.assert_allclose(back[f"mc/{name}/plus_2sigma"][1], truth + 2 * std[ok], err_msg=name)
        np.testing.assert_allclose(back[f"mc/{name}/minus_2sigma"][1], truth - 2 * std[ok], err_msg=name)
        assert (back[f"coverage/{name}/inside"][1] == result.coverage[name][ok]).all()
        assert (back[f"coverage/{name}/nominal"][1] == 0.95).all()
    assert not any(p.startswith(f"mc/{j}/tracking_err/") and p.endswith("2sigma") for p in back for j in joints)
    layout = recording.blueprint_layout(out)
    containers = {c["name"] for c in layout["containers"].values()}
    assert "Coverage of ±2σ" in containers
    views = {v["origin"]: v["name"] for v in layout["views"].values()}
    assert views[f"mc/{joints[0]}/x_err"].endswith(", mean predicted ±2σ grey")
    assert "predicted" not in views[f"mc/{joints[0]}/tracking_err"]
    assert views[f"coverage/{joints[1]}/x0_hat"].startswith(f"{joints[1]} x̂(0): runs inside their ±2σ predicted")


def test_a_noise_free_chain_has_no_band_and_no_coverage_tab(tmp_path):
    from dataclasses import replace

    result, _ = run_monte_carlo(replace(CHAIN, noise_snr_db=None), 2, CHAIN2)
    assert result.predicted_std is None and result.coverage is None and error_bar_table(result) is None
    out = chain_montecarlo.write(result, tmp_path / "quiet.rrd", "")
    assert not any(p.startswith("coverage") or p.endswith("2sigma") for p in recording.load(out).series)
    assert "Coverage of ±2σ" not in {c["name"] for c in recording.blueprint_layout(out)["containers"].values()}


@pytest.mark.parametrize(
    "model, sc", [(None, SLIDER), pytest.param(CHAIN2, CHAIN, marks=KEPT)], ids=["slider", "chain2"]
)
def test_split_over_blocks_run_as_tasks_the_bars_are_the_same_bits(model, sc, request):
    """The sums are added in block order as one process adds them, the counts are exact: ``==``.

    chain2's one-process run is the module's (keeping its runs' traces changes no statistic's bits)."""
    if model is None:
        here = run_monte_carlo(sc, RUNS, model, block_runs=BLOCK)[0]
    else:
        here = request.getfixturevalue("chain_kept")[0]
    split = run_split_monte_carlo(engine_mod.Engine(), sc, RUNS, model, block_runs=BLOCK)
    assert split.config["blocks_of_runs"] == 3
    for field in FIELDS:
        mine, theirs = getattr(split, field), getattr(here, field)
        assert list(mine) == list(theirs) and len(mine) == (5 if model is None else 10)
        for name, values in theirs.items():
            assert np.isfinite(values).any()
            np.testing.assert_array_equal(mine[name], values, err_msg=f"{field} {name}")
    assert error_bar_table(split) == error_bar_table(here)


def _predicted_lines(text: str) -> list[str]:
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("| predicted ±2σ"))
    return lines[start:]


@pytest.mark.xdist_group("dask")
@pytest.mark.parametrize(
    "args",
    [["--duration", "0.6", "--seed", "4"], ["--model", "chain2", "--duration", "1.5", "--seed", "3"]],
    ids=["slider", "chain2"],
)
def test_accfb_mc_on_a_scheduler_prints_and_records_what_one_process_does(dask_cluster, tmp_path, capsys, args):
    from accfb_mujoco.cli.mc import mc_main

    common = [*args, "--runs", "3", "--noise-snr", "25"]
    assert mc_main([*common, "--scheduler", dask_cluster.scheduler_address, "--out", str(tmp_path / "s.rrd")]) == 0
    split = capsys.readouterr()
    assert mc_main([*common, "--out", str(tmp_path / "one.rrd")]) == 0
    one = capsys.readouterr()
    assert "left out" not in split.err
    assert _predicted_lines(split.out) == _predicted_lines(one.out)
    there, here = recording.load(tmp_path / "s.rrd").series, recording.load(tmp_path / "one.rrd").series
    paths = [p for p in here if p.startswith("coverage/") or p.endswith("2sigma")]
    carts = 2 if "--model" in args else 1
    assert len(paths) == carts * 5 * 4  # per cart, 5 signals: plus_2sigma, minus_2sigma, inside, nominal
    for p in paths:
        np.testing.assert_array_equal(there[p][1], here[p][1], err_msg=p)
    tabs = {c["name"] for c in recording.blueprint_layout(tmp_path / "s.rrd")["containers"].values()}
    assert "Coverage of ±2σ" in tabs


def test_accfb_mc_on_a_chain_honours_no_error_bars(tmp_path, capsys):
    """--no-error-bars drops the chain's table of ±2σ, its lines and its tab; the estimates stay the same."""
    from accfb_mujoco.cli.mc import mc_main

    common = ["--model", "chain2", "--runs", "2", "--duration", "1.5", "--seed", "3"]
    assert mc_main([*common, "--out", str(tmp_path / "bars.rrd")]) == 0
    with_bars = capsys.readouterr().out
    assert mc_main([*common, "--no-error-bars", "--out", str(tmp_path / "none.rrd")]) == 0
    without = capsys.readouterr().out
    assert "| predicted ±2σ" in with_bars and "| predicted ±2σ" not in without
    rms = [line for line in without.splitlines() if line.startswith("| ")]
    assert rms and rms == [line for line in with_bars.splitlines() if line.startswith("| ")][: len(rms)]
    assert not any(
        p.startswith("coverage") or p.endswith("2sigma") for p in recording.load(tmp_path / "none.rrd").series
    )
