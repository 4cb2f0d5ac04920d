"""The equation sets hold exactly on the true state, and are solvable exactly when b != 0, t > 0."""

import numpy as np
import pytest
from analytic import free_response

from accfb_mujoco.numerics.equations import EQUATION_SETS, INTEGRAL_BIAS, PAPER, Moments

A, B = -2.0, -4.0


@pytest.mark.parametrize("eq", list(EQUATION_SETS.values()), ids=list(EQUATION_SETS))
def test_determinant_closed_form(eq):
    for t in (0.01, 0.3, 1.0, 2.7):
        for a, b in ((A, B), (-0.5, 3.0), (0.0, -1.0)):
            assert np.linalg.det(eq.exact_matrix(t, a, b)) == pytest.approx(eq.determinant(t, a, b), rel=1e-9)
    assert eq.determinant(0.0, A, B) == 0.0  # P(0) is singular
    assert eq.determinant(1.0, A, 0.0) == 0.0  # no spring: singular at every t


def _exact_moments(t_end, n_y, n_v, bias=0.0):
    """Window moments of a free response (v = 0), y = xddot + bias, by Gauss-Legendre quadrature."""
    nodes, weights = np.polynomial.legendre.leggauss(64)
    tau = 0.5 * t_end * (nodes + 1)
    w = 0.5 * t_end * weights
    x, xdot = free_response(A, B, 0.1, -0.4, tau)
    y = A * xdot + B * x + bias
    Y = np.array([[np.sum(w * tau**n * y) for n in range(n_y)]])
    V = np.zeros((1, n_v))
    xe, xde = free_response(A, B, 0.1, -0.4, np.array([t_end]))
    truth = {
        "x_int": np.sum(w * x),
        "W": np.sum(w * tau * x),
        "Z": np.sum(w * tau**2 * x),
        "x": xe[0],
        "xdot": xde[0],
        "x0": 0.1,
        "xdot0": -0.4,
        "beta": bias,
    }
    return Moments(Y=Y, V=V, z=np.array([A * xde[0] + B * xe[0] + bias])), truth


@pytest.mark.parametrize("eq", list(EQUATION_SETS.values()), ids=list(EQUATION_SETS))
def test_equations_hold_on_the_true_state(eq):
    bias = 0.2 if "beta" in eq.unknowns else 0.0
    for t in (0.05, 0.4, 1.7):
        mom, truth = _exact_moments(t, eq.n_y_moments, eq.n_v_moments, bias)
        gamma = np.array([truth[name] for name in eq.unknowns])
        np.testing.assert_allclose(eq.exact_matrix(t, A, B) @ gamma, eq.rhs(t, A, B, mom)[0], atol=2e-14)
        solved = np.linalg.solve(eq.exact_matrix(t, A, B), eq.rhs(t, A, B, mom)[0])
        np.testing.assert_allclose(solved, gamma, atol=5e-14 / min(t, 1.0) ** 4)


def test_bias_set_is_solvable_exactly_when_b_is_nonzero_and_t_positive():
    """det P = -b^3 t^9 / 30: checked numerically over a grid, so P is invertible iff b != 0, t > 0."""
    rng = np.random.default_rng(5)
    for _ in range(50):
        t, a, b = rng.uniform(0.05, 3.0), rng.uniform(-5, 5), rng.uniform(-10, 10)
        d = np.linalg.det(INTEGRAL_BIAS.exact_matrix(t, a, b))
        assert d == pytest.approx(-(b**3) * t**9 / 30, rel=1e-6)
    assert np.linalg.matrix_rank(INTEGRAL_BIAS.exact_matrix(1.0, A, 0.0)) < 8  # no spring: singular
    assert np.linalg.matrix_rank(INTEGRAL_BIAS.exact_matrix(0.0, A, B)) < 8  # t = 0: singular


def test_plant_with_bias_is_observable_from_y_exactly_when_b_is_nonzero():
    """[x, xdot, beta] with beta' = 0 and y = b x + a xdot + beta + v: det of the observability matrix is -b^3."""
    for a, b in ((A, B), (-0.3, 2.0), (1.0, -0.1), (A, 0.0)):
        F = np.array([[0, 1, 0], [b, a, 0], [0, 0, 0]])
        C = np.array([b, a, 1.0])
        obs = np.stack([C, C @ F, C @ F @ F])
        assert np.linalg.det(obs) == pytest.approx(-(b**3), abs=1e-12)


def test_paper_set_matches_its_closed_form_solution():
    """docs/equations.md, section 2: the five unknowns in closed form agree with P^-1 q."""
    rng = np.random.default_rng(3)
    for _ in range(20):
        t = rng.uniform(0.05, 3.0)
        Y, V, z = rng.normal(size=(1, 3)), rng.normal(size=(1, 1)), rng.normal(size=1)
        mom = Moments(Y=Y, V=V, z=z)
        gamma = np.linalg.solve(PAPER.exact_matrix(t, A, B), PAPER.rhs(t, A, B, mom)[0])
        F = t * z[0] - Y[0, 0] - A * Y[0, 1] + V[0, 0]
        xdot = (Y[0, 2] + 2 * F / B) / t**2
        x = (z[0] - A * xdot) / B
        x_int = t * x - F / B
        x0 = Y[0, 1] + x - t * xdot
        xdot0 = xdot - Y[0, 0]
        np.testing.assert_allclose(gamma, [x_int, x, xdot, x0, xdot0], rtol=0, atol=2e-13)
