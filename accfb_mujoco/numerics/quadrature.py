r"""Quadratures of the moments over one sample interval.

On the interval [s0, s0 + h] the held force v is constant and z = y - v = b x + a xdot is
smooth (the jump of y at each command change lies entirely in v). A quadrature here is a rule

.. math::
    \mu_j = \int_0^h \sigma^j z(s_0 + \sigma)\,d\sigma
          \approx \alpha_j z(s_0) + \beta_j z(s_0 + h) + \gamma_j v, \qquad j = 0, 1, \dots

given by its weights (alpha, beta, gamma); :func:`shift` turns local moments into increments of
the window moments int s^n z ds by the binomial theorem. The held force itself is integrated
exactly by the estimator.

* :class:`Trapezoid` (default): alpha_j = h/2 [j = 0], beta_j = h^(j+1)/2, gamma_j = 0.
  Model-free, O(h^2) overall.
* :class:`ExactZoh`: z is interpolated by the plant's own motion under the held force, the unique
  trajectory of x_ddot = a x_dot + b x + v through z(s0) and z(s0 + h). Exact for the plant it
  assumes, so the moments are exact up to rounding; it uses a and b, as the equations do.
"""

from __future__ import annotations

from math import comb

import numpy as np


def expm(M: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a Taylor series (small matrices)."""
    norm = float(np.linalg.norm(M, 1))
    squarings = max(0, int(np.ceil(np.log2(norm))) + 1) if norm > 0.5 else 0
    X = M / 2.0**squarings
    E = np.eye(len(M))
    term = np.eye(len(M))
    for n in range(1, 24):
        term = term @ X / n
        E = E + term
    for _ in range(squarings):
        E = E @ E
    return E


def zoh_step(a: float, b: float, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact (Phi, Gamma) of d/dt [x, xdot] = [[0, 1], [b, a]] [x, xdot] + [0, 1] v over h s."""
    M = np.zeros((3, 3))
    M[:2, :2] = [[0.0, 1.0], [b, a]]
    M[1, 2] = 1.0
    E = expm(M * h)
    return E[:2, :2], E[:2, 2]


class Trapezoid:
    """The trapezoidal rule on z: model-free, O(h^2)."""

    name = "trapezoid"

    def weights(self, h: float, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        j = np.arange(n)
        alpha = np.where(j == 0, 0.5 * h, 0.0)
        beta = 0.5 * h * h**j
        return alpha, beta, np.zeros(n)


class ExactZoh:
    """Interpolate z by the plant's motion under the held force: exact moments for that plant.

    Parameters
    ----------
    a, b : float
        The normalised plant coefficients (1/s and 1/s^2); b != 0.
    nodes : int
        Gauss-Legendre nodes used once per interval length to compute the weights.
    """

    name = "exact-zoh"

    def __init__(self, a: float, b: float, nodes: int = 24) -> None:
        self.a, self.b = float(a), float(b)
        self._nodes = nodes
        self._cached: tuple[float, int, tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None

    def weights(self, h: float, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        # Intervals are uniform up to the rounding of t_k - t_{k-1}: keep the weights of the last
        # interval length, and recompute only when it really changes.
        c = self._cached
        if c is None or c[1] != n or abs(h - c[0]) > 1e-9 * c[0]:
            self._cached = c = (h, n, self._weights(h, n))
        return c[2]

    def _weights(self, h: float, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        a, b = self.a, self.b
        C = np.array([b, a])  # z = C [x, xdot]
        x, w = np.polynomial.legendre.leggauss(self._nodes)
        sigma, w = 0.5 * h * (x + 1.0), 0.5 * h * w
        # z(sigma) = C Phi(sigma) X0 + C Gamma(sigma) v, at the nodes
        steps = [zoh_step(a, b, s) for s in sigma]
        CPhi = np.array([C @ Phi for Phi, _ in steps])  # (nodes, 2)
        CGamma = np.array([C @ G for _, G in steps])  # (nodes,)
        Phi_h, Gamma_h = zoh_step(a, b, h)
        # X0 from the two boundary values: [C; C Phi(h)] X0 = [z0; z1 - C Gamma(h) v]
        Minv = np.linalg.inv(np.array([C, C @ Phi_h]))
        powers = sigma[None, :] ** np.arange(n)[:, None]  # (n, nodes)
        R = (powers * w) @ CPhi  # int sigma^j C Phi(sigma)
        S = (powers * w) @ CGamma  # int sigma^j C Gamma(sigma)
        alpha_beta = R @ Minv  # (n, 2)
        gamma = S - alpha_beta[:, 1] * (C @ Gamma_h)
        return alpha_beta[:, 0].copy(), alpha_beta[:, 1].copy(), gamma


QUADRATURES = ("trapezoid", "exact-zoh")


def make_quadrature(name: str, a: float, b: float):
    """The quadrature called ``name`` for the plant (a, b)."""
    if name == "trapezoid":
        return Trapezoid()
    if name == "exact-zoh":
        return ExactZoh(a, b)
    raise ValueError(f"quadrature must be one of {QUADRATURES}, got {name!r}")


def shift(s0: float, n: int) -> np.ndarray:
    """T with T[m, j] = C(m, j) s0^(m - j): int_{s0}^{s0+h} s^m f = sum_j T[m, j] mu_j."""
    binom, power = _shift_tables(n)
    return binom * float(s0) ** power


_SHIFT_TABLES: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _shift_tables(n: int) -> tuple[np.ndarray, np.ndarray]:
    if n not in _SHIFT_TABLES:
        m, j = np.indices((n, n))
        binom = np.array([[comb(int(a), int(b)) if b <= a else 0 for b in range(n)] for a in range(n)], dtype=float)
        _SHIFT_TABLES[n] = (binom, np.where(j <= m, m - j, 0).astype(float))
    return _SHIFT_TABLES[n]
