r"""Quadratures of the moments over one sample interval.

On the interval [s0, s0 + h] the held force v is constant and z = y - v = b x + a xdot is
smooth (the jump of y at each command change lies entirely in v). A quadrature here is a rule

.. math::
    \mu_j = \int_0^h \sigma^j z(s_0 + \sigma)\,d\sigma
          \approx \alpha_j z(s_0) + \beta_j z(s_0 + h) + \gamma_j v, \qquad j = 0, 1, \dots

given by its weights (alpha, beta, gamma); :func:`shift` turns local moments into increments of
the window moments int s^n z ds by the binomial theorem. The held force itself is integrated
exactly by the estimator.

* :class:`Trapezoid`: alpha_j = h/2 [j = 0], beta_j = h^(j+1)/2, gamma_j = 0.
  Model-free, O(h^2) overall.
* :class:`ExactZoh`: z is interpolated by the plant's own motion under the held force, the unique
  trajectory of x_ddot = a x_dot + b x + v through z(s0) and z(s0 + h). Exact for the plant it
  assumes, so the moments are exact up to rounding; it uses a and b, as the equations do. Its
  weights are well conditioned for any spring, and come for many interval lengths at once
  (irregular timestamps).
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


def powers(x: np.ndarray, n: int) -> np.ndarray:
    """x^0 .. x^(n-1) for each x, shape (len(x), n): one multiplication per power, not pow()
    (which costs many: whole blocks of irregular intervals take their powers here)."""
    x = np.asarray(x, dtype=float).reshape(-1)
    out = np.empty((x.size, n))
    out[:, 0] = 1.0
    for k in range(1, n):
        np.multiply(out[:, k - 1], x, out=out[:, k])
    return out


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

    def weights_many(self, h: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(alpha, beta, gamma), each of shape (len(h), n), for many interval lengths at once."""
        h = np.asarray(h, dtype=float).reshape(-1, 1)
        j = np.arange(n)
        alpha = np.where(j == 0, 0.5 * h, 0.0)
        return alpha, 0.5 * h * h**j, np.zeros((h.size, n))


class ExactZoh:
    r"""Interpolate z by the plant's motion under the held force: exact moments for that plant.

    Parameters
    ----------
    a, b : float
        The normalised plant coefficients (1/s and 1/s^2); b != 0.

    Notes
    -----
    The weights are computed in the basis of w = z + v = xddot, not of the state [x, xdot].
    Under a held force w solves the homogeneous equation w'' = a w' + b w, so on an interval

    .. math::
        w(\sigma) = w_0 f(\sigma) + \frac{w_1 - w_0 f(h)}{e(h)}\,e(\sigma),

    with f, e the columns of Psi(sigma) = exp(A sigma), A = [[0, 1], [b, a]] (f(0) = 1, f'(0) = 0;
    e(0) = 0, e'(0) = 1). With F_j, E_j = int_0^h sigma^j (f, e) dsigma:

    .. math::
        \beta_j = E_j / e(h), \qquad \alpha_j = F_j - f(h)\,\beta_j .

    gamma_j = alpha_j + beta_j - h^(j+1)/(j+1) would cancel (it is O(b h^(j+3))): it is the moment
    of minus g = 1 - phi_0 - phi_1, the interpolation error of the constant, which solves
    g'' = a g' + b g - b with g(0) = g(h) = 0. With p the solution from p(0) = p'(0) = 0 and
    P_j = int_0^h sigma^j p, g = p - p(h) e / e(h), so gamma_j = p(h) beta_j - P_j. f, e and p
    are the first row of exp(G sigma), G = [[0, 1, 0], [b, a, -b], [0, 0, 0]].

    e(h) is about h for every plant, so nothing is divided by b: the former basis [x, xdot]
    inverted [C; C Phi(h)], whose condition grows like 1/(h b^2) and cost a weak spring
    (k = 1e-3 N/m) 6 mm. Psi and the matrix moments M_j = int_0^h sigma^j Psi are a power series
    in h after scaling h by 2^-s, then s doublings (:class:`MatrixMoments`), for any number of
    interval lengths at once (:meth:`weights_many`).
    """

    name = "exact-zoh"

    def __init__(self, a: float, b: float) -> None:
        self.a, self.b = float(a), float(b)
        self._G = np.array([[0.0, 1.0, 0.0], [self.b, self.a, -self.b], [0.0, 0.0, 0.0]])
        self._moments: dict[int, MatrixMoments] = {}
        self._cached: tuple[float, int, tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None

    def weights(self, h: float, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(alpha, beta, gamma), each of shape (n,), for one interval of h s."""
        # Intervals are uniform up to the rounding of t_k - t_{k-1}: keep the weights of the last
        # interval length, and recompute only when it really changes.
        c = self._cached
        if c is None or c[1] != n or abs(h - c[0]) > 1e-9 * c[0]:
            alpha, beta, gamma = self.weights_many(np.array([float(h)]), n)
            self._cached = c = (h, n, (alpha[0], beta[0], gamma[0]))
        return c[2]

    def weights_many(self, h: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(alpha, beta, gamma), each of shape (len(h), n), for many interval lengths at once."""
        h = np.asarray(h, dtype=float).reshape(-1)
        if n not in self._moments:
            self._moments[n] = MatrixMoments(self._G, n)
        Psi, M = self._moments[n](h)
        f_h, e_h, p_h = Psi[:, 0, 0, None], Psi[:, 0, 1, None], Psi[:, 0, 2, None]
        beta = M[:, :, 0, 1] / e_h
        alpha = M[:, :, 0, 0] - f_h * beta
        gamma = p_h * beta - M[:, :, 0, 2]
        return alpha, beta, gamma


# Terms of the power series of Psi and M_j, on a step scaled to ||A h||_1 <= _SERIES_RADIUS:
# the first omitted term is below 0.5^17 / 17! = 2e-20 relative.
_SERIES_RADIUS = 0.5
_SERIES_TERMS = 17


class MatrixMoments:
    """Psi(h) = exp(A h) and M_j(h) = int_0^h sigma^j Psi(sigma) dsigma, j < n, for many h at once.

    A power series on h 2^-s with ||A h 2^-s||_1 <= 1/2, then s doublings: Psi(2h) = Psi(h)^2 and
    M_j(2h) = M_j(h) + sum_i C(j, i) h^(j-i) M_i(h) Psi(h) (the second half, shifted by h). The
    series' coefficients A^k / k! and A^k / (k! (k + j + 1)) are computed once.
    """

    def __init__(self, A: np.ndarray, n: int) -> None:
        self.d, self.n = d, _ = len(A), n
        self._norm = float(np.linalg.norm(A, 1))
        powers = [np.eye(d)]
        for k in range(1, _SERIES_TERMS):
            powers.append(powers[-1] @ A / k)
        self._P = np.stack(powers).reshape(_SERIES_TERMS, d * d)  # A^k / k!
        k, j = np.arange(_SERIES_TERMS), np.arange(n)
        coef = 1.0 / (k[:, None] + j[None, :] + 1.0)  # (K, n)
        self._C = (coef[:, :, None] * self._P[:, None, :]).reshape(_SERIES_TERMS, n * d * d)
        self._binom = _shift_tables(n)[0]
        self._jmi = (j[:, None] - j[None, :]).clip(0)

    def __call__(self, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Arrays of shape (len(h), d, d) and (len(h), n, d, d)."""
        h = np.asarray(h, dtype=float).reshape(-1)
        s = np.zeros(h.size, dtype=int)
        if self._norm > 0:
            s = np.maximum(0, np.ceil(np.log2(np.maximum(self._norm * h, 1e-300) / _SERIES_RADIUS))).astype(int)
        if not s.any():
            return self._series(h)
        d, n = self.d, self.n
        Psi, M = np.empty((h.size, d, d)), np.empty((h.size, n, d, d))
        for sk in np.unique(s):
            idx = np.flatnonzero(s == sk)
            hs = h[idx] / 2.0 ** int(sk)
            psi, m = self._series(hs)
            for _ in range(int(sk)):
                # the second half [hs, 2 hs]: int (hs + sigma)^j Psi(sigma) dsigma Psi(hs)
                hp = hs[:, None, None] ** self._jmi  # hs^(j-i)
                shifted = np.einsum("ji,rji,ripq->rjpq", self._binom, hp, m)
                m = m + shifted @ psi[:, None]
                psi = psi @ psi
                hs = 2.0 * hs
            Psi[idx], M[idx] = psi, m
        return Psi, M

    def _series(self, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d, n = self.d, self.n
        hk = powers(h, max(_SERIES_TERMS, n + 1))  # (N, K): h^k
        psi = (hk[:, :_SERIES_TERMS] @ self._P).reshape(-1, d, d)
        # M_j = sum_k A^k / k! h^(k+j+1) / (k+j+1)
        m = (hk[:, :_SERIES_TERMS] @ self._C).reshape(-1, n, d * d) * hk[:, 1 : n + 1, None]
        return psi, m.reshape(-1, n, d, d)


QUADRATURES = ("trapezoid", "exact-zoh")


def make_quadrature(name: str, a: float, b: float):
    """The quadrature called ``name`` for the plant (a, b)."""
    if name == "trapezoid":
        return Trapezoid()
    if name == "exact-zoh":
        return ExactZoh(a, b)
    raise ValueError(f"quadrature must be one of {QUADRATURES}, got {name!r}")


def shift(s0: float | np.ndarray, n: int) -> np.ndarray:
    """T with T[m, j] = C(m, j) s0^(m - j): int_{s0}^{s0+h} s^m f = sum_j T[m, j] mu_j.

    ``s0`` a float gives T (n, n); an array of ages (k,) gives one T per age, (k, n, n).
    """
    binom, power = _shift_tables(n)
    if np.ndim(s0):
        return binom * np.asarray(s0, dtype=float)[:, None, None] ** power
    return binom * float(s0) ** power


_SHIFT_TABLES: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _shift_tables(n: int) -> tuple[np.ndarray, np.ndarray]:
    if n not in _SHIFT_TABLES:
        m, j = np.indices((n, n))
        binom = np.array([[comb(int(a), int(b)) if b <= a else 0 for b in range(n)] for a in range(n)], dtype=float)
        _SHIFT_TABLES[n] = (binom, np.where(j <= m, m - j, 0).astype(float))
    return _SHIFT_TABLES[n]
