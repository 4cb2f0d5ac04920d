"""accfb-mc's large path (``sweeps.large_mc``: blocks of runs as tasks, histograms merged) on a chain.

The same blocks as ``run_monte_carlo`` in one process, through the same block function: the bands
are the same bits as the one-process merge, the counts add up exactly, the per-run RMS' mean is the
sum of each block's sum in block order, and the percentiles from histograms lie within their bound.
"""

from __future__ import annotations

import numpy as np
import pytest

from accfb_mujoco import recording
from accfb_mujoco.model_files import model_file
from accfb_mujoco.numerics.chain_signals import rms_table
from accfb_mujoco.numerics.general_slider import GENERAL
from accfb_mujoco.recording import chain_montecarlo
from accfb_mujoco.simulation.montecarlo import ChainMcResult, blocks, run_monte_carlo
from accfb_mujoco.simulation.scenario import Scenario
from accfb_mujoco.sweeps import engine as engine_mod
from accfb_mujoco.sweeps.large_mc import TRACKING_END, run_split_monte_carlo

pytestmark = pytest.mark.xdist_group("dask")
RUNS, BLOCK = 5, 2  # three blocks: 2, 2, 1 runs
CHAIN2 = model_file("chain2")
SC = Scenario(noise_snr_db=25.0, seed=3, duration=1.5, equations=GENERAL, eps=None, t_max=None)


@pytest.fixture(scope="module")
def here():
    return run_monte_carlo(SC, RUNS, CHAIN2, block_runs=BLOCK)[0]


@pytest.fixture(scope="module")
def split(dask_cluster):
    from distributed import Client

    with Client(dask_cluster.scheduler_address, set_as_default=False) as client:
        return run_split_monte_carlo(engine_mod.Engine(client), SC, RUNS, CHAIN2, block_runs=BLOCK)


def test_a_chain_split_over_processes_is_the_one_process_merge(here, split):
    assert isinstance(split, ChainMcResult) and split.joints == here.joints == ("slide1", "slide2")
    assert split.rms is None and split.final is None
    assert list(split.bands) == list(here.bands)
    for name, band in here.bands.items():
        np.testing.assert_array_equal(split.bands[name], band, err_msg=name)  # the same bits
    for key in ("diverged_runs", "mujoco_warnings", "dropped_samples", "unstable_runs", "rms_window_s"):
        assert split.config[key] == here.config[key], key
    assert split.config["n_runs"] == RUNS and split.config["blocks_of_runs"] == 3
    parts = blocks(RUNS, BLOCK)
    for name, exact in here.rms.items():
        median, p5, p95, mean = split.rms_summary[name]
        in_order = 0.0
        for first, size in parts:  # each block's sum, added in block order
            in_order += exact[first : first + size].sum()
        assert mean == in_order / RUNS, name
        bound = split.config["rms_error_bound"][name]
        assert abs(median - np.median(exact)) <= bound["p50"], name
        assert abs(p95 - np.percentile(exact, 95)) <= bound["p95"], name
        assert split.true[name] == here.true[name]
    end, exact_end = split.config[TRACKING_END], np.abs(here.final["tracking_end_m"])
    assert end["max"] == np.max(exact_end)  # a histogram's maximum is tracked exactly
    assert abs(end["median"] - np.median(exact_end)) <= end["median_error_bound"]


def test_it_does_not_depend_on_where_the_blocks_ran(split):
    alone = run_split_monte_carlo(engine_mod.Engine(), SC, RUNS, CHAIN2, block_runs=BLOCK)
    for name, band in split.bands.items():
        np.testing.assert_array_equal(alone.bands[name], band, err_msg=name)
    assert alone.rms_summary == split.rms_summary and alone.config[TRACKING_END] == split.config[TRACKING_END]


def test_its_table_and_recording_hold_the_statistics_without_per_run_arrays(here, split, tmp_path):
    table = rms_table(split, "general, 25 dB")
    assert f"stable runs: {RUNS} of {RUNS}" in table and "| slide2: position estimation error" in table
    exact = rms_table(here, "general, 25 dB").splitlines()
    assert table.splitlines()[:2] == exact[:2] and len(table.splitlines()) == len(exact)
    out = chain_montecarlo.write(split, tmp_path / "split.rrd", table)
    paths = set(recording.load(out).series)
    assert "mc/slide2/x_err/p50" in paths and "mc/slide1/x0_hat/true" in paths
    assert not any(p.startswith(("rms", "per_run")) for p in paths)
    layout = recording.blueprint_layout(out)
    (tabs,) = [c for c in layout["containers"].values() if c["kind"] == 1]
    names = {c["name"] for c in layout["containers"].values()} | {v["name"] for v in layout["views"].values()}
    assert len(tabs["contents"]) == 3 and "Per-run RMS" not in names  # the bands, the coverage, the table
    assert {"Table", "Coverage of ±2σ"} <= names


def test_the_memory_of_a_split_chain_monte_carlo_does_not_grow_with_the_runs(monkeypatch):
    from accfb_mujoco.simulation import budget
    from accfb_mujoco.simulation.plant import load_plant

    plant = load_plant(CHAIN2)
    n, p, samples = plant.system.n, plant.system.p, 6001
    seen = []
    monkeypatch.setattr(budget, "check", lambda need, gib, what, reduce: seen.append((need, what, reduce)))
    for runs in (4, 1000, 10**6, 10**9):
        budget.check_memory_split_chain_mc(runs, samples, n, p, 0, None, workers=2)
    needs = [need for need, _, _ in seen]
    assert needs[0] < needs[1] == needs[2] == needs[3]  # blocks of at most 1000 runs, whatever N
    assert seen[3][1] == "blocks of 1,000 runs of 6,001 control instants" and "--workers" in seen[3][2]
    monkeypatch.undo()
    with pytest.raises(budget.MemoryBudgetError, match="blocks of 1,000 runs"):
        budget.check_memory_split_chain_mc(10**9, samples, n, p, 0, 0.05, workers=2)
    budget.check_memory_split_chain_mc(10**9, samples, n, p, 0, 64.0, workers=2)  # fits 64 GiB


def former_slider_block(scenario, model, first, size, edges):
    """sweeps.large_mc.mc_block before it ran every model: run_batch into StreamingStats, for the slider only."""
    from dataclasses import replace

    from accfb_mujoco.numerics.statistics import SIGNALS, StreamingStats, add_to_histogram, new_histograms
    from accfb_mujoco.simulation.loop import run_batch
    from accfb_mujoco.simulation.scenario import control_steps
    from accfb_mujoco.sweeps.tasks import _plant, _sigma

    plant = _plant(model, size)
    p = plant.params
    _, n, _ = control_steps(scenario, p.timestep)
    x0 = p.x0 if scenario.x0 is None else scenario.x0
    xdot0 = p.xdot0 if scenario.xdot0 is None else scenario.xdot0
    stats = StreamingStats(size, n + 1, x0, xdot0, histograms=True, edges=None if edges is None else edges["bands"])
    sigma = _sigma(replace(scenario, seed=0), model)
    config = run_batch(plant, scenario, scenario.seed + first + np.arange(size), sigma, stats)
    bands, per_run = stats.histograms(), stats.per_run_rms()
    rms = new_histograms(1)
    for name in SIGNALS:
        if edges is not None:
            rms[name]["edges"][:] = edges["rms"][name]
        add_to_histogram(rms[name], np.array([0]), per_run[name][None, :], set_edges=edges is None)
    if edges is not None:
        for part in (bands, rms):
            for m in part.values():
                m["edges"] = None
    return {"t": stats.t, "bands": bands, "rms": rms, "config": config}


def test_the_sliders_blocks_are_what_they_were():
    """Each task of the slider's large path hands on what it did before it ran every model: the same
    histograms (sums, minima, maxima, edges, counts), t and configuration, keys in the same order (a
    later block's scenario now has its own first seed; the driver reads the first block's only)."""
    import json

    from accfb_mujoco.sweeps.large_mc import mc_block

    sc = Scenario(noise_snr_db=25.0, seed=4, duration=0.6, equations="integral-bias", accel_bias=0.1, drop_rate=0.01)
    head = mc_block(sc, None, 0, 3, None)
    before = former_slider_block(sc, None, 0, 3, None)
    edges = {part: {k: m["edges"] for k, m in head[part].items()} for part in ("bands", "rms")}
    later = mc_block(sc, None, 3, 3, edges), former_slider_block(sc, None, 3, 3, edges)
    later[1]["config"]["scenario"]["seed"] += 3  # a block's configuration names its own first seed now
    for now, was in ((head, before), later):
        assert now["t"].tobytes() == was["t"].tobytes() and now["final"] == {}
        for part in ("bands", "rms"):
            assert list(now[part]) == list(was[part])
            for name, m in was[part].items():
                for key, value in m.items():
                    mine = now[part][name][key]
                    assert (mine is None and value is None) or mine.tobytes() == value.tobytes(), (part, name, key)
        assert json.dumps(now["config"]) == json.dumps(was["config"])


def test_accfb_mc_runs_a_chain_on_a_scheduler(dask_cluster, tmp_path, capsys):
    from accfb_mujoco.cli.mc import mc_main

    common = ["--model", "chain2", "--runs", "3", "--duration", "1.5", "--seed", "3"]
    assert mc_main([*common, "--scheduler", dask_cluster.scheduler_address, "--out", str(tmp_path / "s.rrd")]) == 0
    assert mc_main([*common, "--out", str(tmp_path / "one.rrd")]) == 0
    split, one = recording.load(tmp_path / "s.rrd").series, recording.load(tmp_path / "one.rrd").series
    bands = [p for p in one if p.startswith("mc/") and p.endswith("/mean")]
    assert bands and all(p in split for p in bands)
    for p in bands:
        np.testing.assert_array_equal(split[p][1], one[p][1], err_msg=p)  # the same bits, wherever the blocks ran
    assert "stable runs: 3 of 3" in capsys.readouterr().out
