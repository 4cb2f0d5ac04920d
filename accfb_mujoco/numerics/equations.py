r"""Sets of linear equations P(t) gamma = q(t) that give the state from acceleration alone.

The plant is normalised as (docs/equations.md, section 1)

.. math::
    \ddot x = a \dot x + b x + v, \qquad a = -c/m, \quad b = -k/m, \quad v = u/m,
    \qquad y = \ddot x .

Every equation holds exactly at every t > 0 of a window that starts at t = 0 (time is counted
from the window's start). Its right-hand side uses only the window's moments

.. math::
    Y_n(t) = \int_0^t \tau^n y(\tau)\,d\tau, \qquad V_n(t) = \int_0^t \tau^n v(\tau)\,d\tau,

and the continuous part z(t) = y(t) - v(t) = b x + a \dot x of the latest sample.

An :class:`EquationSet` is a matrix P(t) and a right-hand side q(t) built from those moments;
the estimator (:mod:`accfb_mujoco.numerics.estimator`) solves any of them the same way.

Sets with an accelerometer bias beta (y = xddot + beta) need the moments of the constant 1,
U_n = int tau^n dtau = t^(n+1)/(n+1), in P(t). The estimator passes the ones its quadrature
gives (:mod:`accfb_mujoco.numerics.quadrature`), so that the bias is integrated by the same rule as y.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Moments:
    """The window's running integrals, each of shape (n_runs,) or (n_runs, n).

    Y[..., n] is the integral of tau^n y in (m/s^2) s^(n+1); V[:, n] the integral of tau^n v;
    z is y - v at the latest sample in m/s^2 (equal to b x + a xdot).
    """

    Y: np.ndarray
    V: np.ndarray
    z: np.ndarray


def exact_constant_moments(t: float, n: int) -> np.ndarray:
    """U_k = int_0^t tau^k dtau = t^(k+1)/(k+1), k < n."""
    k = np.arange(1, n + 1)
    return t**k / k


@dataclass(frozen=True)
class EquationSet:
    """A set of n independent linear equations in n unknowns.

    Attributes
    ----------
    name : str
        The name used on the command line.
    unknowns : tuple of str
        Names of the entries of gamma, in order. Every set has at least
        ``x_int`` (m*s), ``x`` (m), ``xdot`` (m/s), ``x0`` (m) and ``xdot0`` (m/s).
    n_y_moments, n_v_moments : int
        How many moments Y_0.. and V_0.. the right-hand side uses.
    matrix : callable (t, a, b, U) -> ndarray (n, n)
        P(t), the same for every run; U holds the moments of the constant 1 (see above). For an
        array of times t of shape (M,) and U of shape (M, n), the M matrices, shape (M, n, n).
    rhs : callable (t, a, b, Moments) -> ndarray (n_runs, n)
        q(t), one row per run. Moments may carry leading axes (Y[..., j]); t broadcasts against z.
    determinant : callable (t, a, b) -> float
        det P(t) in closed form (with the exact moments of 1), for the solvability check.

    Examples
    --------
    The three sets, and P(t) of the integral set at t = 0.5 s for a = -c/m = -2 1/s and
    b = -k/m = -4 1/s^2:

    >>> from accfb_mujoco import EQUATION_SETS, INTEGRAL, INTEGRAL_BIAS
    >>> list(EQUATION_SETS)
    ['paper', 'integral', 'integral-bias']
    >>> INTEGRAL.unknowns, INTEGRAL_BIAS.unknowns[-1]
    (('x_int', 'W', 'x', 'xdot', 'x0', 'xdot0'), 'beta')
    >>> INTEGRAL.exact_matrix(0.5, -2.0, -4.0).shape  # one row and column per unknown
    (6, 6)
    """

    name: str
    unknowns: tuple[str, ...]
    n_y_moments: int
    n_v_moments: int
    matrix: Callable[[float, float, float, np.ndarray], np.ndarray]
    rhs: Callable[[float, float, float, Moments], np.ndarray]
    determinant: Callable[[float, float, float], float]

    def index(self, unknown: str) -> int:
        return self.unknowns.index(unknown)

    def exact_matrix(self, t: float, a: float, b: float) -> np.ndarray:
        """P(t) with the exact moments of the constant 1."""
        return self.matrix(t, a, b, exact_constant_moments(t, self.n_y_moments))


def _matrix(rows: list) -> np.ndarray:
    """P from rows of scalar or array entries: (n, n) for a scalar t, (..., n, n) for an array of times."""
    try:
        return np.array(rows, dtype=float)  # every entry a scalar
    except ValueError:
        pass
    shape = np.broadcast_shapes(*(np.shape(e) for row in rows for e in row))
    out = np.empty((*shape, len(rows), len(rows[0])))
    for i, row in enumerate(rows):
        for j, e in enumerate(row):
            out[..., i, j] = e
    return out


# ---------------------------------------------------------------------------------------------
# The paper's set, eqs. (1)-(11) of Delpoux et al., as reconstructed in docs/equations.md, section 2.
# gamma = [int x, x, xdot, x(0), xdot(0)]


def _paper_matrix(t: float, a: float, b: float, U: np.ndarray) -> np.ndarray:
    # eq. (9): P(t) gamma = q(t)
    return _matrix(
        [
            [0.0, b, a, 0.0, 0.0],  # row 1, eq. (7), the plant: b x + a xdot = y - v
            [0.0, 0.0, 1.0, 0.0, -1.0],  # row 2, integrate y:  xdot - xdot(0) = int y
            [-b, b * t, 0.0, 0.0, 0.0],  # row 3, eq. (6):     b (t x - int x) = F(t)
            [0.0, -1.0, t, 1.0, 0.0],  # row 4, t y:          t xdot - x + x(0) = int tau y
            [2.0, -2.0 * t, t * t, 0.0, 0.0],  # row 5, t^2 y: t^2 xdot - 2 t x + 2 int x = int tau^2 y
        ]
    )


def _paper_rhs(t: float, a: float, b: float, mom: Moments) -> np.ndarray:
    Y, V, z = mom.Y, mom.V, mom.z
    # eq. (10): F(t) = t y - int y - a int tau y - t v + int v, with y - v = z
    F = t * z - Y[..., 0] - a * Y[..., 1] + V[..., 0]
    # eq. (10): q(t)
    return np.stack([z, Y[..., 0], F, Y[..., 1], Y[..., 2]], axis=-1)


PAPER = EquationSet(
    name="paper",
    unknowns=("x_int", "x", "xdot", "x0", "xdot0"),
    n_y_moments=3,
    n_v_moments=1,
    matrix=_paper_matrix,
    rhs=_paper_rhs,
    # Remark 1 (our normalisation): det P(t) = -b^2 t^2
    determinant=lambda t, a, b: -(b**2) * t**2,
)


# ---------------------------------------------------------------------------------------------
# The integral set (docs/equations.md, section 3; the paper's Remark 2 carried further): y only inside integrals.
# gamma = [int x, W = int tau x, x, xdot, x(0), xdot(0)]


def _integral_matrix(t: float, a: float, b: float, U: np.ndarray) -> np.ndarray:
    return _matrix(
        [
            # integrate y:                     xdot - xdot(0) = Y0
            [0.0, 0.0, 0.0, 1.0, 0.0, -1.0],
            # integrate y twice:              x - x(0) - t xdot(0) = t Y0 - Y1
            [0.0, 0.0, 1.0, 0.0, -1.0, -t],
            # multiply y by t^2, integrate:   t^2 xdot - 2 t x + 2 int x = Y2
            [2.0, 0.0, -2.0 * t, t * t, 0.0, 0.0],
            # integrate the plant:            a x - a x(0) + b int x = Y0 - V0
            [b, 0.0, a, 0.0, -a, 0.0],
            # multiply the plant by t:        a t x - a int x + b W = Y1 - V1
            [-a, b, a * t, 0.0, 0.0, 0.0],
            # multiply y by t^3, integrate:   t^3 xdot - 3 t^2 x + 6 W = Y3
            [0.0, 6.0, -3.0 * t * t, t**3, 0.0, 0.0],
        ]
    )


def _integral_rhs(t: float, a: float, b: float, mom: Moments) -> np.ndarray:
    Y, V = mom.Y, mom.V
    return np.stack(
        [Y[..., 0], t * Y[..., 0] - Y[..., 1], Y[..., 2], Y[..., 0] - V[..., 0], Y[..., 1] - V[..., 1], Y[..., 3]],
        axis=-1,
    )


INTEGRAL = EquationSet(
    name="integral",
    unknowns=("x_int", "W", "x", "xdot", "x0", "xdot0"),
    n_y_moments=4,
    n_v_moments=2,
    matrix=_integral_matrix,
    rhs=_integral_rhs,
    # docs/equations.md, section 3: det P(t) = -b^2 t^4
    determinant=lambda t, a, b: -(b**2) * t**4,
)


# ---------------------------------------------------------------------------------------------
# The integral set with an unknown constant accelerometer bias beta: y = xddot + beta.
# gamma = [int x, W = int tau x, Z = int tau^2 x, x, xdot, x(0), xdot(0), beta]
#
# beta adds beta U_n to every moment of y. One more equation from the moments already used
# is not enough: the plant integrated twice depends on the six above. Multiplying the plant by
# t^2 and y by t^4 adds two independent equations and one more unknown, Z.


def _bias_matrix(t: float, a: float, b: float, U: np.ndarray) -> np.ndarray:
    return _matrix(
        [
            # integrate y:                    xdot - xdot(0) + beta U0 = Y0
            [0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, U[..., 0]],
            # integrate y twice:              x - x(0) - t xdot(0) + beta (t U0 - U1) = t Y0 - Y1
            [0.0, 0.0, 0.0, 1.0, 0.0, -1.0, -t, t * U[..., 0] - U[..., 1]],
            # multiply y by t^2, integrate:   t^2 xdot - 2 t x + 2 int x + beta U2 = Y2
            [2.0, 0.0, 0.0, -2.0 * t, t * t, 0.0, 0.0, U[..., 2]],
            # integrate the plant:            a x - a x(0) + b int x + beta U0 = Y0 - V0
            [b, 0.0, 0.0, a, 0.0, -a, 0.0, U[..., 0]],
            # multiply the plant by t:        a t x - a int x + b W + beta U1 = Y1 - V1
            [-a, b, 0.0, a * t, 0.0, 0.0, 0.0, U[..., 1]],
            # multiply y by t^3, integrate:   t^3 xdot - 3 t^2 x + 6 W + beta U3 = Y3
            [0.0, 6.0, 0.0, -3.0 * t * t, t**3, 0.0, 0.0, U[..., 3]],
            # multiply the plant by t^2:      a t^2 x - 2 a W + b Z + beta U2 = Y2 - V2
            [0.0, -2.0 * a, b, a * t * t, 0.0, 0.0, 0.0, U[..., 2]],
            # multiply y by t^4, integrate:   t^4 xdot - 4 t^3 x + 12 Z + beta U4 = Y4
            [0.0, 0.0, 12.0, -4.0 * t**3, t**4, 0.0, 0.0, U[..., 4]],
        ]
    )


def _bias_rhs(t: float, a: float, b: float, mom: Moments) -> np.ndarray:
    Y, V = mom.Y, mom.V
    return np.stack(
        [
            Y[..., 0],
            t * Y[..., 0] - Y[..., 1],
            Y[..., 2],
            Y[..., 0] - V[..., 0],
            Y[..., 1] - V[..., 1],
            Y[..., 3],
            Y[..., 2] - V[..., 2],
            Y[..., 4],
        ],
        axis=-1,
    )


INTEGRAL_BIAS = EquationSet(
    name="integral-bias",
    unknowns=("x_int", "W", "Z", "x", "xdot", "x0", "xdot0", "beta"),
    n_y_moments=5,
    n_v_moments=3,
    matrix=_bias_matrix,
    rhs=_bias_rhs,
    # with the exact moments of 1: det P(t) = -b^3 t^9 / 30
    determinant=lambda t, a, b: -(b**3) * t**9 / 30.0,
)


EQUATION_SETS: dict[str, EquationSet] = {s.name: s for s in (PAPER, INTEGRAL, INTEGRAL_BIAS)}


def condition_numbers(eq: EquationSet, t: np.ndarray, a: float, b: float) -> np.ndarray:
    """2-norm condition number of P(t) (exact moments of 1) at each window time in ``t``.

    The entries grow as powers of t up to t^3 (t^4 with the bias), so cond P is large both just
    after t = 0, where P is nearly singular, and late in a long window.
    """
    return np.array([np.linalg.cond(eq.exact_matrix(float(ti), a, b)) for ti in np.atleast_1d(t)])
