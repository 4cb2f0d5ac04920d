r"""Rest-to-rest tracking through the flat output, with state feedback on the estimated state.

A controllable single-input system x' = A x + B u has the flat output F = lambda^T x,

.. math::
    \lambda^T = e_n^T [B, AB, \dots, A^{n-1}B]^{-1}, \qquad
    F^{(j)} = \lambda^T A^j x \ (j < n), \qquad F^{(n)} = \lambda^T A^n x + u,

so with T = [lambda^T; lambda^T A; ...; lambda^T A^(n-1)], x = T^-1 [F, F', ..., F^(n-1)] and
u = F^(n) - lambda^T A^n x. A polynomial F*(t) of degree 2n + 1 with derivatives 1 ... n zero at
both ends (p(s) = s^(n+1) sum_k binom(n+k, k) (1-s)^k, s = t / duration), scaled so that the
controlled cart ends at ``distance``, gives the reference x*(t) and its feed-forward u*(t) in
closed form. For the slider (n = 2) F = m x and p is the quintic 10 s^3 - 15 s^4 + 6 s^5.

The tracking law (the general eq. (13)), with xi = int (q_c_hat - q_c*) dt the integral action on
the controlled cart:

.. math::
    u = u^* - K (\hat x - x^*) - k_I\,\xi,

[K, k_I] by pole placement (Ackermann's formula) on the augmented system
[[A, 0], [e_c^T, 0]], [B; 0]: the tracking error then has the n + 1 chosen poles (default all at
-5 1/s). For the slider this is the exact law of eq. (13) with s^3 + k2 s^2 + k1 s + k0 = (s + 5)^3.
Before an estimate exists, the law applies u* alone.

Run:  python -c "from accfb_mujoco.numerics.flatness import *; print(flat_output([[0, 1], [-4, -2]], [0, 1]))"
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from math import comb

import numpy as np
from numpy.polynomial import Polynomial

from .controller import DEFAULT_POLE
from .statespace import controllability_matrix


def flat_output(A, B) -> np.ndarray:
    """lambda with F = lambda^T x the flat output: the last row of the inverse controllability matrix."""
    A = np.atleast_2d(np.asarray(A, dtype=float))
    Ctrb = controllability_matrix(A, B)
    if np.linalg.matrix_rank(Ctrb) < A.shape[0]:
        raise ValueError("the system is not controllable from its input: it has no flat output")
    return np.linalg.solve(Ctrb.T, np.eye(A.shape[0])[-1])


def rest_to_rest_polynomial(n: int) -> Polynomial:
    """p of degree 2n + 1 with p(0) = 0, p(1) = 1 and derivatives 1 ... n zero at 0 and 1."""
    one_minus = Polynomial([1.0, -1.0])
    tail = sum((comb(n + k, k) * one_minus**k for k in range(n + 1)), Polynomial([0.0]))
    return Polynomial([0.0] * (n + 1) + [1.0]) * tail


@functools.cache
def _flat_polynomials(n: int) -> tuple[tuple[Polynomial, ...], Polynomial]:
    """The rest-to-rest polynomial's derivatives 0 ... n and its integral, made once per order (they
    cost milliseconds to build: a live loop evaluates the reference at every sample)."""
    p = [rest_to_rest_polynomial(n)]
    for _ in range(n):
        p.append(p[-1].deriv())
    return tuple(p), p[0].integ()


def place(A, B, poles) -> np.ndarray:
    """K with eig(A - B K) = poles, by Ackermann's formula (single input)."""
    A = np.atleast_2d(np.asarray(A, dtype=float))
    n = A.shape[0]
    poles = np.asarray(poles, dtype=complex)
    if poles.size != n:
        raise ValueError(f"need {n} poles, got {poles.size}")
    coeffs = np.real(np.poly(poles))  # s^n + a_(n-1) s^(n-1) + ... + a_0
    phi = np.zeros_like(A)
    for c in coeffs:  # Horner: phi(A)
        phi = phi @ A + c * np.eye(n)
    return np.linalg.solve(controllability_matrix(A, B).T, np.eye(n)[-1]) @ phi


def _columns_times(M: np.ndarray, V: np.ndarray) -> np.ndarray:
    """(M @ V).T for V (j, K), summed over j in a fixed order: the same bits for any K, so that x*(t)
    at one time is its value on a whole grid (a matrix product goes through BLAS, whose kernels
    sum in an order that depends on the shapes). M (i, j) gives (K, i); M (j,) gives (K,)."""
    out = V[0][:, None] * M[..., 0]
    for j in range(1, V.shape[0]):
        out = out + V[j][:, None] * M[..., j]
    return out if M.ndim == 2 else out[:, 0]


@dataclass(frozen=True)
class FlatSample:
    """The reference at times t (shape (K,)): x* (K, n), u* (K,) in N, q_int* (K,) the controlled
    cart's position integral in m*s since t = 0."""

    x: np.ndarray
    u: np.ndarray
    q_int: np.ndarray


@dataclass(frozen=True)
class FlatTracking:
    """Flat-output reference and state feedback for x' = A x + B u, tracking position state ``controlled``.

    Parameters
    ----------
    A : (n, n) array, B : (n,) array
    controlled : int
        Index of the controlled cart's position in x (default: the last cart, n/2 - 1).
    distance : float
        Where the controlled cart goes, in m (from 0 at rest).
    duration : float
        Duration of the move in s (> 0); then a hold.
    poles : tuple of float or None
        The n + 1 closed-loop poles in 1/s (default all at -5).
    """

    A: np.ndarray
    B: np.ndarray
    controlled: int | None = None
    distance: float = 1.0
    duration: float = 2.0
    poles: tuple[float, ...] | None = None
    lam: np.ndarray = field(init=False, repr=False)
    T_inv: np.ndarray = field(init=False, repr=False)
    scale: float = field(init=False)
    K: np.ndarray = field(init=False)
    k_I: float = field(init=False)

    def __post_init__(self) -> None:
        A = np.atleast_2d(np.asarray(self.A, dtype=float))
        B = np.asarray(self.B, dtype=float).reshape(-1)
        n = A.shape[0]
        c = n // 2 - 1 if self.controlled is None else int(self.controlled)
        if not 0 <= c < n:
            raise ValueError(f"controlled must index a state 0 ... {n - 1}, got {c}")
        if not (np.isfinite(self.duration) and self.duration > 0 and np.isfinite(self.distance)):
            raise ValueError(
                f"need a finite duration > 0 s and a finite distance, got {self.duration}, {self.distance}"
            )
        poles = tuple(self.poles) if self.poles is not None else (DEFAULT_POLE,) * (n + 1)
        if len(poles) != n + 1 or not all(np.isfinite(p) and np.real(p) < 0 for p in poles):
            raise ValueError(f"need {n + 1} finite poles with negative real part in 1/s, got {poles}")
        lam = flat_output(A, B)
        T = np.vstack([lam @ np.linalg.matrix_power(A, j) for j in range(n)])
        T_inv = np.linalg.inv(T)
        # at rest x = T^-1 [F, 0, ..., 0]: the controlled cart sits at T_inv[c, 0] F
        if abs(T_inv[c, 0]) < 1e-12 * np.max(np.abs(T_inv)):
            raise ValueError("the controlled cart does not move at rest with the flat output: choose another")
        Aa = np.zeros((n + 1, n + 1))
        Aa[:n, :n], Aa[n, c] = A, 1.0
        Ka = place(Aa, np.concatenate([B, [0.0]]), poles)
        for name, value in (
            ("A", A),
            ("B", B),
            ("controlled", c),
            ("poles", poles),
            ("lam", lam),
            ("T_inv", T_inv),
            ("scale", self.distance / T_inv[c, 0]),
            ("K", Ka[:n]),
            ("k_I", float(Ka[n])),
        ):
            object.__setattr__(self, name, value)

    def flat(self, t) -> np.ndarray:
        """F*(t) and its derivatives 0 ... n, shape (n + 1, K); plus its integral as row n + 1."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        n, Tm = self.A.shape[0], self.duration
        p, integ = _flat_polynomials(n)
        s = np.clip(t / Tm, 0.0, 1.0)
        rows = [self.scale * p[0](s)]
        for j in range(1, n + 1):
            rows.append(np.where((t > 0) & (t < Tm), self.scale * p[j](s) / Tm**j, 0.0))
        integral = self.scale * (Tm * integ(s) + np.maximum(t - Tm, 0.0))
        return np.vstack(rows + [integral])

    def __call__(self, t) -> FlatSample:
        """x*(t) = T^-1 [F*, ..., F*^(n-1)], u*(t) = F*^(n) - lambda^T A^n x*, and int q_c*."""
        n = self.A.shape[0]
        Fs = self.flat(t)
        x = _columns_times(self.T_inv, Fs[:n])
        u = Fs[n] - _columns_times(self.lam @ np.linalg.matrix_power(self.A, n), x.T)
        # int_0^t x* = T^-1 [int F*, F*, ..., F*^(n-2)] (every derivative of F* is 0 at t = 0)
        x_int = _columns_times(self.T_inv, np.vstack([Fs[n + 1], Fs[: n - 1]]))
        return FlatSample(x=x, u=u, q_int=x_int[:, self.controlled_index])

    @property
    def controlled_index(self) -> int:
        return self.A.shape[0] // 2 - 1 if self.controlled is None else int(self.controlled)

    def control(self, x_ref: np.ndarray, u_ref: float, q_int_ref: float, x_hat, q_int_hat) -> np.ndarray:
        """u = u* - K (x_hat - x*) - k_I (int q_c_hat - int q_c*), in N; feed-forward u* when x_hat is None.

        x_hat is (n_runs, n) and q_int_hat (n_runs,) the controlled cart's estimated position integral since t = 0.
        """
        if x_hat is None:
            return np.atleast_1d(np.asarray(u_ref, dtype=float))
        with np.errstate(over="ignore", invalid="ignore"):  # a diverging loop shows as inf, not a warning
            return self.law(x_ref, u_ref, q_int_ref, x_hat, q_int_hat)

    def law(self, x_ref: np.ndarray, u_ref: float, q_int_ref: float, x_hat, q_int_hat) -> np.ndarray:
        """:meth:`control` given an estimate, without its np.errstate: for a caller that silences
        numpy's overflow warnings itself (the closed loop, once for the whole run)."""
        # K (x_hat - x*) one state at a time, in a fixed order: a matrix-vector product goes
        # through BLAS, whose kernels sum in an order that depends on the number of runs, so
        # a run alone would differ from its run in a batch (by 1e-11 N on chain2)
        e = x_hat - x_ref
        feedback = e[:, 0] * self.K[0]
        for j in range(1, e.shape[1]):
            feedback = feedback + e[:, j] * self.K[j]
        return u_ref - feedback - self.k_I * (q_int_hat - q_int_ref)
