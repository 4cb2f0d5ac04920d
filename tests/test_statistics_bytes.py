"""StreamingStats.bytes_needed against the arrays a Monte Carlo's statistics actually allocate (nbytes)."""

from __future__ import annotations

import numpy as np

from accfb_mujoco.model_files import model_file
from accfb_mujoco.numerics.statistics import ERROR_BARS_OF, SIGNALS, StreamingStats, new_bars
from accfb_mujoco.simulation.montecarlo import model_runs, run_block
from accfb_mujoco.simulation.plant import load_plant
from accfb_mujoco.simulation.scenario import Scenario


def allocated(obj, seen=None) -> int:
    """Bytes of every numpy array reachable from ``obj`` through its attributes, dicts, lists and tuples."""
    seen = set() if seen is None else seen
    if id(obj) in seen:
        return 0
    seen.add(id(obj))
    if isinstance(obj, np.ndarray):
        return obj.nbytes
    if isinstance(obj, dict):
        return sum(allocated(v, seen) for v in obj.values())
    if isinstance(obj, (list, tuple)):
        return sum(allocated(v, seen) for v in obj)
    if hasattr(obj, "__dict__") and type(obj).__module__.startswith("accfb_mujoco"):
        return allocated(vars(obj), seen)
    return 0


def test_the_error_bar_sums_are_counted_to_the_byte():
    """A noisy slider Monte Carlo of two blocks (merged histograms): the ±2σ sums it allocates are what
    bytes_needed adds for them, and everything it allocates is within bytes_needed."""
    n_runs, size = 6, 3
    kind = model_runs(Scenario(noise_snr_db=25.0, duration=0.3), n_runs)
    plant = load_plant(n_runs=size)
    for first in (0, size):
        run_block(kind, plant, first, size)
    stats = kind.stats
    T = stats.t.size
    bars = allocated(stats.bars())
    assert bars > 0 and set(stats.bars()) == set(ERROR_BARS_OF)
    with_bars = StreamingStats.bytes_needed(n_runs, T, size)
    without = StreamingStats.bytes_needed(n_runs, T, size, error_bars=False)
    assert with_bars - without == bars == len(ERROR_BARS_OF) * T * 40  # 40 B per instant and signal
    stats._buf = {}  # the step-by-step buffer (counted in full by bytes_needed) is not used by blocks
    assert allocated(stats) <= with_bars
    assert allocated(stats) > without  # the sums were the missing part: without them the bound is short


def test_a_chains_error_bar_sums_are_counted_per_cart():
    carts = load_plant(model_file("chain2")).system.c
    joints, T = [f"cart{k}" for k in range(carts)], 501
    bars = new_bars(T, [f"{j}/{name}" for j in joints for name in ERROR_BARS_OF])  # as StreamingStats makes them
    n_signals = carts * len(SIGNALS)
    extra = StreamingStats.bytes_needed(10, T, 10, n_signals=n_signals) - StreamingStats.bytes_needed(
        10, T, 10, n_signals=n_signals, error_bars=False
    )
    assert extra == allocated(bars) == carts * len(ERROR_BARS_OF) * T * 40
