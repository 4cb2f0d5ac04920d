"""The tasks of a sweep: a block of one setting's runs as one batch, and the exact summary of a setting.

A task is a setting and a block of its runs: runs ``first`` to ``first + size - 1`` use seeds
``seed + first``, ..., exactly as ``accfb-mc`` numbers them, and are simulated together in one
batched model. It returns each run's figures (:data:`FIGURES`): the RMS over the RMS window of
every signal of :data:`~accfb_mujoco.numerics.statistics.SIGNALS`, and whether the run diverged.
Run k's figures are those of the single run with its seed, bit for bit, whatever block it is
in, so :func:`summarise`, which takes the blocks in seed order and computes the median, p5, p95
and mean of the whole setting with numpy, gives the same bits however the runs were split and
wherever they ran. A setting's runs are bounded (``MAX_RUNS`` of the command), so keeping its
per-run figures until it is summarised costs at most 7 x 8 bytes per run, on one worker.

Each kind of model has its block runner (:data:`RUNNERS`), looked up by :func:`model_kind`: a
slider today. Another kind is one more entry, a function of (scenario, model, first, size) that
returns the block's :data:`FIGURES`. Chains of carts have a batched runner
(:func:`accfb_mujoco.simulation.montecarlo.run_monte_carlo` runs them), but not yet that
function: their runs take ``Scenario.for_chain`` (eps and t_max chosen by conditioning, 6 s),
their figures are per cart and their RMS is over the second half of the run, so their entry must
first say which cart's figures a setting reports and refuse the fields a chain does not honour.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from ..numerics.metrics import in_rms_window
from ..numerics.statistics import SIGNALS, RunRms, block_signals
from ..simulation import messages
from ..simulation.loop import noise_sigma, run_batch
from ..simulation.montecarlo import BLOCK_RUNS  # a model of at most BLOCK_RUNS runs, as accfb-mc
from ..simulation.plant import ModelError, Plant, load_plant
from ..simulation.scenario import Scenario, control_steps

DIVERGED = "diverged (1 = yes)"
# figure name with unit -> signal; a run's figures, in this order, then DIVERGED
FIGURES = {f"{name} RMS ({unit})": name for name, (_, unit) in SIGNALS.items()} | {DIVERGED: None}
STATISTICS = ("median", "p5", "p95", "mean")
# CPU seconds per run and control instant of a batched run with the recommended estimator, measured by
# scripts/bench.py (about 1.7 µs per slider-step): what sizes the blocks
SECONDS_PER_RUN_SAMPLE = 1.7e-6
TASK_SECONDS = 1.5  # a task's aim: long enough that scheduling (a few ms a task) stays small


def model_kind(path: str | os.PathLike | None) -> str:
    """ "slider" for a plant of one cart with one accelerometer (``Plant.scalar``), "chain" for any other.

    A model that is refused is called "slider": the slider path gives its one-line refusal (the
    same model checks for every model; the file is compiled once, see ``plant.compiled_model``).
    """
    try:
        return "slider" if load_plant(path).scalar else "chain"
    except ModelError:
        return "slider"


def runner_for(kind: str, path) -> Callable:
    """The block runner of a kind of model, or :class:`ModelError` saying that sweeps cannot run it."""
    try:
        return RUNNERS[kind]
    except KeyError:
        raise ModelError(
            f"{path}: a {kind} model: sweeps run single-slider models (a {kind}'s runs have other figures, per "
            "cart; accfb-mc --model runs one setting of it)"
        ) from None


def block_runs(scenario: Scenario, timestep: float, runs: int) -> int:
    """Runs per task for a setting: about :data:`TASK_SECONDS` of work, at most :data:`BLOCK_RUNS` and ``runs``."""
    _, n, _ = control_steps(scenario, timestep)
    per_run = SECONDS_PER_RUN_SAMPLE * (n + 1) * max(1.0, scenario.windows / 2)  # the presets use 2 windows
    return int(min(runs, BLOCK_RUNS, max(1, np.ceil(TASK_SECONDS / per_run))))


@functools.lru_cache(maxsize=8)
def _single(model: str | None) -> Plant:
    return load_plant(model)


@functools.lru_cache(maxsize=256)
def _sigma(scenario: Scenario, model: str | None) -> float:
    return noise_sigma(_single(model), scenario)


_batch: dict = {}  # the last batched plant, by (model, size): blocks of a setting share one size


def _plant(model: str | None, size: int) -> Plant:
    if size == 1:
        return _single(model)
    key = (model, size)
    if key not in _batch:
        _batch.clear()  # one at a time: a model of 1000 sliders holds about 150 MB
        _batch[key] = load_plant(model, n_runs=size)
    return _batch[key]


def slider_block(scenario: Scenario, model: str | None, first: int, size: int) -> np.ndarray:
    """The figures of runs ``first`` .. ``first + size - 1`` of a slider setting: (len(FIGURES), size)."""
    messages.install("accfb-sweep")  # MuJoCo's warnings as lines on the worker's stderr, never a file
    plant = _plant(model, size)
    p = plant.params
    _, n, _ = control_steps(scenario, p.timestep)
    sigma = _sigma(replace(scenario, seed=0), model)  # the noise-free run that sets sigma has no seed
    x0 = p.x0 if scenario.x0 is None else scenario.x0
    xdot0 = p.xdot0 if scenario.xdot0 is None else scenario.xdot0
    figures = _Figures(RunRms(size, x0, xdot0), n + 1, size)
    run_batch(plant, scenario, scenario.seed + first + np.arange(size), sigma, figures)
    per_signal = figures.rms.result()
    return np.stack([per_signal[name] for name in SIGNALS] + [figures.diverged])


class _Figures:
    """A block's observer of the loop: each run's RMS (the same sums as step by step), which runs diverged."""

    def __init__(self, rms: RunRms, n_samples: int, n_runs: int) -> None:
        self.rms, self.n_samples = rms, n_samples
        self.diverged = np.zeros(n_runs)

    def take_block(self, block) -> None:
        self.rms.add_rows(block_signals(block), np.flatnonzero(in_rms_window(block.t) & block.valid))
        if block.k0 + block.t.size == self.n_samples:  # the last instant
            self.diverged[:] = np.isnan(block["u"][-1])  # a diverged run's force reads NaN from then on


RUNNERS: dict[str, Callable] = {"slider": slider_block}  # model kind -> block runner


def run_block(scenario: Scenario, model: str | None, first: int, size: int) -> np.ndarray:
    """One task: the block's figures, by the runner of the model's kind."""
    return runner_for(model_kind(model), model)(scenario, model, first, size)


def summarise(*parts: np.ndarray) -> dict:
    """A setting's statistics from its blocks in seed order: per figure (median, p5, p95, mean), and runs.

    numpy's median, percentiles (linear interpolation) and mean of the whole setting's per-run
    figures: exact, and the same bits as ``accfb-mc``'s table of the same runs.
    """
    runs = np.concatenate(parts, axis=1)
    stats = {}
    for i, figure in enumerate(FIGURES):
        r = runs[i]
        stats[figure] = (
            float(np.median(r)),
            float(np.percentile(r, 5)),
            float(np.percentile(r, 95)),
            float(np.mean(r)),
        )
    return {"runs": int(runs.shape[1]), "figures": stats}
