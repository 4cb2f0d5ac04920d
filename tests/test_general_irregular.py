"""The general estimator on irregular timestamps: exact noise-free, against SciPy's exponential of the chain."""

import functools

import numpy as np
import pytest
from test_estimate_system import zoh_chain

from accfb_mujoco import GeneralEstimatorConfig, estimate
from accfb_mujoco.model_files import model_file
from accfb_mujoco.numerics.general_estimator import GeneralEstimator
from accfb_mujoco.simulation.plant import load_plant

H = 1e-3
# Noise-free max |error| on jittered times (m, m/s, m*s): measured up to 3.4e-11 (x_int 1.5e-10 with a bias)
EXACT = 1e-10
EXACT_BIAS = 1e-9


@pytest.fixture(scope="module")
def chain2():
    plant = load_plant(model_file("chain2"))
    return plant.system, plant.params.initial_state


def jittered(n: int, seed: int) -> np.ndarray:
    """n strictly increasing times, steps h (1 +- 40 %) drawn uniformly, seeded."""
    rng = np.random.default_rng(seed)
    return np.concatenate([[0.0], np.cumsum(H * (1 + 0.4 * rng.uniform(-1, 1, n - 1)))])


def force_of(t):
    return 0.5 * np.sin(2.1 * t) + 0.3 * (t > 0.7)


def errors(result, x, q_int):
    c = x.shape[-1] // 2
    v = result.valid
    return {
        "x": np.abs(result.x - x[:, :c])[v].max(),
        "xdot": np.abs(result.xdot - x[:, c:])[v].max(),
        "x_int": np.abs(result.x_int - q_int)[v].max(),
        "x0": np.abs(result.x0 - x[:1, :c])[v].max(),
        "xdot0": np.abs(result.xdot0 - x[:1, c:])[v].max(),
    }


@pytest.fixture(scope="module")
def jittered_truth(chain2):
    """truth(seed): (t, u, acceleration, state, position integrals) of chain2 on 3400 jittered times, SciPy's
    exponential per step (3400 of them, 0.7 s of CPU), computed once per seed for both weightings."""
    sys, x0 = chain2

    @functools.cache
    def truth(seed: int):
        t = jittered(3400, seed)
        u = force_of(t)
        return (t, u, *zoh_chain(sys, t, u, x0))

    return truth


@pytest.mark.xdist_group("test_general_irregular_truths")  # one worker: each truth computed once under xdist too
@pytest.mark.parametrize("weights", ["polynomial", "gramian"])
@pytest.mark.parametrize("windows", [1, 2])
def test_jittered_times_are_estimated_exactly(chain2, jittered_truth, weights, windows):
    """Every field within EXACT of SciPy's truth over 3 windows' lives, restarts and cross-fades included."""
    sys, _ = chain2
    t, u, acc, x, q_int = jittered_truth(windows)  # the seed of the times: the number of windows
    cfg = GeneralEstimatorConfig(eps=0.6, t_max=1.6, windows=windows, weights=weights)
    result = estimate(t, acc, u, system=sys, config=cfg, std=False)
    live = (t > 0.6 + 2 * H) if windows == 2 else (t > 0.6 + 2 * H) & (t < 1.6 - 2 * H)  # one window: blind after
    assert result.valid[live].all()
    worst = errors(result, x, q_int)
    assert max(worst.values()) < EXACT, worst


def test_jittered_times_with_a_bias_and_drops(chain2):
    """With a bias state and 2 % of the samples dropped (the first 50 ms among them): the bias within 1e-9."""
    sys, x0 = chain2
    t = jittered(3000, seed=7)
    u = force_of(t)
    acc, x, q_int = zoh_chain(sys, t, u, x0, bias=0.2)
    rng = np.random.default_rng(8)
    drop = rng.random(t.size) < 0.02
    drop[0], drop[[3, 17, 40]] = False, True
    acc = np.where(drop[:, None], np.nan, acc)
    cfg = GeneralEstimatorConfig(eps=1.5, t_max=2.5, windows=1, bias=True)
    result = estimate(t, acc, u, system=sys, config=cfg, std=False)
    worst = errors(result, x, q_int)
    assert max(worst.values()) < EXACT_BIAS, worst
    assert np.abs(result.bias[result.valid] - 0.2).max() < EXACT_BIAS


def test_a_grid_that_loses_and_regains_its_period(chain2):
    """Uniform samples with a gap of 3.5 h: the windows alive leave the tables, the restarted ones read them
    again."""
    sys, x0 = chain2
    t = np.arange(2600) * H
    t[1200:] += 2.5 * H
    u = force_of(t)
    acc, x, q_int = zoh_chain(sys, t, u, x0)
    cfg = GeneralEstimatorConfig(eps=0.3, t_max=0.8, windows=2)
    result = estimate(t, acc, u, system=sys, config=cfg, std=False)
    assert max(errors(result, x, q_int).values()) < EXACT
    est = GeneralEstimator(sys, H, cfg)
    assert est.tables.L == 800
    tabled = []
    for k in range(t.size):
        est.update(t[k], acc[k], u[k - 1] if k else 0.0)
        tabled.append([w is None or w.own is None for w in est._windows])
    tabled = np.array(tabled)
    # slot 0 (restarted at 800) leaves the grid at 1200 until its restart at 1598 (its age counts the gap); slot 1
    # restarts at 1200
    assert tabled[:1200].all() and not tabled[1200:1598, 0].any() and tabled[1200:, 1].all() and tabled[1598:].all()


def test_times_must_increase(chain2):
    sys, _ = chain2
    est = GeneralEstimator(sys, H, GeneralEstimatorConfig(eps=0.3, t_max=0.8, windows=1))
    est.update(0.0, [0.0], 0.0)
    est.update(1e-3, [0.0], 0.0)
    with pytest.raises(ValueError, match="increasing time"):
        est.update(1e-3, [0.0], 0.0)
