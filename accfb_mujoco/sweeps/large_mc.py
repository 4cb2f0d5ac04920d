"""One very large Monte Carlo (``accfb-mc --scheduler``): its blocks of runs as tasks, memory bounded in N.

The first block of runs runs first, alone, and sets the histograms' bin edges from its
quantiles: per instant for the bands over time, and for the per-run RMS of each signal, as
:class:`~accfb_mujoco.numerics.statistics.StreamingStats` does for blocks in one process. Every
other block counts its runs into histograms with those edges and hands on only them (about
15 MB for 2 s at 1 kHz, whatever the block's runs), never a per-run array. This process merges
each as it comes (:func:`~accfb_mujoco.numerics.statistics.merge_histograms`: counts, minima
and maxima are exact in any order) and adds the sums in block order, holding only the sums (a
hundred kB a block) of the blocks that finished before an earlier one; at most three tasks per
worker thread are out at a time, so its memory does not grow with the number of runs.

What comes out: the bands' mean from sums added in block order, their percentiles from the
merged histograms; the per-run RMS' median, p5 and p95 from their histograms, their mean from
sums in block order. Each percentile carries the bound of its error (``band_error_bound``,
``rms_error_bound`` in the configuration): the width of the bin that holds it. The results do
not depend on the number of workers or on where a block ran.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..numerics.statistics import (
    SIGNALS,
    McResult,
    StreamingStats,
    add_to_histogram,
    histogram_bands,
    merge_histograms,
    new_histograms,
)
from ..simulation.loop import run_batch
from ..simulation.montecarlo import BLOCK_RUNS, blocks  # as accfb-mc in one process
from ..simulation.scenario import Scenario, control_steps
from .engine import Engine
from .tasks import _plant, _sigma


def mc_block(scenario: Scenario, model: str | None, first: int, size: int, edges: dict | None) -> dict:
    """One task: runs ``first`` .. ``first + size - 1`` counted into histograms (edges given, or set here).

    Returns the instants ``t``, the histograms of the bands (``bands``) and of the per-run RMS
    (``rms``, one row per signal), each without its edges when they were given, and the run's
    configuration.
    """
    from dataclasses import replace

    from ..simulation import messages

    messages.install("accfb-mc")
    plant = _plant(model, size)
    p = plant.params
    _, n, _ = control_steps(scenario, p.timestep)
    x0 = p.x0 if scenario.x0 is None else scenario.x0
    xdot0 = p.xdot0 if scenario.xdot0 is None else scenario.xdot0
    stats = StreamingStats(size, n + 1, x0, xdot0, histograms=True, edges=None if edges is None else edges["bands"])
    sigma = _sigma(replace(scenario, seed=0), model)
    config = run_batch(plant, scenario, scenario.seed + first + np.arange(size), sigma, stats)
    bands = stats.histograms()
    per_run = stats.per_run_rms()
    rms = new_histograms(1)
    for name in SIGNALS:
        if edges is not None:
            rms[name]["edges"][:] = edges["rms"][name]
        add_to_histogram(rms[name], np.array([0]), per_run[name][None, :], set_edges=edges is None)
    if edges is not None:  # the driver has them: hand on the counts only
        for part in (bands, rms):
            for m in part.values():
                m["edges"] = None
    return {"t": stats.t, "bands": bands, "rms": rms, "config": config}


def run_split_monte_carlo(
    engine: Engine,
    scenario: Scenario,
    n_runs: int,
    model: str | None = None,
    block_runs: int = BLOCK_RUNS,
    progress: Callable[[float], None] | None = None,
) -> McResult:
    """N closed loops with seeds seed, seed + 1, ... as tasks of ``engine``: statistics in bounded memory.

    The same runs as :func:`~accfb_mujoco.simulation.montecarlo.run_monte_carlo`; the statistics
    as the module docstring says. ``progress`` gets the fraction of blocks done.
    """
    parts = blocks(n_runs, block_runs)
    done = [0]

    def tick() -> None:
        done[0] += 1
        if progress is not None:
            progress(done[0] / len(parts))

    ((_, head),) = list(engine.unordered(mc_block, [(scenario, model, *parts[0], None)]))
    tick()
    edges = {
        "bands": {k: m["edges"] for k, m in head["bands"].items()},
        "rms": {k: m["edges"] for k, m in head["rms"].items()},
    }
    bands_total, rms_total = head["bands"], head["rms"]
    diverged = head["config"]["diverged_runs"]
    warnings = head["config"].get("mujoco_warnings", 0)
    shared = engine.share(edges)
    sums: dict[int, dict] = {}  # the sums of blocks that finished before an earlier one: added in block order
    following = 0
    calls = [(scenario, model, first, size, shared) for first, size in parts[1:]]
    for i, part in engine.unordered(mc_block, calls):
        for total, histograms in ((bands_total, part["bands"]), (rms_total, part["rms"])):
            merge_histograms(total, histograms, sums=False)  # counts, minima, maxima: exact in any order
        sums[i] = {
            "bands": {k: m["sum"] for k, m in part["bands"].items()},
            "rms": {k: m["sum"] for k, m in part["rms"].items()},
        }
        while following in sums:
            block = sums.pop(following)
            for name in SIGNALS:
                bands_total[name]["sum"] += block["bands"][name]
                rms_total[name]["sum"] += block["rms"][name]
            following += 1
        diverged += part["config"]["diverged_runs"]
        warnings += part["config"].get("mujoco_warnings", 0)
        tick()
    t = head["t"]
    bands = {name: np.full((4, t.size), np.nan) for name in SIGNALS}
    band_bounds = histogram_bands(bands_total, n_runs, bands)
    rms_rows = {name: np.full((4, 1), np.nan) for name in SIGNALS}
    rms_bounds = histogram_bands(rms_total, n_runs, rms_rows)
    summary = {name: (float(r[2, 0]), float(r[1, 0]), float(r[3, 0]), float(r[0, 0])) for name, r in rms_rows.items()}
    config = dict(head["config"])
    config.update(
        n_runs=n_runs,
        seeds=[scenario.seed, scenario.seed + n_runs - 1],
        diverged_runs=diverged,
        mujoco_warnings=warnings,
        blocks_of_runs=len(parts),
        block_runs=max(size for _, size in parts),
        band_error_bound=band_bounds,
        rms_error_bound=rms_bounds,
        engine=engine.description,
        rms_summary={name: dict(zip(("median", "p5", "p95", "mean"), v, strict=True)) for name, v in summary.items()},
        band_method="histogram merged over blocks of runs run as tasks, edges from the first block's quantiles",
        rms_method="median, p5, p95 from a histogram of the per-run RMS (edges from the first block), mean exact",
    )
    p = head["config"]["plant"]
    x0 = p["x0"] if scenario.x0 is None else scenario.x0
    xdot0 = p["xdot0"] if scenario.xdot0 is None else scenario.xdot0
    return McResult(t=t, bands=bands, rms=None, true={"x0": x0, "xdot0": xdot0}, config=config, rms_summary=summary)
