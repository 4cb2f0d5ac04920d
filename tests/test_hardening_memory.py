"""The memory check of accfb-mc --scheduler, tried as a tester would: a Monte Carlo of a few runs.

check_memory_split_mc counted every block as BLOCK_RUNS (1000) runs whatever --runs was: 4 runs
of 0.6 s on one local worker were refused as needing 467 MiB (--memory-budget 0.05). With the
number of runs given, a block holds no more runs than there are.
"""

from __future__ import annotations

import pytest

from accfb_mujoco.cli.common import UsageError, check_connect_timeout, check_memory_split_mc
from accfb_mujoco.simulation.budget import MemoryBudgetError
from accfb_mujoco.simulation.scenario import Scenario

TIMESTEP = 0.001


def test_a_few_runs_are_counted_as_a_block_of_a_few():
    sc = Scenario(duration=0.6, noise_snr_db=25.0)
    check_memory_split_mc(sc, TIMESTEP, 0.4, workers=1, n_runs=4)  # fits: one block of 4 runs
    with pytest.raises(MemoryBudgetError, match="blocks of 1,000 runs"):
        check_memory_split_mc(sc, TIMESTEP, 0.4, workers=1)  # without n_runs: blocks of 1000, as before
    with pytest.raises(MemoryBudgetError, match="blocks of 1,000 runs"):
        check_memory_split_mc(sc, TIMESTEP, 0.4, workers=1, n_runs=100_000)


def test_a_connect_timeout_just_past_the_bound_is_shown_as_given():
    with pytest.raises(UsageError, match=r"got 3600\.0000001$"):
        check_connect_timeout(3600.0000001)
