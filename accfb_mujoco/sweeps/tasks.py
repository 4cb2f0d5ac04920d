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
slider's (:func:`slider_block`) and a chain's (:func:`chain_block`). A chain's runs are those of
``accfb-mc --model``: the general estimator with eps and t_max chosen by conditioning
(:func:`chain_scenario` makes them explicit before the settings run, 6 s unless a duration is
given), RMS over the second half of the run, and its figures are per cart (:func:`chain_figures`):
``<joint>/<signal> RMS (<unit>)`` for each joint of the model in order, then :data:`DIVERGED` (a run
that is not stable: a diverged force or a cart past 100 m). The slider's figures are
:data:`FIGURES`, unchanged.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from ..numerics.general_estimator import choose_config
from ..numerics.general_slider import GENERAL
from ..numerics.metrics import in_rms_window
from ..numerics.statistics import SIGNALS, RunRms, block_has_estimate, block_signals
from ..simulation import messages
from ..simulation.loop import noise_sigma, run_batch
from ..simulation.loop import samples as chain_samples
from ..simulation.montecarlo import BLOCK_RUNS, run_monte_carlo  # a model of at most BLOCK_RUNS runs, as accfb-mc
from ..simulation.plant import ModelError, Plant, load_plant
from ..simulation.scenario import CHAIN_DURATION, Scenario, SettingError, control_steps

DIVERGED = "diverged (1 = yes)"
# figure name with unit -> signal; a run's figures, in this order, then DIVERGED
FIGURES = {f"{name} RMS ({unit})": name for name, (_, unit) in SIGNALS.items()} | {DIVERGED: None}
STATISTICS = ("median", "p5", "p95", "mean")
RMS_FIGURES = {f: name for f, name in FIGURES.items() if name is not None}  # the RMS figures, also per cart
# the Scenario fields a chain's setting honours (as accfb-mc --model): any other is refused
CHAIN_FIELDS = ("duration", "noise_snr_db", "noise_std", "accel_bias", "drop_rate", "seed")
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


def chain_figures(joints) -> dict[str, str | None]:
    """A chain's figures: ``<joint>/<figure>`` -> its signal ``<joint>/<signal>``, joints in order, then DIVERGED."""
    return {f"{j}/{figure}": f"{j}/{name}" for j in joints for figure, name in RMS_FIGURES.items()} | {DIVERGED: None}


def figures_of(model: str | None) -> dict[str, str | None]:
    """The figures of a model's settings, in their order: :data:`FIGURES`, or a chain's :func:`chain_figures`."""
    plant = _single(model)
    return FIGURES if plant.scalar else chain_figures(plant.params.joint_names)


def known_figure(figure: str) -> bool:
    """A figure some model's sweep computes: the slider's, or ``<joint>/<RMS figure>`` of a chain."""
    return figure in FIGURES or figure.partition("/")[2] in RMS_FIGURES


def complete(figures) -> bool:
    """Whether a setting's figures are every one of its model's (the slider's, or a chain's of its joints)."""
    names = set(figures)
    joints = dict.fromkeys(f.partition("/")[0] for f in figures if f not in FIGURES)
    return names == set(FIGURES) or (bool(joints) and names == set(chain_figures(joints)))


def chain_scenario(sc: Scenario, model: str | None) -> Scenario:
    """A chain's setting made explicit: eps, t_max and windows chosen by conditioning (as accfb-mc --model),
    or :class:`SettingError` naming the field (a control grid the model refuses, a duration not above eps)."""
    _, _, h = control_steps(sc, _single(model).params.timestep)
    cfg = _conditioned(model, h, bool(sc.accel_bias))
    if sc.estimator.max_std is not None:  # eps "auto": t_max and the windows conditioned, eps the guard
        return replace(sc, t_max=cfg.t_max, windows=cfg.windows)
    if not sc.duration > cfg.eps:
        raise SettingError(
            "duration", f"duration must exceed eps = {cfg.eps:g} s (chosen by conditioning), got {sc.duration:g}"
        )
    return replace(sc, eps=cfg.eps, t_max=cfg.t_max, windows=cfg.windows)


@functools.lru_cache(maxsize=64)
def _conditioned(model: str | None, h: float, bias: bool):
    """accfb-mc --model's choice of eps and t_max (``choose_config``: its fallback for a nearly unobservable plant
    too), once per model, control period and bias."""
    return choose_config(_single(model).system, h, bias=bias)[0]


def chain_fields(base: dict) -> dict:
    """The Scenario fields of a chain's settings from the command's (``duration`` None: the chains' 6 s)."""
    fields = {k: base[k] for k in CHAIN_FIELDS if k in base}
    if fields.get("duration") is None:
        fields["duration"] = CHAIN_DURATION
    if base.get("max_std") is not None:  # eps "auto" (its max_std): eps by the variance, t_max by conditioning
        return fields | {"equations": GENERAL, "eps": "auto", "max_std": base["max_std"], "t_max": None}
    return fields | {"equations": GENERAL, "eps": None, "t_max": None}


def block_runs(scenario: Scenario, timestep: float, runs: int, model: str | None = None) -> int:
    """Runs per task for a setting: about :data:`TASK_SECONDS` of work, at most :data:`BLOCK_RUNS` and ``runs``.

    A chain's run costs its carts' steps (at most twice the slider's per cart-step, scripts/bench.py).
    """
    if model is not None and not _single(model).scalar:
        plant = _single(model)
        per_run = 2 * SECONDS_PER_RUN_SAMPLE * chain_samples(plant, scenario) * plant.system.c
        return int(min(runs, BLOCK_RUNS, max(1, np.ceil(TASK_SECONDS / per_run))))
    _, n, _ = control_steps(scenario, timestep)
    per_run = SECONDS_PER_RUN_SAMPLE * (n + 1) * max(1.0, scenario.windows / 2)  # the presets use 2 windows
    return int(min(runs, BLOCK_RUNS, max(1, np.ceil(TASK_SECONDS / per_run))))


@functools.lru_cache(maxsize=8)
def _single(model: str | None) -> Plant:
    return load_plant(model)


@functools.lru_cache(maxsize=256)
def _sigma(scenario: Scenario, model: str | None) -> np.ndarray:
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
    gated = scenario.estimator.max_std is not None  # eps "auto": per run, the instants with an estimate
    figures = _Figures(RunRms(size, x0, xdot0, gated=gated), n + 1, size)
    run_batch(plant, scenario, scenario.seed + first + np.arange(size), sigma, figures)
    per_signal = figures.rms.result()
    return np.stack([per_signal[name] for name in SIGNALS] + [figures.diverged])


class _Figures:
    """A block's observer of the loop: each run's RMS (the same sums as step by step), which runs diverged."""

    def __init__(self, rms: RunRms, n_samples: int, n_runs: int) -> None:
        self.rms, self.n_samples = rms, n_samples
        self.diverged = np.zeros(n_runs)

    def take_block(self, block) -> None:
        at = np.flatnonzero(in_rms_window(block.t) & block.valid)
        has = block_has_estimate(block, at) if self.rms.gated else None  # eps "auto": the gate's, per run
        self.rms.add_rows(block_signals(block), at, has=has)
        if block.k0 + block.t.size == self.n_samples:  # the last instant
            self.diverged[:] = np.isnan(block["u"][-1])  # a diverged run's force reads NaN from then on


def chain_block(scenario: Scenario, model: str | None, first: int, size: int) -> np.ndarray:
    """The figures of runs ``first`` .. ``first + size - 1`` of a chain setting: (len(chain_figures), size).

    The runs of :func:`~accfb_mujoco.simulation.montecarlo.run_monte_carlo` with seeds ``seed + first``, ...
    (its sigma comes from the noise-free run, so they equal those runs of the whole Monte Carlo).
    """
    messages.install("accfb-sweep")
    result, _ = run_monte_carlo(replace(scenario, seed=scenario.seed + first), size, model, block_runs=size)
    rms = [result.rms[name] for name in chain_figures(result.joints).values() if name is not None]
    return np.stack([*rms, (~result.final["stable"]).astype(float)])


RUNNERS: dict[str, Callable] = {"slider": slider_block, "chain": chain_block}  # model kind -> block runner


def run_block(scenario: Scenario, model: str | None, first: int, size: int) -> np.ndarray:
    """One task: the block's figures, by the runner of the model's kind."""
    return runner_for(model_kind(model), model)(scenario, model, first, size)


def summarise(*parts: np.ndarray, figures=None) -> dict:
    """A setting's statistics from its blocks in seed order: per figure (median, p5, p95, mean), and runs.

    numpy's median, percentiles (linear interpolation) and mean of the whole setting's per-run
    figures: exact, and the same bits as ``accfb-mc``'s table of the same runs. ``figures`` names the
    parts' rows: :data:`FIGURES` (a slider's, the default) or a chain's (:func:`figures_of`).

    A run without a figure (NaN, and not diverged: with eps "auto", no estimate in the RMS window)
    is left out of that figure's statistics; NaN when no run has one. A diverged run's figure
    counts, whatever it is (inf or NaN), as in ``accfb-mc``'s table. Such runs are counted under
    ``"no_estimate"`` (only when there are some; the results file keeps it in its column).
    """
    runs = np.concatenate(parts, axis=1)
    names = list(FIGURES if figures is None else figures)
    diverged = runs[names.index(DIVERGED)] != 0.0 if DIVERGED in names else np.zeros(runs.shape[1], dtype=bool)
    stats = {}
    for i, figure in enumerate(names):
        r = runs[i]
        keep = diverged | ~np.isnan(r)
        if not keep.all():
            r = r[keep]
        if r.size == 0:
            stats[figure] = (np.nan,) * 4
            continue
        stats[figure] = (
            float(np.median(r)),
            float(np.percentile(r, 5)),
            float(np.percentile(r, 95)),
            float(np.mean(r)),
        )
    out = {"runs": int(runs.shape[1]), "figures": stats}
    first = next((i for i, name in enumerate(names) if name != DIVERGED), None)
    missing = 0 if first is None else int((~diverged & np.isnan(runs[first])).sum())
    if missing:
        out["no_estimate"] = missing
    return out
