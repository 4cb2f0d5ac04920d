"""What the README says about an unmodelled accelerometer bias, checked on exact samples.

For the paper's set, with y = xddot + beta, the position error in window time t is

    x_hat - x = beta [ (a^2 + b) / b^2 - a t / (3 b) ],

which is -beta t / 6 for the shipped plant (a = -2, b = -4, so a^2 + b = 0). The two integral
sets give the same int x_hat under noise only when a^2 + b = 0: with a bias and no bias unknown,
the integral set's int x is exact there and off elsewhere.
"""

import numpy as np
import pytest
from analytic import zoh_samples

from accfb_mujoco.numerics.equations import INTEGRAL, PAPER
from accfb_mujoco.numerics.estimator import AlgebraicEstimator, EstimatorConfig

H, BETA = 1e-3, 0.2
PLANTS = [(-2.0, -4.0), (-1.0, -4.0), (-0.5, -9.0)]  # (a, b): the shipped one, then two with a^2 + b != 0


def _errors(a, b, equations):
    v = 3.0 * np.sin(4.0 * np.arange(2000) * H) + 1.0
    truth = zoh_samples(a, b, H, v, 0.1, -0.4)
    est = AlgebraicEstimator.normalised(a, b, EstimatorConfig.paper(equations=equations))
    rows = []
    for k in range(len(truth)):
        held = v[k - 1] if k else 0.0
        e = est.update(k * H, np.array([b * truth[k, 1] + a * truth[k, 2] + held + BETA]), np.array([held]))
        if e is not None:
            rows.append((k * H, e.x[0] - truth[k, 1], e.x_int[0] - truth[k, 0]))
    return np.array(rows).T


@pytest.mark.parametrize("a, b", PLANTS)
def test_the_papers_set_reads_a_bias_as_a_drifting_position(a, b):
    t, x_err, _ = _errors(a, b, PAPER)
    predicted = BETA * ((a * a + b) / b**2 - a * t / (3 * b))
    np.testing.assert_allclose(x_err, predicted, rtol=0, atol=1e-6)


def test_for_the_shipped_plant_the_error_is_minus_beta_t_over_6():
    t, x_err, _ = _errors(-2.0, -4.0, PAPER)
    np.testing.assert_allclose(x_err, -BETA * t / 6, rtol=0, atol=1e-6)


@pytest.mark.parametrize("a, b", PLANTS)
def test_the_integral_sets_int_x_ignores_a_bias_only_when_a2_plus_b_is_zero(a, b):
    _, _, x_int_err = _errors(a, b, INTEGRAL)
    if a * a + b == 0:
        assert np.abs(x_int_err).max() < 2e-13
    else:
        assert np.abs(x_int_err).max() > 1e-2
