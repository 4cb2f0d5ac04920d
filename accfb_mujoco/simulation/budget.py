"""A memory budget, checked before anything large is allocated.

Every command estimates the memory its run will allocate (traces, batched models, statistics,
the estimator's tables, the recording encoded in memory) from the sizes of the run, before it
allocates any of it, and refuses a run over the budget with one line that says how much it needs
and what to reduce. The default budget is :data:`DEFAULT_FRACTION` of the memory available when
the command starts (``MemAvailable`` in /proc/meminfo); ``--memory-budget GIB`` sets another.

The per-item costs below were measured on this code (peak resident memory of the command, as
the size of the run was varied) and rounded up; the estimate is meant to err on the high side.
"""

from __future__ import annotations

import math

GIB = 2**30
DEFAULT_FRACTION = 0.5  # of MemAvailable: leaves room for the interpreter, the OS and other programs
FALLBACK_AVAILABLE = 4 * GIB  # when /proc/meminfo cannot be read
MAX_GIB = 2.0**33  # a budget above this (8 EiB, past any machine's memory) is taken as this

# accfb-sim, per control instant of one run: the trace, its series, the 3D scene and the encoded
# recording. Measured: 3.2 kB from 2 to 20 s of run, 2.5 kB from 20 to 60 s.
SIM_BYTES_PER_SAMPLE = 4_000
# one slider of a batched MuJoCo model (MjModel + MjData, whose arena dominates). Measured, resident
# after compiling: 148 kB per slider at 1000 sliders, 211 kB at 5000; peak while compiling 206, 223 kB.
SLIDER_BYTES = 250_000
# per run of a batch besides MuJoCo: the estimator's windows and the arrays of one step
RUN_STATE_BYTES = 4_000
# the estimator's tables, per window age (its own measurement: about 1.2 kB), and the most it keeps
TABLE_ENTRY_BYTES = 1_500
TABLE_MAX_ENTRIES = 20_000
# one kept run (accfb-mc --keep-runs), per instant: the recorder's 15 float columns and a copy per trace
KEPT_BYTES_PER_SAMPLE = 300
# one worker process of a local Dask cluster and its nanny: measured 64 MiB resident each, idle, after the
# fork server's imports (Dask, numpy, MuJoCo); rounded up for what a task leaves allocated
WORKER_PROCESS_BYTES = 200_000_000
# one scalar point of a recording, encoded in memory before it is written (the file holds about 16 B)
FILE_BYTES_PER_POINT = 48
# the noise-free run that sets sigma: a Python list of floats and its array
CLEAN_BYTES_PER_SAMPLE = 64
# one estimation window: its object, and per run its moments (Y, V: up to 6 float64 each) and state; from
# the arrays' shapes. The estimator also lists its windows (8 B each) from the start.
WINDOW_BYTES = 2_000
WINDOW_RUN_BYTES = 200
# accfb-compare: seven estimators (the self-tuning one too), three errors each, (runs, instants) of float64
COMPARE_BYTES_PER_RUN_SAMPLE = 7 * 3 * 8
# identification (--identify, and accfb-compare's self-tuning column), per run of a batch: the identifier's
# state with the bias unknown (normal equations, the error's recursion and its 16 rows, the noise level's
# regression), its temporaries while folding and solving, and the self-tuning estimator's windows: measured
# (tracemalloc) at a peak of 40 kB per run over 400 runs of the bias set; rounded up
IDENTIFY_RUN_BYTES = 48_000
# the self-tuning estimator's tables per window age (selftuning._Tables: the three pieces of [P | Q] in
# (a, b), up to 8 x 19 each with the bias set, the step's weights, and the dicts), the most it keeps,
# and the ages it makes ahead of the one in use (a block)
IDENTIFY_TABLE_ENTRY_BYTES = 4_500
IDENTIFY_TABLE_MAX_ENTRIES = 20_000
IDENTIFY_TABLE_AHEAD = 128
# and its plans (selftuning.SelfTuningEstimator._plan): per run, P^-1 Q at PLAN_AGES = 16 ages, 8 x 16 with
# the bias set, for each of two windows in the cross-fade; and, whatever the batch, the temporaries of
# PLAN_RUNS = 64 runs' [P | Q] (8 x 24) while they are solved; rounded up
IDENTIFY_PLAN_RUN_BYTES = 34_000
IDENTIFY_PLAN_BYTES = 5_000_000
# accfb-sim --identify (and a kept run), per instant: the trace's four float and one bool identification
# columns, and up to nine more recorded series (m, c, k, the bias: estimate and true; excited)
IDENTIFY_BYTES_PER_SAMPLE = 40 + 9 * FILE_BYTES_PER_POINT
# accfb-mc --identify: each run's final m, c, k, recorded on the timeline run
IDENTIFY_POINTS_PER_RUN = 3


class MemoryBudgetError(ValueError):
    """A run would need more memory than the budget allows."""


def available_bytes() -> int | None:
    """MemAvailable from /proc/meminfo in bytes, or None where it cannot be read."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def budget_bytes(gib: float | None = None) -> tuple[int, str]:
    """(budget in bytes, where it comes from) for ``--memory-budget GIB`` or its default."""
    if gib is not None:
        if not (math.isfinite(gib) and gib > 0):
            raise MemoryBudgetError(f"--memory-budget must be a positive number of GiB, got {gib}")
        return int(min(gib, MAX_GIB) * GIB), "--memory-budget"  # 1e308 GiB is "no limit", not an overflow
    available = available_bytes()
    if available is None:
        assumed = f"{DEFAULT_FRACTION:.0%} of an assumed {human(FALLBACK_AVAILABLE)}"
        return int(DEFAULT_FRACTION * FALLBACK_AVAILABLE), assumed
    return int(DEFAULT_FRACTION * available), f"{DEFAULT_FRACTION:.0%} of the {human(available)} available"


def human(n: float) -> str:
    """Bytes as a short text: 1.5 GiB, 320 MiB, 12 kiB."""
    for unit, size in (("TiB", 2**40), ("GiB", GIB), ("MiB", 2**20), ("kiB", 2**10)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{int(n)} B"


def table_bytes(t_max: float, period: float, sets: int = 1) -> int:
    """The estimator's per-age tables: one entry per window age up to t_max, at most TABLE_MAX_ENTRIES per set."""
    ages = min(t_max / period + 2, TABLE_MAX_ENTRIES)
    return int(sets * ages * TABLE_ENTRY_BYTES)


def window_bytes(windows: int, samples: int, n_runs: int) -> int:
    """The estimator's windows: listed from the start, each started at a sample (so at most one per sample)."""
    return int(8 * windows + min(windows, samples) * (WINDOW_BYTES + n_runs * WINDOW_RUN_BYTES))


def identify_bytes(n_runs: int, t_max: float, period: float) -> int:
    """The identification of ``n_runs`` runs at once: each run's state and the self-tuning estimator's tables."""
    ages = min(t_max / period + 2 + IDENTIFY_TABLE_AHEAD, IDENTIFY_TABLE_MAX_ENTRIES)
    return int(
        n_runs * (IDENTIFY_RUN_BYTES + IDENTIFY_PLAN_RUN_BYTES)
        + ages * IDENTIFY_TABLE_ENTRY_BYTES
        + IDENTIFY_PLAN_BYTES
    )


def sim_bytes(samples: int, t_max: float, period: float, windows: int = 2, identify: bool = False) -> int:
    """One accfb-sim run of ``samples`` control instants (``identify``: with the self-tuning estimator)."""
    need = samples * (SIM_BYTES_PER_SAMPLE + CLEAN_BYTES_PER_SAMPLE) + window_bytes(windows, samples, 1)
    if identify:
        need += samples * IDENTIFY_BYTES_PER_SAMPLE + identify_bytes(1, t_max, period)
    return int(need) + table_bytes(t_max, period)


def mc_bytes(
    n_runs: int,
    samples: int,
    t_max: float,
    period: float,
    block_runs: int,
    keep_runs: bool = False,
    windows: int = 2,
    identify: bool = False,
) -> int:
    """One Monte Carlo of ``n_runs`` runs in blocks of ``block_runs``, ``samples`` instants each."""
    from ..numerics.statistics import SIGNALS, StreamingStats

    block = min(n_runs, block_runs)
    need = block * (SLIDER_BYTES + RUN_STATE_BYTES) + StreamingStats.bytes_needed(n_runs, samples, block_runs)
    need += window_bytes(windows, samples, block)
    need += samples * CLEAN_BYTES_PER_SAMPLE + table_bytes(t_max, period)
    points = len(SIGNALS) * (5 * samples + n_runs)  # bands (4 rows and a truth line) and per-run RMS
    if keep_runs:
        need += n_runs * samples * KEPT_BYTES_PER_SAMPLE
        points += n_runs * samples
    if identify:
        need += identify_bytes(block, t_max, period) + n_runs * IDENTIFY_POINTS_PER_RUN * 8
        points += n_runs * IDENTIFY_POINTS_PER_RUN
        if keep_runs:
            need += n_runs * samples * IDENTIFY_BYTES_PER_SAMPLE
    return int(need + points * FILE_BYTES_PER_POINT)


def sweep_task_bytes(block: int, samples: int, t_max: float, period: float, windows: int = 2) -> int:
    """One task of accfb-sweep: a batch of ``block`` runs keeping only each run's figures (no bands, no file)."""
    need = block * (SLIDER_BYTES + RUN_STATE_BYTES) + window_bytes(windows, samples, block)
    need += samples * (CLEAN_BYTES_PER_SAMPLE + 5 * 8)  # sigma's noise-free run; the time and reference arrays
    return int(need + table_bytes(t_max, period))


def compare_bytes(seeds: int, samples: int, t_max: float, period: float, windows: int = 2) -> int:
    """accfb-compare: the metrics table's noisy row runs ``seeds`` runs in one batch; the recorded run is one."""
    batch = seeds * (SLIDER_BYTES + 6 * RUN_STATE_BYTES + samples * COMPARE_BYTES_PER_RUN_SAMPLE)
    batch += 2 * window_bytes(windows, samples, seeds)  # two algebraic estimators
    batch += identify_bytes(seeds, t_max, period)  # and the self-tuning one
    single = samples * (COMPARE_BYTES_PER_RUN_SAMPLE + 21 * FILE_BYTES_PER_POINT + CLEAN_BYTES_PER_SAMPLE)
    single += identify_bytes(1, t_max, period)
    return int(max(batch, single) + table_bytes(t_max, period, sets=2))


def check(need: int, gib: float | None, what: str, reduce: str) -> None:
    """Raise :class:`MemoryBudgetError` if ``need`` bytes exceed the budget (``--memory-budget GIB`` or the default)."""
    budget, source = budget_bytes(gib)
    if need > budget:
        raise MemoryBudgetError(
            f"{what} would need about {human(need)} of memory, over the budget of {human(budget)} ({source}); "
            f"{reduce}, or raise --memory-budget GIB if the memory is there"
        )


# The general path (chains of carts; the slider with --equations general).
# One copy of a chain in a batched model: measured resident 265 kB (chain2) and 305 kB (chain3) per
# copy at 200 copies, 233 and 268 kB at 1000; this allows 200 kB + 60 kB per cart.
CHAIN_COPY_BYTES = 200_000
CHAIN_CART_BYTES = 60_000
# The general estimator's tables, per window age: 16 B times the entries of its per-age matrices
# (general_table_bytes). Measured peaks while building them: 373 B (slider), 1.3 kB (chain2),
# 2.7 kB (chain3), 3.6 kB (chain3 with bias states); this rule gives 496 B, 1.8, 3.5 and 5.0 kB.
GENERAL_TABLE_BYTES_PER_ENTRY = 16


def general_table_bytes(
    states: int, positions: int, outputs: int, t_max: float, period: float, probe: bool = True
) -> int:
    """The general estimator's per-age tables, up to age t_max at the sample period, for a plant of
    ``states`` states (with any bias states), ``positions`` positions and ``outputs`` accelerometers
    (m = n polynomial weights per output); with ``probe``, plus the probe that chose eps (8 s)."""
    ns, na, p = states, states + positions, outputs
    mq = ns * p
    entries = na * ns + mq * ns + mq * mq + ns * mq + na * mq + na + mq * p + p * ns
    ages = t_max / period + 2 + (8.0 / period + 2 if probe else 0)
    return int(GENERAL_TABLE_BYTES_PER_ENTRY * entries * ages)


def chain_run_bytes(n: int, p: int) -> int:
    """Floats kept per instant by one run's full trace (ChainRecorder): x, estimates, integrals,
    samples, force and bias, in bytes."""
    c = n // 2
    return 8 * (3 * n + 2 * c + 3 * p + 1)


def chain_points(c: int, p: int) -> int:
    """Scalar series of one chain run's recording, per instant: 12 per cart, 2 per accelerometer, the
    reference and the force."""
    return 12 * c + 2 * p + 2


# accfb-sim on a chain, per scalar point of its recording per instant: the series, the 3D scene and the
# encoded recording. Measured (peak resident, 20 to 60 s of run, 25 dB): 3.5 kB per instant for chain2
# (28 points), 5.1 kB for chain3 (40 points): about 130 B per point.
CHAIN_SIM_BYTES_PER_POINT = 150


def chain_sim_bytes(samples: int, n: int, p: int, windows: int, tables: int) -> int:
    """One accfb-sim run of a chain: its trace, the series and scene of its recording, encoded in memory."""
    c = n // 2
    per_sample = chain_run_bytes(n, p) + chain_points(c, p) * CHAIN_SIM_BYTES_PER_POINT
    return int(samples * per_sample + window_bytes(windows, samples, 1) + tables)


def chain_mc_bytes(
    n_runs: int, samples: int, n: int, p: int, block_runs: int, tables: int, keep_runs: bool = False
) -> int:
    """accfb-mc on a chain: one batched block of copies, the streamed statistics, the recording."""
    from ..numerics.statistics import StreamingStats

    c = n // 2
    block = min(n_runs, block_runs)
    signals = 6 * c
    need = block * (CHAIN_COPY_BYTES + c * CHAIN_CART_BYTES + c * RUN_STATE_BYTES)
    need += StreamingStats.bytes_needed(n_runs, samples, block_runs, n_signals=signals) + tables
    points = signals * (7 * samples + 1 + 2 * n_runs) + 4 * n_runs  # bands, zigzag, truth; per-run RMS, figures
    if keep_runs:
        need += n_runs * samples * 2 * chain_run_bytes(n, p)  # the recorder's block and the kept copies
        points += n_runs * samples * c
    return int(need + points * FILE_BYTES_PER_POINT)


# The checks of each command, from its scenario and the model's timestep (the commands call them
# before anything runs; their messages name the options to change).
def _grid(sc, timestep: float) -> tuple[int, float]:
    from .scenario import control_steps

    _, n, period = control_steps(sc, timestep)
    return n + 1, period


def _general_tables(sc, period: float) -> int:
    """With --equations general, the general estimator's tables (every age up to t_max: no cap)."""
    from ..numerics.general_slider import GENERAL

    return general_table_bytes(2, 1, 1, sc.t_max, period, probe=False) if sc.equations == GENERAL else 0


def check_memory_sim(scenarios, timestep: float, gib: float | None) -> None:
    """accfb-sim: each run (they run one after the other) must fit the memory"""

    for sc in scenarios:
        samples, period = _grid(sc, timestep)
        need = sim_bytes(samples, sc.t_max, period, sc.windows, identify=sc.identify)
        need += _general_tables(sc, period)
        reduce = f"shorten --duration or lengthen --control-period ({period:g} s)"
        if window_bytes(sc.windows, samples, 1) > need / 2:
            reduce = f"use fewer --windows ({sc.windows:,})"
        check(need, gib, f"a run of {samples:,} control instants", reduce)


def check_memory_mc(sc, n_runs: int, timestep: float, gib: float | None, keep_runs=False, parallel: int = 1) -> None:
    """accfb-mc / accfb-sweep: ``parallel`` Monte Carlos of ``n_runs`` at once must fit the memory"""
    from .montecarlo import BLOCK_RUNS

    samples, period = _grid(sc, timestep)
    identify = getattr(sc, "identify", False)
    need = mc_bytes(n_runs, samples, sc.t_max, period, BLOCK_RUNS, keep_runs, sc.windows, identify=identify)
    need = parallel * (need + _general_tables(sc, period))
    what = f"{n_runs:,} runs of {samples:,} control instants" + (f", {parallel} at a time" if parallel > 1 else "")
    reduce = "use fewer --runs or a shorter --duration" + (", or drop --keep-runs" if keep_runs else "")
    check(need, gib, what, reduce + (", or fewer --workers" if parallel > 1 else ""))


def check_memory_split_mc(sc, timestep: float, gib: float | None, workers: int, n_runs: int | None = None) -> None:
    """accfb-mc --scheduler: this process' histograms (the totals, the edges, the block being merged) and, on
    a local cluster, ``workers`` blocks of runs at once must fit the memory budget.

    A block holds ``BLOCK_RUNS`` runs, or all ``n_runs`` when there are fewer (one block)."""
    from ..numerics.statistics import StreamingStats
    from .montecarlo import BLOCK_RUNS  # accfb-mc --scheduler runs blocks of this size too (sweeps.large_mc)

    block = BLOCK_RUNS if n_runs is None else max(1, min(BLOCK_RUNS, int(n_runs)))
    samples, period = _grid(sc, timestep)
    histograms = StreamingStats.bytes_needed(2 * block, samples, block)  # one block's, merged
    driver = 3 * histograms
    per_worker = WORKER_PROCESS_BYTES + mc_bytes(block, samples, sc.t_max, period, block, windows=sc.windows)
    need = driver + workers * per_worker
    check(
        need,
        gib,
        f"blocks of {block:,} runs of {samples:,} control instants",
        "use a shorter --duration or fewer --workers",
    )


def check_memory_split_chain_mc(
    n_runs: int, samples: int, n: int, p: int, tables: int, gib: float | None, workers: int
) -> None:
    """accfb-mc --scheduler on a chain (state dimension ``n``, ``p`` accelerometers): this process' histograms
    of the 6 c signals (the totals, the edges, the block being merged) and its recording of the bands, and on
    a local cluster ``workers`` blocks of runs at once (:func:`chain_mc_bytes` of a block, ``tables`` its
    estimator's tables), must fit the memory budget. A block holds ``BLOCK_RUNS`` runs, or all ``n_runs``."""
    from ..numerics.statistics import StreamingStats
    from .montecarlo import BLOCK_RUNS  # the blocks of sweeps.large_mc

    block = max(1, min(BLOCK_RUNS, int(n_runs)))
    signals = 6 * (n // 2)
    histograms = StreamingStats.bytes_needed(2 * block, samples, block, n_signals=signals)  # one block's, merged
    driver = 3 * histograms + signals * 7 * samples * FILE_BYTES_PER_POINT  # and the bands' recording
    per_worker = WORKER_PROCESS_BYTES + chain_mc_bytes(block, samples, n, p, block, tables)
    check(
        driver + workers * per_worker,
        gib,
        f"blocks of {block:,} runs of {samples:,} control instants",
        "use a shorter --duration or fewer --workers",
    )


def check_memory_sweep(sc, block: int, timestep: float, gib: float | None, parallel: int = 1, workers: int = 0) -> None:
    """accfb-sweep: ``parallel`` tasks of ``block`` runs at once on this machine, and ``workers`` local worker
    processes, must fit the memory"""

    samples, period = _grid(sc, timestep)
    need = parallel * sweep_task_bytes(block, samples, sc.t_max, period, sc.windows)
    if workers:  # a local cluster: its worker processes (and their nannies) are on this machine too
        need += workers * WORKER_PROCESS_BYTES
    what = f"tasks of {block:,} runs of {samples:,} control instants, {parallel} at a time"
    check(need, gib, what, "use a smaller --runs-per-task, a shorter --duration or fewer --workers")


def check_memory_compare(sc, seeds: int, timestep: float, gib: float | None) -> None:
    """accfb-compare: the metrics table's batch of ``seeds`` runs must fit the memory"""

    samples, period = _grid(sc, timestep)
    check(
        compare_bytes(seeds, samples, sc.t_max, period, sc.windows),
        gib,
        f"a metrics table over {seeds:,} seeds",
        "use fewer --seeds",
    )
