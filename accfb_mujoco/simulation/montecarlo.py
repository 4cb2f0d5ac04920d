"""Monte Carlo of the closed loop: N runs in batched models of at most a block of runs each, statistics streamed.

Each block of runs is one MuJoCo model holding that many sliders. A model's memory grows faster
than its number of sliders (MjData's arena: about 150 kB per slider at 1000 sliders, 210 kB at
5000, measured), so 100 000 runs are simulated as 100 blocks of 1000 rather than as one model of
21 GB. Run k uses seed ``seed + k`` whatever the blocks, and equals the single run with that seed.
"""

from __future__ import annotations

import numpy as np

from ..numerics.statistics import McResult, StreamingStats
from .loop import TraceRecorder, noise_sigma, run_batch
from .plant import load_plant
from .scenario import Scenario, control_steps

BLOCK_RUNS = 1000  # runs per batched model (see the module docstring)
IDENTIFIED = ("mass", "damping", "stiffness")  # per run, with scenario.identify: the final identification


def blocks(n_runs: int, block_runs: int = BLOCK_RUNS) -> list[tuple[int, int]]:
    """(first run, number of runs) of each block: as even as possible, none larger than ``block_runs``."""
    count = -(-n_runs // block_runs)
    sizes = [n_runs // count + (1 if i < n_runs % count else 0) for i in range(count)]
    return [(sum(sizes[:i]), size) for i, size in enumerate(sizes)]


def run_monte_carlo(
    scenario: Scenario,
    n_runs: int,
    model: str | None = None,
    keep_runs: bool = False,
    progress=None,
    block_runs: int = BLOCK_RUNS,
) -> tuple[McResult, list | None]:
    """N closed loops with seeds seed, seed + 1, ...: streamed statistics (and every trace if asked).

    The runs are simulated in blocks of at most ``block_runs``; with more than one block the
    percentile bands are merged as :mod:`accfb_mujoco.numerics.statistics` describes (the RMS and
    the mean stay exact).
    """
    single = load_plant(model)
    sigma = noise_sigma(single, scenario)
    p = single.params
    _, n, _ = control_steps(scenario, p.timestep)
    x0 = p.x0 if scenario.x0 is None else scenario.x0
    xdot0 = p.xdot0 if scenario.xdot0 is None else scenario.xdot0
    stats = StreamingStats(n_runs, n + 1, x0, xdot0)
    traces = [] if keep_runs else None
    config: dict = {}
    diverged = excited = 0
    parts = blocks(n_runs, block_runs)
    # each run's final identification (identify only): three (n_runs,) arrays, filled block by block
    final = {name: np.full(n_runs, np.nan) for name in IDENTIFIED} if scenario.identify else None
    for b, (first, size) in enumerate(parts):
        plant = single if size == 1 else load_plant(model, n_runs=size)
        stats.start_block(first, size)
        keeper = TraceRecorder(size, n + 1) if keep_runs else None
        observer = _Observer(stats, keeper, final, first, size, n + 1)
        seeds = scenario.seed + first + np.arange(size)
        part = None if progress is None else (lambda f, b=b: progress((b + f) / len(parts)))
        config = run_batch(plant, scenario, seeds, sigma, observer, part)
        diverged += config["diverged_runs"]
        excited += config.get("identification", {}).get("excited_runs", 0)
        del plant
        if keeper is not None:
            t = np.arange(n + 1) * config["control_period_s"]
            traces += keeper.trace(t, x0, xdot0, config, [{"seed": int(s)} for s in seeds]).views()
    config.update(
        n_runs=n_runs,
        seeds=[scenario.seed, scenario.seed + n_runs - 1],
        diverged_runs=diverged,
        blocks_of_runs=len(parts),
        block_runs=max(size for _, size in parts),
    )
    if "identification" in config:
        config["identification"] = dict(config["identification"], excited_runs=excited)
    result = stats.result(config)
    result.identification = final
    return result, traces


class _Observer:
    """One block of runs' observer: the statistics, the kept traces, and each run's final identification."""

    def __init__(
        self,
        stats: StreamingStats,
        keeper: TraceRecorder | None,
        final: dict | None,
        first: int,
        size: int,
        n_samples: int,
    ) -> None:
        self.stats, self.keeper, self.final = stats, keeper, final
        self.runs, self.n_samples = slice(first, first + size), n_samples

    def take_block(self, block) -> None:
        self.stats.take_block(block)
        if self.keeper is not None:
            self.keeper.take_block(block)
        last = block.k0 + block.t.size == self.n_samples  # the block that ends the runs
        if self.final is not None and last and block.identified[-1]:
            for name in IDENTIFIED:
                self.final[name][self.runs] = block[f"id_{name}"][-1]
