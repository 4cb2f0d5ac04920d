"""The shared standard-deviation tables (the slider's and the chains') grow a row or two per sample in a
live run, the same rows bit for bit as built many at a time (numerics/table_growth.py)."""

from __future__ import annotations

import numpy as np
import pytest

from accfb_mujoco.model_files import model_file
from accfb_mujoco.numerics.estimator import AlgebraicEstimator, EstimatorConfig
from accfb_mujoco.numerics.general_uncertainty import StdTable as GeneralStdTable
from accfb_mujoco.numerics.uncertainty import StdTable
from accfb_mujoco.simulation.live import live_controller
from accfb_mujoco.simulation.plant import load_plant
from accfb_mujoco.simulation.scenario import Scenario

H = 1e-3


def count_builds(monkeypatch, table_class, at=lambda: None) -> list[tuple]:
    """Every later call of ``table_class._build`` that is made, as (``at()`` then, the rows it built)."""
    calls: list[tuple] = []
    original = table_class._build

    def counted(self, n):
        lo = self.built
        original(self, n)
        calls.append((at(), self.built - lo))

    monkeypatch.setattr(table_class, "_build", counted)
    return calls


def reference():
    est = AlgebraicEstimator(1.0, 2.0, 4.0, EstimatorConfig(eps=0.05, t_max=0.6, windows=2), noise_std=1.0)
    return est._std_reference


def test_a_table_grown_a_row_or_two_at_a_time_is_the_one_built_at_once(monkeypatch):
    """Past the kept covariances too (cov_max = 64 here): values, P, L and the layout, ==."""
    monkeypatch.setattr(StdTable, "BLOCK", 64)
    monkeypatch.setattr(StdTable, "COV_BYTES", 0)
    n = 300
    whole, grown = StdTable(reference(), H), StdTable(reference(), H)
    whole.ensure(n - 1)  # every row at once
    grown.ensure(0)  # its first AHEAD rows, then kept ahead by the prefetch alone
    steps = [grown.prefetch(k) for k in range(n)]
    assert set(steps[1:]) <= {0, 1, 2} and grown.built >= n and grown.cov_max == whole.cov_max == 64
    m = min(whole.built, grown.built)
    assert np.array_equal(grown.values[:m], whole.values[:m], equal_nan=True)
    for name in ("P", "L", "layout"):
        assert np.array_equal(getattr(grown, name), getattr(whole, name)), name
    assert grown.P.shape[0] == 64 and whole.values.shape[0] == whole.built


def test_a_live_run_past_its_table_builds_at_most_two_rows_per_sample(monkeypatch):
    """Counted, not timed: each call that builds rows (ensure or the live core's prefetch) builds at
    most StdTable.STEP of them once the run is past its first AHEAD rows, and the table stays ahead of
    the run (it used to build 1024 rows in one call, about 40 ms, every 1.024 s of a live run)."""
    monkeypatch.setattr(StdTable, "_shared", {})
    core = live_controller(load_plant(), Scenario(noise_std=0.1, duration=2.0))
    built = count_builds(monkeypatch, StdTable, lambda: core.k)  # (sample, rows) of every call that built rows
    for k in range(1500):  # past the 1024 rows one block used to hold
        core.step(k * H, 0.0)
        table = next(iter(StdTable._shared.values()), None)
        assert k < 50 or table.built > k  # from the first estimate (eps = 0.05 s) on
    assert built[0] == (50, StdTable.AHEAD)  # the first call, in the step of the first estimate: its first rows
    assert max(rows for _, rows in built[1:]) <= StdTable.STEP
    assert sum(rows for _, rows in built) == table.built == min(1500 + StdTable.BLOCK, table.built)


@pytest.mark.parametrize("in_step", [True, False], ids=["in the step", "after the reply"])
def test_the_prefetch_runs_in_the_step_or_where_the_caller_puts_it(monkeypatch, in_step):
    monkeypatch.setattr(StdTable, "_shared", {})
    core = live_controller(load_plant(), Scenario(noise_std=0.1, duration=1.0))
    core.prefetch_in_step = in_step
    for k in range(60):  # the table's first rows at the first estimate, sample 50 (eps = 0.05 s)
        core.step(k * H, 0.0)
    table = next(iter(StdTable._shared.values()))
    assert table.built == StdTable.AHEAD + (2 * 10 if in_step else 0)
    core.prefetch()
    assert table.built == StdTable.AHEAD + (2 * 11 if in_step else 2)


def test_a_paced_run_grows_its_table_in_the_pacers_slack(monkeypatch):
    """accfb-sim --realtime's loop (the offline loop with the Pacer's hook): the same bound, counted."""
    from accfb_mujoco.simulation.loop import simulate_trace
    from accfb_mujoco.simulation.realtime import Pacer

    monkeypatch.setattr(StdTable, "_shared", {})
    calls = count_builds(monkeypatch, StdTable)
    clock = iter(np.arange(100_000) * H)  # a clock that is always on time: the pacer never sleeps
    pacer = Pacer(H, lambda: float(next(clock)), lambda s: None)
    simulate_trace(load_plant(), Scenario(noise_std=0.1, duration=1.5), [0], pace=pacer)
    rows = [n for _, n in calls]
    assert rows[0] == StdTable.AHEAD and max(rows[1:]) <= StdTable.STEP
    assert sum(rows) == 1500 + StdTable.BLOCK  # a block ahead of the last instant (1500)


def test_a_live_run_on_a_table_an_earlier_run_left_takes_it_over_at_its_end(monkeypatch):
    """The prefetch grows the tables used since the live run began, not those earlier runs left; a
    table an earlier run left part-built is read as it is, then grown from its last row on: one call
    of ensure there (at most AHEAD rows), a row or two per sample after it."""
    monkeypatch.setattr(StdTable, "_shared", {})
    first = live_controller(load_plant(), Scenario(noise_std=0.1, duration=1.0))
    for k in range(200):
        first.step(k * H, 0.0)
    table = next(iter(StdTable._shared.values()))
    left = table.built
    second = live_controller(load_plant(), Scenario(noise_std=0.1, duration=1.0))
    rows = count_builds(monkeypatch, StdTable, lambda: second.k)
    for k in range(left + 300):
        second.step(k * H, 0.0)
    assert rows[0] == (left, StdTable.AHEAD - left % StdTable.AHEAD)  # the table's end reached: ensure
    assert max(n for _, n in rows[1:]) <= StdTable.STEP


def test_a_chains_live_run_grows_its_table_a_row_or_two_per_sample_with_the_same_rows(monkeypatch):
    """The chains' table (numerics/general_uncertainty.py) grows the same way (numerics/table_growth.py):
    no call builds more than STEP rows (it built 1024 at once, 1088 at the first estimate), and its rows
    are those of a table built in one go, bit for bit."""
    monkeypatch.setattr(GeneralStdTable, "_shared", {})
    plant = load_plant(model_file("chain2"))
    core = live_controller(plant, Scenario.for_chain(noise_std=0.05, duration=2.0))
    built = count_builds(monkeypatch, GeneralStdTable)
    n = 1300
    for k in range(n):  # past the first estimate (1.05 s) and past a block of 1024 rows
        core.step(k * H, 0.0)
    (table,) = GeneralStdTable._shared.values()
    # from the first sample on: built ahead of the first estimate
    assert max(rows for _, rows in built) <= GeneralStdTable.STEP
    assert table.built > n  # kept ahead of the run
    whole = GeneralStdTable(table.reference, H, 1)
    whole._build(table.built)  # every row at once, from a fresh reference
    for mine, theirs in zip(table.values, whole.values, strict=True):
        assert (mine is None) == (theirs is None)
        if mine is not None:
            for a, b in zip(mine, theirs, strict=True):
                assert np.array_equal(a, b, equal_nan=True)


def test_a_ninth_table_lets_the_least_recently_used_go_and_keeps_the_others(monkeypatch):
    """The shared tables are kept per process by their key, eight at most: before, a ninth cleared all
    eight (a sweep alternating between settings rebuilt every table); now only the one used longest ago goes."""
    from accfb_mujoco.numerics.table_growth import GrowingTable

    class Table(GrowingTable):
        _shared: dict = {}

        def _build(self, n: int) -> None:
            self.built = n

    monkeypatch.setattr(GrowingTable, "kinds", [k for k in GrowingTable.kinds if k is not Table])
    made = []
    tables = [Table._shared_table(i, lambda i=i: made.append(i) or Table()) for i in range(8)]
    for i in (3, 0, 5, 1, 2, 4, 6, 7):  # used in this order: table 3 the longest ago
        tables[i].ensure(0)
    Table._shared_table(8, lambda: made.append(8) or Table())
    assert sorted(Table._shared) == [0, 1, 2, 4, 5, 6, 7, 8] and made == list(range(9))
    assert Table._shared_table(0, lambda: made.append("again") or Table()) is tables[0]  # kept, not made anew
    tables[0].ensure(0)
    Table._shared_table(3, lambda: made.append(3) or Table())  # 3 again: the longest unused now is 5
    assert 5 not in Table._shared and made[-1] == 3
