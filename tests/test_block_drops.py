"""A batch's drops taken a block at a time (numerics/block_drops.py): the same standard deviations as
the run that carries its whole covariance at every sample, to rounding, whatever the drops."""

import numpy as np
import pytest

import accfb_mujoco.numerics.estimator as estimator_module
from accfb_mujoco.numerics.equations import EQUATION_SETS
from accfb_mujoco.numerics.estimator import AlgebraicEstimator, EstimatorConfig
from accfb_mujoco.simulation.loop import BLOCK, simulate_trace
from accfb_mujoco.simulation.plant import load_plant
from accfb_mujoco.simulation.scenario import Scenario

A, B = -0.3, -20.0  # 1/s, 1/s^2: a plant other than the shipped one
H = 0.01  # s
T = np.arange(0.0, 2.0, H)  # eps 5 samples, restarts every 60 (t_max = 0.6 s), 200 samples
RTOL = 1e-12  # measured worst 4.4e-13 (integral-bias, one window), the sample-by-sample path's too there
# one window's first estimate after a restart (age eps, P nearly singular) amplifies the rounding of
# everything before it: after 6 drops in a row through the restart, 2.1e-9 (the sample-by-sample path 2.0e-10)
YOUNG_RTOL = 1e-8
NAMES = ("x_int", "x", "xdot", "x0", "xdot0", "bias", "cov_x_xdot")


def drops(R: int, seed: int) -> np.ndarray:
    """Each run's own drops (3 %), and the awkward ones: two and three in a row, at block edges (64 samples
    from the first drop), before, at and after restarts, and every run dropping the same sample."""
    rng = np.random.default_rng(seed)
    bad = rng.random((R, T.size)) < 0.03
    bad[:, 0] = False
    bad[0, [20, 21, 59, 60, 61, 62, 63, 64, 65]] = True
    bad[1, [127, 128, 129, 180]] = True
    bad[2, [119, 120, 121]] = True
    bad[:, 150] = True
    return bad


def count_replays(monkeypatch) -> list:
    """The samples of each block the estimator takes at once from now on (block_drops.replay's calls)."""
    blocks, replay = [], estimator_module.replay

    def counted(table, P, carried, ka, drops, c_phi, sel):
        blocks.append(len(drops))
        return replay(table, P, carried, ka, drops, c_phi, sel)

    monkeypatch.setattr(estimator_module, "replay", counted)
    return blocks


@pytest.mark.parametrize("windows", [1, 2])
@pytest.mark.parametrize("name", ["paper", "integral", "integral-bias"])
def test_a_blocks_drops_taken_at_once_are_the_carried_covariances(monkeypatch, name, windows):
    R = 9
    bad = drops(R, seed=windows)
    y = np.where(bad, np.nan, np.random.default_rng(4).normal(size=(R, T.size)))
    cfg = EstimatorConfig(t_max=0.6, windows=windows, equations=EQUATION_SETS[name], eps=0.05)
    sigma = np.linspace(0.2, 0.6, R)
    deferred = AlgebraicEstimator.normalised(A, B, cfg, n_runs=R, noise_std=sigma)
    deferred.defer_std()
    carried = AlgebraicEstimator.normalised(A, B, cfg, n_runs=R, noise_std=sigma)
    carried._std_tabled = False  # its own covariance at every sample: the truth
    replayed = count_replays(monkeypatch)
    want, got = [], []
    for k in range(T.size):
        e, f = deferred.update(T[k], y[:, k], 0.0), carried.update(T[k], y[:, k], 0.0)
        assert (e is None) == (f is None)
        if e is not None:
            np.testing.assert_array_equal(e.x, f.x)  # the estimates themselves do not change
        s = carried.std
        want.append([getattr(s, n) if getattr(s, n) is not None else np.full(R, np.nan) for n in NAMES])
        if k == 97:  # a read in the middle of a block takes the samples waiting, and goes on deferring
            now = deferred.std
            np.testing.assert_allclose(now.x, s.x, rtol=RTOL, atol=0)
        if k in (40, 64, 130) or k == T.size - 1:
            got.append(np.stack(deferred.take_std(), axis=1))  # (samples, fields, runs)
    want, got = np.array(want), np.concatenate(got)
    assert got.shape == want.shape == (T.size, 7, R)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
    rtol = np.full((T.size, 1, 1), RTOL)
    if windows == 1:
        rtol[65::60] = YOUNG_RTOL  # restarts at 60, 120, 180; eps = 5 samples
    close = np.isclose(got, want, rtol=rtol, atol=0, equal_nan=True)
    close[:, 6] |= np.abs(got[:, 6] - want[:, 6]) <= rtol[:, 0] * want[:, 1] * want[:, 2]  # a covariance crossing zero
    assert close.all(), np.argwhere(~close)[:5]
    assert sum(replayed) > 0.8 * T.size  # the blocks, not the sample-by-sample path, gave most samples
    assert deferred.take_std()[1].shape == (0, R)  # all taken


def test_without_deferring_nothing_is_kept_and_a_single_run_or_eps_auto_does_not_defer():
    cfg = EstimatorConfig(t_max=0.6, eps=0.05)
    est = AlgebraicEstimator.normalised(A, B, cfg, n_runs=3, noise_std=0.1)
    for k in range(80):
        est.update(T[k], np.full(3, np.nan) if k == 30 else np.zeros(3), 0.0)
    assert est._deferred is None and est._pending is None
    auto = AlgebraicEstimator.normalised(A, B, EstimatorConfig(t_max=0.6, eps="auto", max_std=0.1), 3, noise_std=0.1)
    auto.defer_std()  # eps="auto" decides from the std at every sample
    assert auto._deferred is None


def test_a_batch_loop_takes_its_drops_a_block_at_a_time(monkeypatch):
    """run_batch hands its rows over 64 at a time, and the estimator of a batch with error bars takes
    the block's drops then, not at every sample (a read every sample would take them one by one)."""
    calls = count_replays(monkeypatch)
    tr = simulate_trace(load_plant(n_runs=8), Scenario(duration=1.0, drop_rate=0.02, noise_std=0.05), list(range(8)))
    assert sum(calls) > 0.8 * tr.t.size  # most samples through the blocks
    assert len(calls) <= tr.t.size // BLOCK + 8  # a block at a time, bar the samples taken the usual way
    v = tr.est_valid
    assert np.isfinite(tr.est_x_std[:, v]).all() and np.isnan(tr.est_x_std[:, ~v]).all()
