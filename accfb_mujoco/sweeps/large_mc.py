"""One very large Monte Carlo (``accfb-mc --scheduler``): its blocks of runs as tasks, memory bounded in N.

A block is run by :func:`~accfb_mujoco.simulation.montecarlo.run_block`, as ``accfb-mc`` runs its
blocks in one process, for every model: the slider's signals, or a chain's per cart
(``<joint>/<signal>``, RMS over the second half of the run), whose per-run figures become a count
(``unstable_runs``, exact) and a histogram (``tracking_end_abs_m``: the controlled cart's |x − x*|
at the end, its median from the histogram, its maximum exact).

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
sums in block order, over the runs that have a per-run RMS (eps "auto": a run without an
estimate in the RMS window has none; it is left out, not binned, and ``config["rms_runs"]``
counts the runs that have one when not all do). With error bars, each block also hands on its per-instant sums of the
predicted sigma, the error and its square, and its counts of runs inside ±2 sigma
(:meth:`~accfb_mujoco.numerics.statistics.StreamingStats.bars`), added in block order
(:func:`~accfb_mujoco.numerics.statistics.merge_bars`): the mean predicted ±2 sigma, the coverage and
the empirical / predicted ratio are the same bits as one process running the same blocks. Each
percentile carries the bound of its error (``band_error_bound``, ``rms_error_bound`` in the
configuration): the width of the bin that holds it. The results do
not depend on the number of workers or on where a block ran.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import fields, replace

import numpy as np

from ..numerics.statistics import (
    McResult,
    add_to_histogram,
    band_min_runs,
    bars_result,
    histogram_bands,
    merge_bars,
    merge_histograms,
    new_histograms,
)
from ..simulation.montecarlo import BLOCK_RUNS, ChainMcResult, blocks, model_runs, run_block  # as accfb-mc
from ..simulation.scenario import Scenario
from .engine import Engine
from .tasks import _plant

# the per-block figures that add up over blocks (each present in a block's configuration or not)
COUNTS = ("diverged_runs", "mujoco_warnings", "dropped_samples", "unstable_runs")
TRACKING_END = "tracking_end_abs_m"  # a chain's per-run |x − x*| of the controlled cart at the end (m)


def mc_block(scenario: Scenario, model: str | None, first: int, size: int, edges: dict | None) -> dict:
    """One task: runs ``first`` .. ``first + size - 1`` counted into histograms (edges given, or set here).

    Returns the instants ``t``, the histograms of the bands (``bands``), of the per-run RMS (``rms``,
    one row per signal) and of a chain's per-run figures (``final``: :data:`TRACKING_END`; empty for
    the slider), each without its edges when they were given, the value each signal's RMS is taken
    against (``true``), the error bars' sums and counts per instant (``bars``, None without error
    bars) and the block's configuration (its counts: :data:`COUNTS`).
    """
    from ..simulation import messages

    messages.install("accfb-mc")
    # runs first, first + 1, ... are the runs 0, 1, ... of the same scenario from seed + first (sigma
    # comes from the noise-free run: the same for every block)
    kind = model_runs(
        replace(scenario, seed=scenario.seed + first),
        size,
        model,
        histograms=True,
        edges=None if edges is None else edges["bands"],
    )
    config, _, _ = run_block(kind, _plant(model, size), 0, size)
    result = kind.result(config)
    config = result.config
    for key in ("band_error_bound", "band_method", "band_min_runs"):  # this block's: the driver sets the merged ones
        config.pop(key, None)
    bands = kind.stats.histograms()
    final = getattr(result, "final", None)  # a chain's per-run figures
    has = (
        result.rms_counts > 0
    )  # the runs with a per-run RMS (eps "auto": an estimate in the window); the others left out
    rms = {name: v[has] for name, v in result.rms.items()}
    per_run = {"rms": rms, "final": {} if final is None else {TRACKING_END: np.abs(final["tracking_end_m"])}}
    counted = {}
    for part, values in per_run.items():
        counted[part] = new_histograms(1, values)
        for name, v in values.items():
            if edges is not None:
                counted[part][name]["edges"][:] = edges[part][name]
            if v.size:  # none (no run with a figure): no counts; a first block's edges stay 0
                add_to_histogram(counted[part][name], np.array([0]), v[None, :], set_edges=edges is None)
    if edges is not None:  # the driver has them: hand on the counts only
        for part in (bands, counted["rms"], counted["final"]):
            for m in part.values():
                m["edges"] = None
    bars = kind.stats.bars()
    return {
        "t": result.t,
        "bands": bands,
        **counted,
        "rms_runs": int(has.sum()),
        "true": result.true,
        "bars": bars,
        "config": config,
    }


def run_split_monte_carlo(
    engine: Engine,
    scenario: Scenario,
    n_runs: int,
    model: str | None = None,
    block_runs: int = BLOCK_RUNS,
    progress: Callable[[float], None] | None = None,
) -> McResult:
    """N closed loops with seeds seed, seed + 1, ... as tasks of ``engine``: statistics in bounded memory.

    The same runs as :func:`~accfb_mujoco.simulation.montecarlo.run_monte_carlo`, on any model; the
    statistics as the module docstring says (a chain's: a
    :class:`~accfb_mujoco.simulation.montecarlo.ChainMcResult` without per-run arrays). ``progress``
    gets the fraction of blocks done.
    """
    parts = blocks(n_runs, block_runs)
    done = [0]

    def tick() -> None:
        done[0] += 1
        if progress is not None:
            progress(done[0] / len(parts))

    ((_, head),) = list(engine.unordered(mc_block, [(scenario, model, *parts[0], None)]))
    tick()
    merged = ("bands", "rms", "final")
    edges = {part: {k: m["edges"] for k, m in head[part].items()} for part in merged}
    totals = {part: head[part] for part in merged}
    bars = head["bars"]  # the error bars' sums and counts (None without), added in block order
    counts = {key: head["config"].get(key, 0) for key in COUNTS}
    rms_runs = head["rms_runs"]  # the runs with a per-run RMS, over the blocks
    shared = engine.share(edges)
    sums: dict[int, dict] = {}  # the sums of blocks that finished before an earlier one: added in block order
    following = 0
    calls = [(scenario, model, first, size, shared) for first, size in parts[1:]]
    for i, part in engine.unordered(mc_block, calls):
        for name in merged:
            merge_histograms(totals[name], part[name], sums=False)  # counts, minima, maxima: exact in any order
        sums[i] = {name: {k: m["sum"] for k, m in part[name].items()} for name in merged} | {"bars": part["bars"]}
        while following in sums:
            block = sums.pop(following)
            for name in merged:
                for k, total in totals[name].items():
                    total["sum"] += block[name][k]
            if bars is not None:
                merge_bars(bars, block["bars"])
            following += 1
        for key in COUNTS:
            counts[key] += part["config"].get(key, 0)
        rms_runs += part["rms_runs"]
        tick()
    t = head["t"]
    bands = {name: np.full((4, t.size), np.nan) for name in totals["bands"]}
    # eps "auto": an instant's bands over the runs with an estimate there, where enough have one
    need = band_min_runs(n_runs) if scenario.estimator.max_std is not None else None
    band_bounds = histogram_bands(totals["bands"], n_runs, bands, need)
    rows = {part: {name: np.full((4, 1), np.nan) for name in totals[part]} for part in ("rms", "final")}
    # over the runs that have a per-run RMS (NaN, no bound, when none has)
    rms_bounds = histogram_bands(totals["rms"], rms_runs, rows["rms"]) if rms_runs else {n: {} for n in rows["rms"]}
    final_bounds = histogram_bands(totals["final"], n_runs, rows["final"])
    summary = {n: (float(r[2, 0]), float(r[1, 0]), float(r[3, 0]), float(r[0, 0])) for n, r in rows["rms"].items()}
    config = dict(head["config"])
    config.update(
        n_runs=n_runs,
        seeds=[scenario.seed, scenario.seed + n_runs - 1],
        diverged_runs=counts["diverged_runs"],
        mujoco_warnings=counts["mujoco_warnings"],
        blocks_of_runs=len(parts),
        block_runs=max(size for _, size in parts),
        band_error_bound=band_bounds,
        rms_error_bound=rms_bounds,
        engine=engine.description,
        rms_summary={name: dict(zip(("median", "p5", "p95", "mean"), v, strict=True)) for name, v in summary.items()},
        band_method="histogram merged over blocks of runs run as tasks, edges from the first block's quantiles",
        rms_method="median, p5, p95 from a histogram of the per-run RMS (edges from the first block), mean exact",
    )
    if need is not None:
        config["band_min_runs"] = need
    if rms_runs < n_runs:  # eps "auto": the runs without an estimate in the RMS window have no figure
        config["rms_runs"] = rms_runs
    for key in COUNTS[2:]:  # a chain's
        if key in config:
            config[key] = counts[key]
    if TRACKING_END in totals["final"]:
        end, m = rows["final"][TRACKING_END], totals["final"][TRACKING_END]
        config[TRACKING_END] = {
            "median": float(end[2, 0]),
            "max": float(m["hi"][0]),
            "mean": float(end[0, 0]),
            "median_error_bound": final_bounds[TRACKING_END]["p50"],
        }
    result = McResult(t=t, bands=bands, rms=None, true=head["true"], config=config, rms_summary=summary)
    if bars is not None:
        result.predicted_std, result.coverage, result.empirical_std = bars_result(bars, n_runs, need)
        if need is not None:
            result.bar_runs = {name: acc["runs"].copy() for name, acc in bars.items()}
    if TRACKING_END in totals["final"]:  # a chain's
        return ChainMcResult(**{f.name: getattr(result, f.name) for f in fields(result)}, joints=_joints(bands))
    return result


def _joints(bands: dict) -> tuple[str, ...]:
    """A chain's joints, in the model's order, from its signals' names ``<joint>/<signal>``."""
    return tuple(dict.fromkeys(name.partition("/")[0] for name in bands))
