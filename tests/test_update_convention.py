"""One streaming convention: update(t, y, u) with u in N held over the interval that ends at t.

The same pairing as estimate() (numerics/api.py): row k's sample with row k - 1's force.
"""

import numpy as np
import pytest
from test_dropout import slider_log

import accfb_mujoco
from accfb_mujoco import INTEGRAL_BIAS, AlgebraicEstimator, EstimatorConfig, SelfTuningEstimator, estimate
from accfb_mujoco.numerics.baselines import DoubleIntegrator, KalmanFilter, LuenbergerObserver
from accfb_mujoco.numerics.general_estimator import GeneralEstimator, GeneralEstimatorConfig
from accfb_mujoco.numerics.statespace import from_mechanical

M, C, K = 0.8, 1.1, 6.0


def log(n=2500, seed=4):
    t = np.arange(n) * 1e-3
    force = np.random.default_rng(seed).normal(size=n)
    X, acc = slider_log(M, C, K, t, force, bias=0.2)
    return t, acc, force, X


def held(force):
    """The force held over the interval that ends at each sample: row k - 1's, zero before the first."""
    return np.concatenate([[0.0], force[:-1]])


@pytest.mark.parametrize("numbers", ["floats", "arrays"])
def test_streaming_update_in_newtons_equals_estimate_bit_for_bit(numbers):
    t, acc, force, _ = log()
    cfg = EstimatorConfig.recommended(equations=INTEGRAL_BIAS)
    whole = estimate(t, acc, force, mass=M, damping=C, stiffness=K, config=cfg)
    est = AlgebraicEstimator(M, C, K, cfg)
    x = np.full(t.size, np.nan)
    bias = np.full(t.size, np.nan)
    for k, u in enumerate(held(force)):
        y = float(acc[k]) if numbers == "floats" else np.array([acc[k]])
        e = est.update(float(t[k]), y, float(u) if numbers == "floats" else np.array([u]))
        if e is not None:
            assert e.x.shape == e.bias.shape == (1,)
            x[k], bias[k] = e.x[0], e.bias[0]
    np.testing.assert_array_equal(x, whole.x)
    np.testing.assert_array_equal(bias, whole.bias)


def test_the_constructor_takes_a_linear_system_or_mass_damping_stiffness():
    t, acc, force, X = log(1500)
    by_numbers = AlgebraicEstimator(M, C, K)
    by_system = AlgebraicEstimator(from_mechanical(M, C, K, [1], [1]), config=EstimatorConfig.recommended())
    assert by_system.mass == pytest.approx(M, rel=1e-15)
    assert (by_system.a, by_system.b) == pytest.approx((by_numbers.a, by_numbers.b), rel=1e-14)
    for k, u in enumerate(held(force)):
        a, b = by_numbers.update(t[k], acc[k] - 0.2, u), by_system.update(t[k], acc[k] - 0.2, u)
    assert abs(a.x[0] - X[-1, 0]) <= 1e-14 and abs(b.x[0] - X[-1, 0]) <= 1e-14  # measured 9e-16
    with pytest.raises(ValueError, match="one-cart plant"):
        AlgebraicEstimator(from_mechanical(np.eye(2), np.eye(2), 2 * np.eye(2), [1, 0], [[1, 0]]))
    with pytest.raises(ValueError, match="damping"):
        AlgebraicEstimator(M)


def test_normalised_takes_the_force_divided_by_the_mass():
    """AlgebraicEstimator.normalised(a, b), the closed loop's form, with v = u/m equals the N form."""
    t, acc, force, _ = log(800)
    plain, normalised = AlgebraicEstimator(M, C, K), AlgebraicEstimator.normalised(-C / M, -K / M)
    for k, u in enumerate(held(force)):
        e, f = plain.update(t[k], acc[k], u), normalised.update(t[k], acc[k], u / M)
    assert e.x[0] == f.x[0] and e.xdot[0] == f.xdot[0]


def test_every_streaming_estimator_takes_the_force_in_newtons():
    """The same samples and forces in N to the algebraic, the self-tuning (its prior the true model)
    and the general estimator of the one-cart system: all three estimate the same state."""
    t, acc, force, X = log(2500)
    acc = acc - 0.2  # no bias here
    sys = from_mechanical(M, C, K, [1], [1])
    ests = {
        "algebraic": AlgebraicEstimator(sys),
        "self-tuning": SelfTuningEstimator(M, C, K),
        "general": GeneralEstimator(sys, 1e-3, GeneralEstimatorConfig(eps=0.5, t_max=2.0)),
    }
    last = {}
    for k, u in enumerate(held(force)):
        for name, est in ests.items():
            last[name] = est.update(t[k], acc[k], u)
    # measured 6.7e-16, 4.4e-10 (the self-tuning estimator's trapezoidal regressors) and 1.8e-15 m
    assert abs(last["algebraic"].x[0] - X[-1, 0]) <= 1e-14
    assert abs(last["self-tuning"].x[0] - X[-1, 0]) <= 4e-9
    assert abs(last["general"].x[0, 0] - X[-1, 0]) <= 2e-14


def test_the_loop_adapter_is_not_public():
    assert "NormalisedInput" not in accfb_mujoco.__all__ and not hasattr(accfb_mujoco, "NormalisedInput")


@pytest.mark.parametrize(
    "cls, args, kwargs",
    [(DoubleIntegrator, (0.1, -0.2), {}), (LuenbergerObserver, (1e-3,), {}), (KalmanFilter, (1e-3,), {"sigma": 0.1})],
    ids=["double integration", "Luenberger", "Kalman"],
)
def test_the_baselines_take_the_force_in_newtons(cls, args, kwargs):
    """Each baseline from (m, c, k), fed u in N, equals its normalised form fed v = u/m bit for bit."""
    by_force, by_v = cls(M, C, K, *args, **kwargs), cls.normalised(-C / M, -K / M, *args, **kwargs)
    t, acc, force, _ = log(600)
    for k, u in enumerate(held(force)):
        e, f = by_force.update(t[k], acc[k], u), by_v.update(t[k], acc[k], u / M)
        assert e.x[0] == f.x[0] and e.xdot[0] == f.xdot[0] and e.x_int[0] == f.x_int[0]
