"""Monte Carlo of the closed loop, for every model: N runs in batched models of at most a block of runs each.

Each block of runs is one MuJoCo model holding that many copies of the plant. A model's memory
grows faster than its number of copies (MjData's arena: about 150 kB per slider at 1000 sliders,
210 kB at 5000, measured), so 100 000 runs are simulated as 100 blocks of 1000 rather than as one
model of 21 GB. Run k uses seed ``seed + k`` whatever the blocks, and equals the single run with
that seed. The statistics stream by (:class:`~accfb_mujoco.numerics.statistics.StreamingStats`):
memory grows with N + T, not N x T, unless every run is kept.

What differs between models is what a run measures (:class:`_Slider`, :class:`_Chain`): the
slider's signals of :data:`~accfb_mujoco.numerics.statistics.SIGNALS` with the RMS over
``metrics.RMS_WINDOW`` (and its identification); a chain's, per cart, of
:mod:`accfb_mujoco.numerics.chain_signals` with the RMS over the second half of the run, and
per-run figures (the controlled cart's tracking error at the end, stability).

Run:  accfb-mc --runs 100;  accfb-mc --model chain2 --runs 20
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

from ..numerics.chain_signals import rms_window, truths
from ..numerics.flatness import FlatTracking
from ..numerics.statistics import McResult, StreamingStats
from . import loop
from .estimators import estimator_config
from .plant import Plant, load_plant
from .scenario import Scenario, control_steps
from .trace import CartView, Trace

BLOCK_RUNS = 1000  # runs per batched model (see the module docstring)
IDENTIFIED = ("mass", "damping", "stiffness")  # per run, with scenario.identify: the final identification
STABLE_BOUND_M = 100.0  # a chain's run whose any cart went further than this from the rail's origin is unstable


@dataclass
class ChainMcResult(McResult):
    """:class:`~accfb_mujoco.numerics.statistics.McResult` of a chain, names ``<joint>/<signal>``, plus
    per-run figures: ``final["tracking_end_m"]`` the controlled cart's x − x* at the last instant
    (m), ``final["stable"]`` (bool) no diverged force and every cart within STABLE_BOUND_M, each (n_runs,).
    """

    final: dict[str, np.ndarray] | None = None
    joints: tuple[str, ...] = ()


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
    """N closed loops with seeds seed, seed + 1, ...: streamed statistics (and every run if asked).

    One loop for every model (:func:`~accfb_mujoco.simulation.loop.run_batch`); the model decides
    what a run measures (``Plant.scalar``: the slider's signals; any other chain: every cart's,
    returning a :class:`ChainMcResult`). The runs are simulated in blocks of at most ``block_runs``; with more
    than one block the percentile bands are merged as :mod:`accfb_mujoco.numerics.statistics`
    describes (the RMS, the per-run figures and the mean stay exact). sigma comes from the
    scenario's noise-free run, so a block of seeds run alone (``scenario.seed`` its first) gives
    the same per-run figures as within a larger Monte Carlo: a sweep may split its seeds into
    blocks. Kept runs are the slider's :class:`~accfb_mujoco.simulation.trace.CartView` s, a
    chain's one-run :class:`~accfb_mujoco.simulation.trace.Trace` s.
    """
    if not (isinstance(n_runs, (int, np.integer)) and n_runs >= 1):
        raise ValueError(f"n_runs must be a whole number >= 1, got {n_runs}")
    kind = model_runs(scenario, n_runs, model)
    single = kind.single
    traces: list | None = [] if keep_runs else None
    config: dict = {}
    parts = blocks(n_runs, block_runs)
    for b, (first, size) in enumerate(parts):
        plant = single if size == 1 else load_plant(model, n_runs=size)
        part = None if progress is None else (lambda f, b=b: progress((b + f) / len(parts)))
        config, observer, seeds = run_block(kind, plant, first, size, keep_runs, part)
        del plant
        if keep_runs:
            traces += kind.kept(observer.keeper, config, seeds)
    config.update(
        n_runs=n_runs,
        seeds=[scenario.seed, scenario.seed + n_runs - 1],
        blocks_of_runs=len(parts),
        block_runs=max(size for _, size in parts),
    )
    return kind.result(config), traces


def model_runs(scenario: Scenario, n_runs: int, model: str | None = None, **stats) -> _Slider | _Chain:
    """The runs of :func:`run_monte_carlo` on ``model``: the slider's or a chain's; ``stats`` are passed to
    their :class:`~accfb_mujoco.numerics.statistics.StreamingStats` (``sweeps.large_mc``: histograms)."""
    single = load_plant(model)
    return (_Slider if single.scalar else _Chain)(single, scenario, n_runs, **stats)


def run_block(kind: _Slider | _Chain, plant: Plant, first: int, size: int, keep_runs: bool = False, progress=None):
    """Runs ``first`` .. ``first + size - 1`` of ``kind`` on ``plant`` (a model of ``size`` runs), into
    ``kind``'s statistics: the loop's configuration, the block's observer and its seeds."""
    kind.stats.start_block(first, size)
    observer = kind.observer(first, size, keep_runs)
    seeds = kind.scenario.seed + first + np.arange(size)
    config = kind.run(plant, seeds, observer, progress)
    kind.add(config)
    return config, observer, seeds


class _Slider:
    """The slider's runs: its loop, signals and identification."""

    def __init__(self, single: Plant, scenario: Scenario, n_runs: int, **stats) -> None:
        self.single, self.scenario = single, scenario
        self.sigma = loop.noise_sigma(single, scenario)
        p = single.params
        _, n, _ = control_steps(scenario, p.timestep)
        self.n_samples = n + 1
        self.x0 = p.x0 if scenario.x0 is None else scenario.x0
        self.xdot0 = p.xdot0 if scenario.xdot0 is None else scenario.xdot0
        gated = scenario.estimator.max_std is not None  # eps "auto": a run has an estimate where the gate used it
        self.stats = StreamingStats(n_runs, n + 1, self.x0, self.xdot0, gated=gated, **stats)
        self.diverged = self.excited = 0
        self.auto_warnings: list[str] = []  # eps auto: each block's line for its runs that never reached max_std
        # each run's final identification (identify only): three (n_runs,) arrays, filled block by block
        self.final = {name: np.full(n_runs, np.nan) for name in IDENTIFIED} if scenario.identify else None

    def observer(self, first: int, size: int, keep_runs: bool) -> _SliderObserver:
        keeper = loop.TraceRecorder(size, self.n_samples) if keep_runs else None
        return _SliderObserver(self.stats, keeper, self.final, first, size, self.n_samples)

    def run(self, plant: Plant, seeds, observer, progress) -> dict:
        return loop.run_batch(plant, self.scenario, seeds, self.sigma, observer, progress)

    def add(self, config: dict) -> None:
        self.diverged += config["diverged_runs"]
        self.excited += config.get("identification", {}).get("excited_runs", 0)
        if config.get("eps_auto_warning"):  # eps auto: runs of this block never reached max_std
            self.auto_warnings.append(config["eps_auto_warning"])

    def kept(self, keeper: loop.TraceRecorder, config: dict, seeds) -> list[CartView]:
        t = np.arange(self.n_samples) * config["control_period_s"]
        return keeper.trace(t, self.x0, self.xdot0, config, [{"seed": int(s)} for s in seeds]).views()

    def result(self, config: dict) -> McResult:
        config["diverged_runs"] = self.diverged
        config.pop("eps_auto_warning", None)  # the last block's: replaced by every block's
        notes = self.auto_warnings
        if notes:
            more = f" (the first of {len(notes)} blocks of runs with such runs; run numbers within the block)"
            config["eps_auto_warning"] = notes[0] + (more if len(notes) > 1 else "")
        if "identification" in config:
            config["identification"] = dict(config["identification"], excited_runs=self.excited)
        result = self.stats.result(config)
        result.identification = self.final
        return result


class _SliderObserver:
    """One block of runs' observer: the statistics, the kept traces, and each run's final identification."""

    def __init__(
        self,
        stats: StreamingStats,
        keeper: loop.TraceRecorder | None,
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


class _Chain:
    """A chain's runs: its loop, per-cart signals over the second half of the run, per-run figures."""

    def __init__(self, single: Plant, scenario: Scenario, n_runs: int, **stats) -> None:
        self.single = single
        cfg = estimator_config(single, scenario)
        # chosen once, for every block
        self.scenario = scenario = replace(scenario, eps=cfg.eps, t_max=cfg.t_max, windows=cfg.windows)
        self.sigma = loop.noise_sigma(single, scenario)
        self.joints = joints = single.params.joint_names
        self.n_samples = loop.samples(single, scenario)
        self.window = rms_window(scenario.duration)
        self.stats = StreamingStats(
            n_runs,
            self.n_samples,
            signals=truths(joints, single.params.initial_state),
            joints=joints,
            rms_window=self.window,
            gated=scenario.estimator.max_std is not None,  # eps "auto": per run, where the gate used its estimate
            **stats,
        )
        self.final = {"tracking_end_m": np.full(n_runs, np.nan), "stable": np.ones(n_runs, dtype=bool)}
        self.controlled = FlatTracking(single.system.A, single.system.B).controlled_index
        self.x0 = loop.initial_state(single, scenario)  # (positions, velocities) of the carts
        self.diverged = self.warnings = 0
        self.dropped: list[int] = []

    def observer(self, first: int, size: int, keep_runs: bool) -> _ChainObserver:
        system = self.single.system
        keeper = loop.TraceRecorder(size, self.n_samples) if keep_runs else None
        runs = slice(first, first + size)
        return _ChainObserver(self.stats, keeper, self.final, runs, self.n_samples, system.c, self.controlled)

    def run(self, plant: Plant, seeds, observer, progress) -> dict:
        return loop.run_batch(plant, self.scenario, seeds, self.sigma, observer, progress)

    def add(self, config: dict) -> None:
        self.diverged += config["diverged_runs"]
        self.warnings += config["mujoco_warnings"]
        self.dropped += config["dropped_samples"]

    def kept(self, keeper: loop.TraceRecorder, config: dict, seeds) -> list[Trace]:
        t = np.arange(self.n_samples) * config["control_period_s"]
        return [
            keeper.trace(t, *self.x0, dict(config, seeds=[int(s)]), [{"seed": int(s)}], slice(r, r + 1))
            for r, s in enumerate(seeds)
        ]

    def result(self, config: dict) -> ChainMcResult:
        config.update(
            diverged_runs=self.diverged,
            mujoco_warnings=self.warnings,
            dropped_samples=int(np.sum(self.dropped)),
            rms_window_s=list(self.window),
            unstable_runs=int(np.sum(~self.final["stable"])),
        )
        base = self.stats.result(config)
        # every field of the statistics' result (none dropped by a hand-written list), and the chain's own
        return ChainMcResult(
            **{f.name: getattr(base, f.name) for f in fields(base)}, final=self.final, joints=tuple(self.joints)
        )


class _ChainObserver:
    """One block of a chain's runs' block observer: the statistics (per step), the kept traces, and the
    per-run figures."""

    def __init__(
        self,
        stats: StreamingStats,
        keeper: loop.TraceRecorder | None,
        final: dict,
        runs: slice,
        n_samples: int,
        c: int,
        ci: int,
    ) -> None:
        self.stats, self.keeper, self.final = stats, keeper, final
        self.runs, self.n_samples, self.c, self.ci = runs, n_samples, c, ci

    def take_block(self, block: loop.StepBlock) -> None:
        self.stats.take_block(block)
        if self.keeper is not None:
            self.keeper.take_block(block)
        x, u = block["x"], block["u"]  # (B, R, c), (B, R)
        inside = np.all(np.abs(x) < STABLE_BOUND_M, axis=(0, 2))
        self.final["stable"][self.runs] &= inside & np.all(np.isfinite(u), axis=0)
        if block.k0 + block.t.size == self.n_samples:  # the block that ends the runs
            self.final["tracking_end_m"][self.runs] = x[-1][:, self.ci] - block.ref["x"][-1][self.ci]
