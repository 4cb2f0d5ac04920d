"""Monte Carlo of a chain's closed loop: N runs in batched models of at most a block of runs each.

The chain's counterpart of :mod:`accfb_mujoco.simulation.montecarlo`, with the same conventions:
run k uses seed ``scenario.seed + k`` whatever the blocks (so it equals the single run with that
seed), each block of runs is one MuJoCo model holding that many copies of the mechanism, and
the statistics stream by (:class:`~accfb_mujoco.numerics.statistics.StreamingStats`): memory
grows with N + T, not N x T, unless every run is kept.

The signals (per cart) and the RMS interval (the second half of the run) are those of
:mod:`accfb_mujoco.numerics.chain_signals`.

Run:  accfb-mc --model models/chain2.xml
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..numerics.chain_signals import rms_window, step_signals, truths
from ..numerics.flatness import FlatTracking
from ..numerics.statistics import McResult, StreamingStats
from .chain_loop import ChainBlock, ChainPerStep, ChainRecorder, noise_sigma, run_chain_batch, samples
from .estimators import estimator_config
from .montecarlo import BLOCK_RUNS, blocks
from .plant import load_plant
from .scenario import Scenario
from .trace import Trace

STABLE_BOUND_M = 100.0  # a run whose any cart went further than this from the rail's origin is called unstable


@dataclass
class ChainMcResult(McResult):
    """:class:`~accfb_mujoco.numerics.statistics.McResult` of a chain, names ``<joint>/<signal>``, plus
    per-run figures: ``final["tracking_end_m"]`` the controlled cart's x − x* at the last instant
    (m), ``final["stable"]`` (bool) no diverged force and every cart within STABLE_BOUND_M, each (n_runs,).
    """

    final: dict[str, np.ndarray] | None = None
    joints: tuple[str, ...] = ()


def run_chain_monte_carlo(
    scenario: Scenario,
    n_runs: int,
    model,
    keep_runs: bool = False,
    progress=None,
    block_runs: int = BLOCK_RUNS,
) -> tuple[ChainMcResult, list[Trace] | None]:
    """N closed loops of the chain in ``model`` with seeds seed, seed + 1, ...: streamed statistics,
    per-run figures (and every run's trace if asked).

    The runs are simulated in blocks of at most ``block_runs``; with more than one block the
    percentile bands are merged as :mod:`accfb_mujoco.numerics.statistics` describes (the per-run
    RMS and figures and the mean stay exact). sigma comes from the scenario's noise-free run, so
    that a block of seeds run alone (``scenario.seed`` its first) gives the same per-run figures
    as within a larger Monte Carlo: a sweep may split its seeds into blocks.
    """
    if not (isinstance(n_runs, (int, np.integer)) and n_runs >= 1):
        raise ValueError(f"n_runs must be a whole number >= 1, got {n_runs}")
    single = load_plant(model)
    cfg = estimator_config(single, scenario)
    scenario = replace(scenario, eps=cfg.eps, t_max=cfg.t_max, windows=cfg.windows)  # chosen once, for every block
    sigma = noise_sigma(single, scenario)
    joints = single.params.joint_names
    c = len(joints)
    x0 = single.params.initial_state
    n_samples = samples(single, scenario)
    window = rms_window(scenario.duration)
    stats = StreamingStats(
        n_runs, n_samples, signals=truths(joints, x0), extract=lambda st: step_signals(st, joints), rms_window=window
    )
    final = {"tracking_end_m": np.full(n_runs, np.nan), "stable": np.ones(n_runs, dtype=bool)}
    traces: list[Trace] | None = [] if keep_runs else None
    config: dict = {}
    diverged = warnings = 0
    dropped: list[int] = []
    ci = FlatTracking(single.system.A, single.system.B).controlled_index
    parts = blocks(n_runs, block_runs)
    for b, (first, size) in enumerate(parts):
        plant = single if size == 1 else load_plant(model, n_runs=size)
        stats.start_block(first, size)
        keeper = ChainRecorder(size, n_samples, single.system.n, single.system.p) if keep_runs else None
        runs = slice(first, first + size)

        observer = _Observer(stats, keeper, final, runs, n_samples, c, ci)
        seeds = scenario.seed + first + np.arange(size)
        part = None if progress is None else (lambda f, b=b: progress((b + f) / len(parts)))
        config = run_chain_batch(plant, scenario, seeds, sigma, observer, part)
        diverged += config["diverged_runs"]
        warnings += config["mujoco_warnings"]
        dropped += config["dropped_samples"]
        if keeper is not None:
            t = np.arange(n_samples) * config["control_period_s"]
            for r, s in enumerate(seeds):
                run_config = dict(config, seeds=[int(s)])
                traces.append(keeper.trace(t, single, run_config, [{"seed": int(s)}], slice(r, r + 1)))
        del plant
    config.update(
        n_runs=n_runs,
        seeds=[scenario.seed, scenario.seed + n_runs - 1],
        diverged_runs=diverged,
        mujoco_warnings=warnings,
        dropped_samples=int(np.sum(dropped)),
        blocks_of_runs=len(parts),
        block_runs=max(size for _, size in parts),
        rms_window_s=list(window),
        unstable_runs=int(np.sum(~final["stable"])),
    )
    base = stats.result(config)
    result = ChainMcResult(
        t=base.t, bands=base.bands, rms=base.rms, true=base.true, config=base.config, final=final, joints=tuple(joints)
    )
    return result, traces


class _Observer:
    """One block of runs' block observer: the statistics (per step), the kept traces, and the per-run figures."""

    def __init__(
        self,
        stats: StreamingStats,
        keeper: ChainRecorder | None,
        final: dict,
        runs: slice,
        n_samples: int,
        c: int,
        ci: int,
    ) -> None:
        self.per_step, self.keeper, self.final = ChainPerStep(stats), keeper, final
        self.runs, self.n_samples, self.c, self.ci = runs, n_samples, c, ci

    def take_block(self, block: ChainBlock) -> None:
        self.per_step.take_block(block)
        if self.keeper is not None:
            self.keeper.take_block(block)
        x, u = block["x"], block["u"]
        inside = np.all(np.abs(x[:, :, : self.c]) < STABLE_BOUND_M, axis=(0, 2))
        self.final["stable"][self.runs] &= inside & np.all(np.isfinite(u), axis=0)
        if block.k0 + block.t.size == self.n_samples:  # the block that ends the runs
            self.final["tracking_end_m"][self.runs] = x[-1][:, self.ci] - block.ref["x_ref"][-1][self.ci]
