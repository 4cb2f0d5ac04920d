"""The one dropout repair (numerics/dropout.py), bias state included, on every estimator.

Noise-free, a dropped sample is predicted through the plant model, so it costs only rounding, with
or without an accelerometer bias, and also before the first estimate and at the run's second and
third samples (held, then found exactly). The truth here is computed independently of the package: in
the eigenbasis for the slider, with scipy's expm for the chain.
"""

import functools

import numpy as np
import pytest
from scipy.linalg import expm

from accfb_mujoco import INTEGRAL, INTEGRAL_BIAS, PAPER, AlgebraicEstimator, EstimatorConfig, estimate
from accfb_mujoco.numerics.general_estimator import GeneralEstimator, GeneralEstimatorConfig
from accfb_mujoco.numerics.statespace import from_mechanical
from accfb_mujoco.simulation.loop import simulate
from accfb_mujoco.simulation.plant import load_plant
from accfb_mujoco.simulation.scenario import Scenario


def slider_log(m, c, k, t, force, x0=(0.1, -0.2), bias=0.0):
    """The exact state at t and the acceleration read there (+ bias), under the force of row k held
    from t_k to t_(k+1) (the pairing of estimate()). Exact in the eigenbasis of A (distinct
    eigenvalues), every interval at once."""
    A = np.array([[0.0, 1.0], [-k / m, -c / m]])
    lam, V = np.linalg.eig(A.astype(complex))
    Vi = np.linalg.inv(V)
    e = np.exp(lam[None] * np.diff(t)[:, None])  # (intervals, 2)
    Phi = np.einsum("ij,kj,jl->kil", V, e, Vi).real
    Gamma = np.einsum("ij,kj,jl,l->ki", V, (e - 1) / lam, Vi, [0.0, 1.0 / m]).real
    X = np.zeros((t.size, 2))
    X[0] = x0
    for i in range(t.size - 1):
        X[i + 1] = Phi[i] @ X[i] + Gamma[i] * force[i]
    held = np.concatenate([[0.0], force[:-1]])
    return X, X @ A[1] + held / m + bias


def irregular(n, h, rng):
    return np.arange(n) * h + np.concatenate([[0.0], rng.uniform(-0.2 * h, 0.2 * h, n - 1)])


@pytest.mark.parametrize("grid", ["uniform", "irregular"])
def test_bias_with_the_second_and_third_samples_dropped_is_exact_through_estimate(grid):
    """The issue's case: m = 0.8, c = 1.1, k = 6, bias 0.2 m/s^2, samples 1 and 2 dropped: 4.2e-2 m
    before the shared repair; now 3.6e-11 m (uniform) and 4.2e-11 m (irregular), as without drops."""
    m, c, k = 0.8, 1.1, 6.0
    rng = np.random.default_rng(5)
    t = np.arange(3000) * 1e-3 if grid == "uniform" else irregular(3000, 1e-3, rng)
    force = 0.5 * np.sin(3 * t)
    X, acc = slider_log(m, c, k, t, force, bias=0.2)
    acc[1:3] = np.nan
    cfg = EstimatorConfig.recommended(equations=INTEGRAL_BIAS)
    r = estimate(t, acc, force, mass=m, damping=c, stiffness=k, config=cfg, std=False)
    assert np.nanmax(np.abs(r.x - X[:, 0])) <= 4e-10
    assert np.nanmax(np.abs(r.xdot - X[:, 1])) <= 4e-9
    assert np.nanmax(np.abs(r.bias - 0.2)) <= 4e-9
    assert np.nanmax(np.abs(r.x0 - 0.1)) <= 4e-10


@pytest.mark.parametrize("equations", [PAPER, INTEGRAL, INTEGRAL_BIAS], ids=lambda e: e.name)
@pytest.mark.parametrize("windows", [1, 2])
def test_random_drops_from_the_second_sample_on_cost_only_rounding_on_another_plant(equations, windows):
    """m = 2.5 kg, c = 0.3 N*s/m, k = 40 N/m, irregular times, 5 % of the samples dropped from sample 1
    on (drops before the first estimate, in blind spells after restarts with one window, and runs of
    consecutive drops), bias 0.2 m/s^2 where the set estimates it. Measured against the same run
    without drops: 1.4e-16 m against 1.2e-16 (paper's set), 3.6e-15 against 3.6e-15 (integral),
    2.5e-12 against 2.4e-13 (integral-bias, one window), 1.7e-13 against 1.8e-13 (two)."""
    m, c, k = 2.5, 0.3, 40.0
    rng = np.random.default_rng(11)
    t = irregular(5000, 1e-3, rng)
    force = np.cos(1.7 * t) + 0.3 * np.sign(np.sin(5 * t))
    bias = 0.2 if "beta" in equations.unknowns else 0.0
    X, acc = slider_log(m, c, k, t, force, x0=(-0.05, 0.3), bias=bias)
    cfg = EstimatorConfig.recommended(equations=equations, windows=windows, t_max=1.0)
    clean = estimate(t, acc, force, mass=m, damping=c, stiffness=k, config=cfg, std=False)
    drops = rng.random(t.size) < 0.05
    drops[0], drops[1:4] = False, True
    acc[drops] = np.nan
    r = estimate(t, acc, force, mass=m, damping=c, stiffness=k, config=cfg, std=False)
    assert r.dropped.sum() == drops.sum()
    assert np.isfinite(r.x).sum() > 4000
    assert np.nanmax(np.abs(r.x - X[:, 0])) <= 20 * np.nanmax(np.abs(clean.x - X[:, 0])) + 1e-14
    if bias:
        assert np.nanmax(np.abs(r.bias - bias)) <= 4e-10


@pytest.mark.parametrize("dropped", [[1], [1, 2], [2]])
def test_a_nearly_unobservable_plant_finds_its_held_samples_too(dropped):
    """k = 1e-3 N/m with a bias: the estimate is so sensitive that a held second sample (3e-7 m/s^2
    off) cost 187 m at eps when the repair asked for cond <= 1e8 before finding it. It is found once
    the read samples determine X numerically; the run then equals the run without drops (1.8e-5 m)."""
    m, c, k = 1.0, 0.05, 1e-3
    t = np.arange(3000) * 1e-3
    force = np.sin(3 * t)
    X, acc = slider_log(m, c, k, t, force, bias=0.2)
    cfg = EstimatorConfig.recommended(equations=INTEGRAL_BIAS)
    clean = estimate(t, acc, force, mass=m, damping=c, stiffness=k, config=cfg, std=False)
    acc[dropped] = np.nan
    holes = estimate(t, acc, force, mass=m, damping=c, stiffness=k, config=cfg, std=False)
    assert np.nanmax(np.abs(holes.x - X[:, 0])) <= 2 * np.nanmax(np.abs(clean.x - X[:, 0]))


def test_drops_before_the_first_estimate_no_longer_depend_on_a_bias_free_model():
    """The slider's old repair rebuilt the state before the first estimate as [x, xdot] alone, which a
    bias breaks (4.5e-7 m). With the bias state, the same run equals the run without drops to 1e-11."""
    m, c, k = 1.0, 0.0, 4.0
    t = np.arange(2001) * 1e-3
    force = np.where(t < 1.0, 1.0, -0.5)
    X, acc = slider_log(m, c, k, t, force, bias=0.2)
    dropped = acc.copy()
    dropped[[7, 8, 20, 33, 34, 35, 49]] = np.nan  # all before eps = 0.05 s
    cfg = EstimatorConfig.recommended(equations=INTEGRAL_BIAS)
    full = estimate(t, acc, force, mass=m, damping=c, stiffness=k, config=cfg, std=False)
    holes = estimate(t, dropped, force, mass=m, damping=c, stiffness=k, config=cfg, std=False)
    assert np.nanmax(np.abs(holes.x - full.x)) <= 1e-11
    assert np.nanmax(np.abs(holes.x - X[:, 0])) <= 1e-11


@pytest.mark.parametrize("windows", [1, 2])
def test_a_run_with_drops_alone_equals_its_run_in_a_batch(windows):
    """Three runs with different drops (one with the second and third samples dropped), bias set:
    each run alone gives the same bits as in the batch (one window: drops in the blind spells after
    each restart, predicted from the estimate before the spell)."""
    m, c, k = 0.8, 1.1, 6.0
    t = np.arange(1500) * 1e-3
    rng = np.random.default_rng(2)
    force = rng.normal(size=(3, t.size))
    acc = np.stack([slider_log(m, c, k, t, force[r], bias=0.1 * r)[1] for r in range(3)])
    acc[0, 1:3] = np.nan
    acc[1, rng.random(t.size) < 0.05] = np.nan
    acc[1, 0] = 0.0
    acc[2, 10] = np.nan
    cfg = EstimatorConfig.recommended(equations=INTEGRAL_BIAS, windows=windows, t_max=0.5)
    batch = estimate(t, acc, force, mass=m, damping=c, stiffness=k, config=cfg, std=False)
    for r in range(3):
        alone = estimate(t, acc[r], force[r], mass=m, damping=c, stiffness=k, config=cfg, std=False)
        for name in ("x", "xdot", "x_int", "x0", "xdot0", "bias"):
            np.testing.assert_array_equal(alone[name], batch[name][r])


@pytest.mark.parametrize("seed", [1, 3])
def test_closed_loop_with_the_bias_and_drops_is_as_exact_as_without(seed):
    """accfb-sim --equations integral-bias --accel-bias 0.2 --drop-rate 0.01 on the default slider:
    4.5e-7 m (seed 1) and 6.2e-7 m (seed 3) before, 3.06e-12 m now, as without drops."""
    sc = Scenario(equations="integral-bias", accel_bias=0.2, drop_rate=0.01, seed=seed)
    tr = simulate(load_plant(), sc)
    assert tr.dropped.sum() >= 10
    assert np.nanmax(np.abs(tr.est_x - tr.x)) <= 3e-11
    assert np.nanmax(np.abs(tr.est_bias - 0.2)) <= 1.5e-9  # 1.7e-10, with and without drops


def test_the_first_sample_must_be_read():
    est = AlgebraicEstimator.from_physical(1.0, 0.0, 4.0, EstimatorConfig.recommended(equations=INTEGRAL_BIAS))
    with pytest.raises(ValueError, match="first sample of a run must be finite"):
        est.update(0.0, np.nan, 0.0)


def _chain_run(bias: float, rate: float, n_samples: int = 3000):
    """Open loop on three carts read by two accelerometers, random held forces, drops from sample 1."""
    M, Kc = np.diag([1.0, 0.7, 0.4]), np.array([[5.0, -2, 0], [-2, 3, -1], [0, -1, 1]])
    sys = from_mechanical(M, 0.1 * Kc, Kc, [1, 0, 0], [[0, 1, 0], [0, 0, 1]])
    h, runs = 2e-3, 2
    A = np.zeros((7, 7))
    A[:6, :6], A[:6, 6] = sys.A, sys.B
    E = expm(A * h)
    Phi, Gamma = E[:6, :6], E[:6, 6]
    rng = np.random.default_rng(9)
    x = rng.normal(size=(runs, 6))
    cfg = GeneralEstimatorConfig(eps=1.0, t_max=4.0, bias=bias != 0.0)
    est = GeneralEstimator(sys, h, cfg, runs)
    u_prev, worst, dropped = np.zeros(runs), 0.0, np.zeros(runs, dtype=int)
    for k in range(n_samples):
        y = x @ sys.C.T + u_prev[:, None] * sys.Dy + bias
        if k > 0:
            drop = rng.random((runs, 2)) < rate
            y[drop] = np.nan
            dropped += drop.any(axis=1)
        e = est.update(k * h, y, u_prev)
        if e is not None:
            worst = max(worst, float(np.max(np.abs(e.state - x))))
            if bias:
                worst = max(worst, float(np.max(np.abs(e.bias - bias))))
        u = rng.normal(size=runs)
        x, u_prev = x @ Phi.T + u[:, None] * Gamma, u
    np.testing.assert_array_equal(est.dropped, dropped)
    return worst


@pytest.mark.parametrize("bias", [0.0, 0.2])
def test_chains_with_drops_are_as_exact_as_without(bias):
    """The general estimator shares the repair: 10 % of the readings dropped from sample 1 on (and 1 %),
    noise-free, with and without a bias state. Measured (m and m/s^2): no bias 4.7e-11 without drops,
    9.8e-11 at 1 %, 2.3e-10 at 10 % (7.4e-7 with the first window's young solution before); bias
    8.0e-10 without drops, 8.0e-10 at 1 %, 2.4e-9 at 10 % (6.5e-6 before)."""
    clean = _chain_run(bias, 0.0)
    assert clean <= (1e-9 if bias else 5e-10)
    assert _chain_run(bias, 0.01) <= 2 * clean
    assert _chain_run(bias, 0.1) <= (2.5e-8 if bias else 2.5e-9)


SELF_TUNING = (0.8, 1.1, 6.0)  # m, c, k
SELF_TUNING_T = np.arange(2000) * 1e-3


def _self_tuning_log(equations):
    """(state, acceleration, held force) of the self-tuning tests' run: a bias of 0.2 where the set has one."""
    force = np.sin(3 * SELF_TUNING_T)
    bias = 0.2 if "beta" in equations.unknowns else 0.0
    X, acc = slider_log(*SELF_TUNING, SELF_TUNING_T, force, bias=bias)
    return X, acc, np.concatenate([[0.0], force[:-1]])


def _self_tuning_worst(equations, a):
    """The worst position error of the self-tuning estimator (its true model, not adopting) on the readings a."""
    from accfb_mujoco import SelfTuningConfig, SelfTuningEstimator

    X, _, held = _self_tuning_log(equations)
    cfg = SelfTuningConfig(estimator=EstimatorConfig.recommended(equations=equations), adopt=False)
    st, err = SelfTuningEstimator(*SELF_TUNING, cfg), 0.0
    for i in range(SELF_TUNING_T.size):
        e = st.update(SELF_TUNING_T[i], a[i], held[i])
        if e is not None:
            err = max(err, abs(e.x[0] - X[i, 0]))
    return err


@functools.cache
def _self_tuning_worst_without_drops(name):
    equations = {e.name: e for e in (INTEGRAL, INTEGRAL_BIAS)}[name]
    return _self_tuning_worst(equations, _self_tuning_log(equations)[1])


@pytest.mark.xdist_group("test_dropout_self_tuning")  # one worker: each run without drops made once under xdist too
@pytest.mark.parametrize("equations", [INTEGRAL, INTEGRAL_BIAS], ids=lambda e: e.name)
@pytest.mark.parametrize("dropped", [[1], [1, 2], [5, 20]])
def test_the_self_tuning_estimator_shares_the_repair(equations, dropped):
    """Its state estimate with its model in use (here the true one, not adopting): drops before the
    first estimate were held (1.1e-4 m for sample 1 without a bias, 1.3e-2 m with it; 3.4e-2 m for
    samples 1 and 2); now the run equals the run without drops (7.8e-8 / 1.5e-7 m), made once per set."""
    holes = _self_tuning_log(equations)[1].copy()
    holes[dropped] = np.nan
    assert _self_tuning_worst(equations, holes) <= 1.1 * _self_tuning_worst_without_drops(equations.name)
