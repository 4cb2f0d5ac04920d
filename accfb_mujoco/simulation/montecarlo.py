"""Monte Carlo of the closed loop: N runs in one batched model, statistics streamed as it runs."""

from __future__ import annotations

import numpy as np

from ..numerics.statistics import McResult, StreamingStats
from .loop import TraceRecorder, noise_sigma, run_batch
from .plant import load_plant
from .scenario import Scenario, control_steps


def run_monte_carlo(
    scenario: Scenario, n_runs: int, model: str | None = None, keep_runs: bool = False, progress=None
) -> tuple[McResult, list | None]:
    """N closed loops with seeds seed, seed + 1, ...: streamed statistics (and every trace if asked)."""
    single = load_plant(model)
    sigma = noise_sigma(single, scenario)
    plant = single if n_runs == 1 else load_plant(model, n_sliders=n_runs)
    p = plant.params
    _, n, _ = control_steps(scenario, p.timestep)
    x0 = p.x0 if scenario.x0 is None else scenario.x0
    xdot0 = p.xdot0 if scenario.xdot0 is None else scenario.xdot0
    stats = StreamingStats(n_runs, n + 1, x0, xdot0)
    keeper = TraceRecorder(n_runs, n + 1) if keep_runs else None

    def on_step(step) -> None:
        stats(step)
        if keeper is not None:
            keeper(step)

    seeds = scenario.seed + np.arange(n_runs)
    config = run_batch(plant, scenario, seeds, sigma, on_step, progress)
    config.update(n_runs=n_runs, seeds=[int(seeds[0]), int(seeds[-1])])
    result = stats.result(config)
    traces = None
    if keeper is not None:
        traces = [keeper.trace(j, result.t, x0, xdot0, dict(config, seed=int(s))) for j, s in enumerate(seeds)]
    return result, traces
