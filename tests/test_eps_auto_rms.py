"""The per-run RMS with eps "auto" (issue 18, section 3): each run's figure over its own instants.

With ``--eps auto --max-std M`` a run has no estimate (NaN) while its predicted position std is
above M, so the runs of a batch have estimates at different instants. Each run's RMS of a signal,
the tracking error's too, is over the instants of the RMS window at which that run has an
estimate (a per-run count); a run with none has no figure (NaN), and the statistics are over the
runs that have one, the table saying how many. At 25 dB with 20 % of the samples dropped and
M = 1.02 mm, 3 of the 20 seeded runs never reach M: 17 of 20 have a figure. A fixed eps keeps
every figure bit for bit (the other tests compare them with ``==``; here: a mask of every run
gives the same bits as none).
"""

from __future__ import annotations

import numpy as np
import pytest

from accfb_mujoco import recording
from accfb_mujoco.cli.mc import mc_main
from accfb_mujoco.model_files import model_file
from accfb_mujoco.numerics.metrics import in_rms_window
from accfb_mujoco.numerics.statistics import SIGNALS, RunRms, rms_table
from accfb_mujoco.simulation.montecarlo import run_monte_carlo
from accfb_mujoco.simulation.scenario import Scenario
from accfb_mujoco.sweeps import engine as engine_mod
from accfb_mujoco.sweeps.large_mc import run_split_monte_carlo
from accfb_mujoco.sweeps.tasks import DIVERGED, FIGURES, summarise

AUTO = Scenario(noise_snr_db=25.0, eps="auto", max_std=0.00102, drop_rate=0.2)  # seeds 1-20: 17 reach M
RUNS, WITHOUT = 20, [6, 13, 17]  # the runs that never reach max_std
MC = ["--runs", "20", "--noise-snr", "25", "--eps", "auto", "--max-std", "0.00102", "--drop-rate", "0.2"]  # AUTO's
KEPT = pytest.mark.xdist_group("test_eps_auto_rms_kept")  # one worker: the kept runs made once under xdist too


@pytest.fixture(scope="module")
def kept():
    return run_monte_carlo(AUTO, RUNS, keep_runs=True, block_runs=7)  # three blocks of runs: 7, 7, 6


@pytest.fixture(scope="module")
def mc_one(command_once):
    """``accfb-mc`` of AUTO's runs in one process, made once per test run: (its .rrd, its printed text)."""
    code, out, _, folder = command_once("eps_auto_rms_mc", mc_main, [*MC, "--out", "{dir}/a.rrd"])
    assert code == 0
    return folder / "a.rrd", out


@KEPT
def test_each_runs_rms_is_over_its_own_instants_with_an_estimate(kept):
    result, traces = kept
    assert len(traces) == RUNS
    for j, tr in enumerate(traces):
        has = in_rms_window(tr.t) & tr.est_valid & ~np.isnan(tr.est_x)
        assert result.rms_counts[j] == np.count_nonzero(has), j
        if not has.any():
            assert j in WITHOUT and all(np.isnan(result.rms[name][j]) for name in SIGNALS)
            continue
        # the tracking error needs no estimate, but its RMS is over the same instants: the same sums, in order
        terms = (tr.x - tr.x_ref)[has] ** 2
        assert result.rms["tracking_err"][j] == np.sqrt(np.cumsum(terms)[-1] / has.sum()), j
        assert result.rms["x_err"][j] == np.sqrt(np.cumsum((tr.x - tr.est_x)[has] ** 2)[-1] / has.sum()), j
    assert sorted(np.flatnonzero(result.rms_counts == 0)) == WITHOUT
    counts = result.rms_counts[result.rms_counts > 0]
    assert counts.min() < counts.max()  # the runs reach max_std at different instants (their drops differ)


@KEPT
def test_the_statistics_are_over_the_runs_with_a_figure_and_the_table_says_so(kept):
    result, _ = kept
    assert result.rms_runs() == (17, 20)
    have = result.rms_counts > 0
    for name in SIGNALS:
        r = result.rms[name][have]
        assert np.isfinite(r).all()
        expected = (float(np.median(r)), float(np.percentile(r, 5)), float(np.percentile(r, 95)), float(np.mean(r)))
        assert result.rms_statistics(name) == expected, name
    table = rms_table({"auto": result})
    assert "nan" not in table and "—" not in table
    assert table.splitlines()[-1] == "RMS over the 17 of 20 runs with an estimate in the RMS window"


def test_a_mask_of_every_run_keeps_the_bits_and_a_masked_term_adds_nothing():
    rng = np.random.default_rng(18)
    signals = {name: rng.normal(size=(40, 5)) for name in SIGNALS}
    rows = np.arange(3, 37)
    plain, masked, partial = RunRms(5, 0.1, 0.2), RunRms(5, 0.1, 0.2), RunRms(5, 0.1, 0.2)
    has = rng.random((rows.size, 5)) < 0.7
    for lo, hi in ((0, 20), (20, 40)):  # two blocks of instants: the sums carry on
        block = {name: v[lo:hi] for name, v in signals.items()}
        at = rows[(rows >= lo) & (rows < hi)] - lo
        plain.add_rows(block, at)
        masked.add_rows(block, at, has=np.ones((at.size, 5), dtype=bool))
        partial.add_rows(block, at, has=has[(rows >= lo) & (rows < hi)])
    for name in SIGNALS:
        np.testing.assert_array_equal(masked.result()[name], plain.result()[name])
    assert (masked.count == rows.size).all() and (partial.count == has.sum(axis=0)).all()
    truth = {"x0_hat": 0.1, "xdot0_hat": 0.2}
    for j in range(5):
        for name in SIGNALS:
            terms = (signals[name][rows[has[:, j]], j] - truth.get(name, 0.0)) ** 2
            assert partial.result()[name][j] == np.sqrt(np.cumsum(terms)[-1] / has[:, j].sum())


@KEPT
def test_split_over_blocks_run_as_tasks_leaves_out_the_runs_without_a_figure(kept):
    here, _ = kept
    split = run_split_monte_carlo(engine_mod.Engine(), AUTO, RUNS, block_runs=7)
    assert split.config["rms_runs"] == 17 and split.rms_runs() == (17, 20)
    have = here.rms_counts > 0
    for name in SIGNALS:
        exact = here.rms[name][have]
        median, p5, p95, mean = split.rms_summary[name]
        bound = split.config["rms_error_bound"][name]
        assert np.isfinite([median, p5, p95, mean]).all(), name
        assert abs(median - np.median(exact)) <= bound["p50"] and abs(p95 - np.percentile(exact, 95)) <= bound["p95"]
        assert mean == pytest.approx(np.mean(exact), rel=1e-14)
    assert rms_table({"auto": split}).splitlines()[-1] == rms_table({"auto": here}).splitlines()[-1]


def test_accfb_mc_with_eps_auto_prints_finite_figures_and_records_no_nan_bar(mc_one):
    out, text = mc_one
    rows = [line for line in text.splitlines() if line.startswith("| ") and "(m" in line and "predicted" not in line]
    rms_rows = rows[: len(SIGNALS)]
    assert len(rms_rows) == len(SIGNALS) and not any("nan" in r or "—" in r for r in rms_rows), text
    assert "RMS over the 17 of 20 runs with an estimate in the RMS window" in text
    series = recording.load(out).series
    for name in SIGNALS:
        runs, values = series[f"rms/{name}"]
        assert list(runs) == [j for j in range(RUNS) if j not in WITHOUT] and np.isfinite(values).all(), name
    titles = [v["name"] for v in recording.blueprint_layout(out)["views"].values() if v["name"]]
    assert any("(17 of 20 runs: those with an estimate)" in t for t in titles)


def test_a_chain_without_any_estimate_in_the_window_has_no_figure_and_says_so(tmp_path, capsys):
    # chain2 at 25 dB never reaches 0.1 mm (its best is 1.05 mm at 3 s): no run has an estimate
    argv = ["--model", "chain2", "--runs", "4", "--noise-snr", "25", "--eps", "auto", "--max-std", "0.0001"]
    assert mc_main([*argv, "--duration", "3", "--out", str(tmp_path / "c.rrd")]) == 0
    text = capsys.readouterr().out
    rows = [line for line in text.splitlines() if line.startswith("| slide")][:12]
    assert len(rows) == 12 and all(r.endswith("| — | — | — |") for r in rows), text
    assert "RMS: none of the 4 runs has an estimate in the RMS window (—)" in text and "nan" not in text
    assert "stable runs: 4 of 4" in text


def test_a_chain_with_eps_auto_has_finite_figures_for_every_cart(tmp_path):
    sc = Scenario(noise_snr_db=25.0, duration=3.0, equations="general", eps="auto", max_std=0.002, t_max=None)
    result, _ = run_monte_carlo(sc, 4, model_file("chain2"))
    assert result.rms_runs() == (4, 4)
    for name in result.rms:
        assert np.isfinite(result.rms[name]).all(), name
    assert (result.rms_counts > 0).all()


def test_accfb_sweep_leaves_a_run_without_a_figure_out_but_counts_a_diverged_one():
    names = list(FIGURES)
    runs = np.ones((len(names), 4))
    runs[0] = [1.0, 2.0, np.nan, 4.0]  # run 2: no estimate in the window
    runs[1] = [1.0, 2.0, 3.0, np.nan]  # run 3 diverged: its NaN counts, as in accfb-mc's table
    runs[names.index(DIVERGED)] = [0.0, 0.0, 0.0, 1.0]
    runs[2] = np.nan  # no run has one
    runs[2, 3] = 0.5  # ... but the diverged run's figure counts
    stats = summarise(runs[:, :2], runs[:, 2:])["figures"]
    left = [1.0, 2.0, 4.0]  # run 2 left out
    assert stats[names[0]] == (np.median(left), np.percentile(left, 5), np.percentile(left, 95), np.mean(left))
    assert all(np.isnan(stats[names[1]]))
    assert stats[names[2]] == (0.5, 0.5, 0.5, 0.5)
    runs[2, 3] = np.nan
    runs[names.index(DIVERGED), 3] = 0.0
    stats = summarise(runs)["figures"]
    assert all(np.isnan(stats[names[2]])) and stats[names[1]][0] == 2.0


@pytest.mark.xdist_group("dask")
def test_accfb_mc_on_a_scheduler_says_over_how_many_runs_as_one_process_does(dask_cluster, tmp_path, capsys, mc_one):
    assert mc_main([*MC, "--scheduler", dask_cluster.scheduler_address, "--out", str(tmp_path / "s.rrd")]) == 0
    split = capsys.readouterr().out.splitlines()
    one = mc_one[1].splitlines()
    note = "RMS over the 17 of 20 runs with an estimate in the RMS window"
    assert note in split and note in one
    rms = [line for line in split if line.startswith("| ") and "estimation error" in line][:3]
    assert len(rms) == 3 and not any("nan" in line or "—" in line for line in rms), split
    # the median, p5 and p95 come from histograms there (within their bounds, tested above); the rest is the same
    assert split[split.index(note) :] == one[one.index(note) :]


@KEPT
def test_accfb_sweep_s_figures_are_accfb_mc_s_over_the_same_runs(kept):
    from accfb_mujoco.sweeps.tasks import slider_block

    here, _ = kept
    parts = [slider_block(AUTO, None, first, size) for first, size in ((0, 8), (8, 12))]
    stats = summarise(*parts)
    assert stats["runs"] == RUNS
    for figure, name in FIGURES.items():
        if name is not None:
            assert stats["figures"][figure] == here.rms_statistics(name), figure  # the same bits


def test_step_by_step_the_same_per_run_rms_as_block_by_block():
    from accfb_mujoco.numerics.statistics import StreamingStats
    from accfb_mujoco.simulation import loop
    from accfb_mujoco.simulation.montecarlo import model_runs
    from accfb_mujoco.simulation.plant import load_plant

    n = 8
    kind = model_runs(AUTO, n)
    by_step, by_block = (StreamingStats(n, kind.n_samples, kind.x0, kind.xdot0, gated=True) for _ in range(2))
    steps = loop.PerStep(by_step)

    class Both:
        def take_block(self, block) -> None:
            by_block.take_block(block)
            steps.take_block(block)

    loop.run_batch(load_plant(None, n_runs=n), AUTO, AUTO.seed + np.arange(n), kind.sigma, Both())
    counts = by_block.result({}).rms_counts
    np.testing.assert_array_equal(by_step.result({}).rms_counts, counts)
    assert counts[6] == 0 and (np.delete(counts, 6) > 0).all()  # run 6 (seed 7) never reaches max_std
    for name, values in by_block.per_run_rms().items():
        np.testing.assert_array_equal(by_step.per_run_rms()[name], values, err_msg=name)


def test_accfb_sweep_says_how_many_runs_had_no_estimate(eps_auto_sweep):
    """eps auto in a sweep: one warning line counts the runs without an estimate in the RMS window, and a
    setting where no run has one reads "none", not "nan". (conftest's EPS_AUTO_SWEEP: 6 runs at 25 dB, 20 %
    dropped, over max_std 0.9 and 1.01 mm, made once per test run.)"""
    code, out, err, _ = eps_auto_sweep
    assert code == 0
    assert len(err) == 1 and "eps auto: 9 runs in 2 settings had no estimate in the RMS window" in err[0], err
    rows = {line.split(" | ")[0]: line for line in out.splitlines() if line.startswith("| 0.0")}
    assert rows["| 0.0009"].count("| none") == 6 and "nan" not in out
    assert "none" not in rows["| 0.00101"]


def test_no_error_bars_is_honoured_on_a_chain_with_eps_auto(tmp_path, capsys):
    """eps auto needs the std to decide; --no-error-bars still records no ±2σ line and prints no ±2σ table."""
    from accfb_mujoco.cli.sim import main as sim_main

    base = ["--model", "chain2", "--no-error-bars", "--eps", "auto", "--max-std", "3e-3", "--noise-snr", "25"]
    assert sim_main([*base, "--duration", "1.5", "--out", str(tmp_path / "s.rrd")]) == 0
    assert mc_main([*base, "--runs", "2", "--duration", "1.5", "--out", str(tmp_path / "m.rrd")]) == 0
    out = capsys.readouterr().out
    assert "predicted ±2σ" not in out
    for name in ("s", "m"):
        series = recording.load(tmp_path / f"{name}.rrd").series
        assert not [k for k in series if "2sigma" in k or k.startswith("coverage/")], name


def test_a_sweep_read_back_by_resume_still_says_none(tmp_path, capsys):
    """A setting whose runs have no estimate in the window reads "none" when --resume reads it from the results."""
    from commands import call

    from accfb_mujoco.cli.sweep import sweep_main

    argv = ["--equations", "integral", "--snr", "25", "--runs", "3", "--eps", "auto", "--max-std", "1e-3"]
    argv += ["--grid", "max_std=1e-6,1.14e-3", "--duration", "1.5", "--scheduler", "none"]
    argv += ["--results", str(tmp_path / "r.parquet"), "--out", str(tmp_path / "s.rrd")]
    for extra in ([], ["--resume"]):
        code, out, _ = call(sweep_main, [*argv, *extra], capsys)
        assert code == 0 and "nan" not in out, extra
        row = next(line for line in out.splitlines() if line.startswith("| 1e-06"))
        assert row.count("| none") == 6, (extra, row)


def test_sim_and_compare_print_no_nan_when_eps_auto_leaves_runs_without_an_estimate(tmp_path, capsys):
    from accfb_mujoco.cli.sim import main as sim_main
    from accfb_mujoco.simulation import compare as cmp

    argv = ["--model", "chain2", "--noise-snr", "25", "--eps", "auto", "--max-std", "1e-3", "--duration", "1.5"]
    assert sim_main([*argv, "--out", str(tmp_path / "c.rrd")]) == 0
    out = capsys.readouterr().out
    assert "nan" not in out and "none (no estimate was used)" in out
    # accfb-compare's recorded run and its ±2σ table: the bias-aware estimator's std never reaches 1.14 mm in
    # 4 seeds, the others' do, later than 0.5 s
    errors = cmp.compare(Scenario(noise_snr_db=25.0, eps="auto", max_std=1.14e-3, equations="integral"), [1, 2, 3, 4])
    rms = {name: cmp.rms(errors, name) for name in cmp.ESTIMATORS}
    assert np.isnan(rms["algebraic, bias-aware"]).all() and cmp.fmt(rms["algebraic, bias-aware"][0]) == "none"
    assert not errors.lost.any() and all(np.isfinite(rms[n]).all() for n in cmp.ESTIMATORS if "bias" not in n)
    table = cmp.error_bar_table(cmp.error_bars(errors), errors.t, 4, "25 dB, ")
    assert "nan" not in table and "| 0.0 %" not in table
    ratio = next(line for line in table.splitlines() if "x − x̂: actual / predicted" in line)
    assert " at 0.5 s" not in ratio and ratio.split(" | ")[2] == "—", ratio  # the first instant with an estimate


def test_one_run_has_no_spread_to_compare(tmp_path, capsys):
    assert mc_main(["--runs", "1", "--noise-snr", "25", "--duration", "1.0", "--out", str(tmp_path / "m.rrd")]) == 0
    out = capsys.readouterr().out
    table = out[out.index("| predicted ±2σ") :]
    assert "0.000" not in table and table.count("| — |") == 5


def test_a_table_of_error_bars_left_out_says_why(tmp_path, capsys):
    """--identify with drops before the first estimate: their std is covered now, so the ±2σ table is
    there and no note; a table left out (no instant with a std in every run) says why in one line."""
    from types import SimpleNamespace

    from commands import call

    from accfb_mujoco.cli.mc import _say_why_no_bars

    argv = ["--runs", "4", "--identify", "--noise-snr", "25", "--duration", "1", "--drop-rate", "0.05"]
    code, out, err = call(mc_main, [*argv, "--out", str(tmp_path / "m.rrd")], capsys)
    assert code == 0 and "predicted ±2σ" in out
    assert not [line for line in err if "left out" in line], err
    _say_why_no_bars(SimpleNamespace(coverage={"x_err": np.zeros(3)}), None, Scenario(identify=True))
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "±2σ table and the coverage are left out" in err[0], err
