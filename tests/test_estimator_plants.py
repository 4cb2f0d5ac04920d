"""The numerics on plants other than the shipped one: a weak spring, a lightly damped one, a heavy one.

Truth is simulated outside the package (tests/analytic.py), exactly under the zero-order hold.
"""

import numpy as np
import pytest
from analytic import free_response, zoh_samples

from accfb_mujoco.numerics.equations import INTEGRAL, PAPER
from accfb_mujoco.numerics.estimator import AlgebraicEstimator, EstimatorConfig
from accfb_mujoco.numerics.quadrature import ExactZoh

# (m in kg, c in N s/m, k in N/m)
WEAK_SPRING = (1.0, 2.0, 1e-3)  # nearly unobservable: b = -1e-3 1/s^2
LIGHTLY_DAMPED = (1.0, 0.1, 25.0)  # damping ratio 0.01
HEAVY = (2.5, 4.0, 10.0)
X0, V0 = 0.1, -0.4
H = 1e-3  # s: the rate of the tests' data, not a package default
# worst |x_hat - x| and |int x_hat - int x| on exact forced samples (measured, see the test)
OTHER_BOUNDS = {
    (LIGHTLY_DAMPED, "paper"): 1e-14,  # measured 4.4e-16
    (LIGHTLY_DAMPED, "integral"): 1e-12,  # measured 2.6e-14
    (HEAVY, "paper"): 1e-13,  # measured 4.9e-15
    (HEAVY, "integral"): 1e-12,  # measured 9.5e-14
}


def coefficients(m, c, k):
    return -c / m, -k / m


def forced_errors(a, b, cfg, duration, h=H):
    """Worst |x_hat - x| and |int x_hat - int x| over a forced run of exact ZOH samples."""
    t = np.arange(round(duration / h)) * h
    v = 3.0 * np.sin(4.0 * t) + 2.0 * (t > 0.3 * duration)
    truth = zoh_samples(a, b, h, v, X0, V0)
    est = AlgebraicEstimator.normalised(a, b, cfg)
    worst = np.zeros(2)
    for k in range(len(truth)):
        held = v[k - 1] if k else 0.0
        e = est.update(k * h, np.array([b * truth[k, 1] + a * truth[k, 2] + held]), np.array([held]))
        if e is not None:
            worst = np.maximum(worst, [abs(e.x[0] - truth[k, 1]), abs(e.x_int[0] - truth[k, 0])])
    return worst


@pytest.mark.parametrize(
    "a, b, h",
    [
        (*coefficients(*WEAK_SPRING), H),
        (*coefficients(*LIGHTLY_DAMPED), H),
        (*coefficients(*HEAVY), 0.05),
        (*coefficients(*HEAVY), 0.5),
    ],
)
def test_exact_zoh_weights_integrate_the_plants_own_motion(a, b, h):
    """mu_j = alpha_j z0 + beta_j z1 + gamma_j v on a closed-form trajectory, to rounding, for any spring."""
    n = INTEGRAL.n_y_moments + 1
    v = 0.7
    # the trajectory under v held: x = x_free + x_p, with x_p = -v / b the particular (static) part
    nodes, w = np.polynomial.legendre.leggauss(40)
    sigma, w = 0.5 * h * (nodes + 1), 0.5 * h * w
    x, xdot = free_response(a, b, X0 + v / b, V0, np.concatenate([[0.0], sigma, [h]]))
    x = x - v / b
    z = b * x + a * xdot
    mu = np.array([np.sum(w * sigma**j * z[1:-1]) for j in range(n)])
    alpha, beta, gamma = ExactZoh(a, b).weights(h, n)
    got = alpha * z[0] + beta * z[-1] + gamma * v
    scale = np.abs(z).max() * h ** (np.arange(n) + 1)  # |mu_j| <= max|z| h^(j+1)
    assert np.all(np.abs(got - mu) <= 1e-13 * scale), (got - mu) / scale


@pytest.mark.parametrize("eq", [PAPER, INTEGRAL], ids=lambda e: e.name)
def test_a_weak_spring_is_estimated_to_a_micrometre(eq):
    """m = 1 kg, c = 2 N s/m, k = 1e-3 N/m: inverting [C; C Phi(h)] cost 6.3e-3 m (paper's set)."""
    cfg = EstimatorConfig.recommended(equations=eq)
    x_err, x_int_err = forced_errors(*coefficients(*WEAK_SPRING), cfg, duration=cfg.t_max)
    assert x_err <= 1e-6 and x_int_err <= 1e-6  # measured 1.3e-7 (paper), 2.4e-7 (integral)


@pytest.mark.parametrize("plant", [LIGHTLY_DAMPED, HEAVY], ids=["lightly-damped", "heavy"])
@pytest.mark.parametrize("eq", [PAPER, INTEGRAL], ids=lambda e: e.name)
def test_other_plants_are_estimated_exactly(plant, eq):
    cfg = EstimatorConfig.recommended(equations=eq)
    x_err, x_int_err = forced_errors(*coefficients(*plant), cfg, duration=1.25 * cfg.t_max)
    assert x_err <= OTHER_BOUNDS[plant, eq.name] and x_int_err <= OTHER_BOUNDS[plant, eq.name]
