r"""The matrices of one estimator step: what depends on a window's age and the interval, not on the data.

A window's moments are m = [Y_0.., V_0..] per run, and z the continuous part of the latest
sample (:mod:`.windows`). Over an interval [s0, s0 + h] of window time, with the held force v and
z going from z0 to z1,

.. math::
    m \mathrel{+}= [z_0, z_1, v]\,K(s_0, h), \qquad \gamma = G(s_1)\,[m; z_1],

where K holds the quadrature's weights shifted to s0 (:func:`.quadrature.shift`) plus the held
force's exact moments, and G = P(s1)^-1 R(s1), R the right-hand side's matrix (q = R [m; z]).
Both are linear algebra on the window time alone, so they are computed here for many ages at
once (:class:`StepMatrices`), and on a uniform grid once per process for every age
(:class:`AgeTables`, the tabled fast path).

A step is linear in the inputs [z0, z1, v] and the old moments, so the update and the solve fuse
into one matrix, the step matrix S (:meth:`StepMatrices.fused`):

.. math::
    \begin{bmatrix} m' \\ \gamma \end{bmatrix} = S \begin{bmatrix} z_0 \\ z_1 \\ v \\ m \end{bmatrix},
    \qquad S = \begin{bmatrix} K^T & I \\ G_m K^T + G_z e_1^T & G_m \end{bmatrix},

with G = [G_m, G_z] split into its columns for m and for z, and e_1 picking z1. A step of every
window is then one product (:meth:`.windows.WindowBank.step`).
"""

from __future__ import annotations

import numpy as np

from .equations import EquationSet, Moments
from .quadrature import _shift_tables, powers
from .windows import COLUMNS, stored


class StepMatrices:
    """K and G for one equation set and plant, vectorised over windows or ages.

    Parameters
    ----------
    eq : EquationSet
    a, b : float
        The normalised plant coefficients (1/s, 1/s^2).
    """

    def __init__(self, eq: EquationSet, a: float, b: float) -> None:
        self.eq, self.a, self.b = eq, a, b
        self.n = n = max(eq.n_y_moments, eq.n_v_moments)
        self.n_features = 2 * n + 1
        self.n_unknowns = len(eq.unknowns)
        self._k1 = np.arange(1, n + 1)
        self._binom, power = _shift_tables(n)
        self._power = power.astype(int)  # T[m, j] takes s0 to the power m - j: n powers per interval
        F = self.n_features
        basis = np.eye(F)
        self._basis = Moments(Y=basis[:, :n], V=basis[:, n : 2 * n], z=basis[:, 2 * n])
        # the features q takes: R's other columns are zero at every window time (q is a polynomial
        # of low degree in it, zero at these three times), and so are G's, so the stacked solves
        # leave them out (a solve's cost grows with its columns: 9 cost 1.3 times 6)
        R = np.stack([self._R1(s) for s in (0.5, 1.25, 3.0)])
        self._used = np.flatnonzero(np.any(R != 0.0, axis=(0, 1)))

    def _R1(self, s: float) -> np.ndarray:
        """R at one window time s, shape (n_unknowns, n_features)."""
        return self.eq.rhs(s, self.a, self.b, self._basis).T

    def interval(self, s0: np.ndarray, s1: np.ndarray, weights) -> tuple[np.ndarray, np.ndarray]:
        """K of shape (M, 3, 2n) and the increment of the moments of 1, shape (M, n), for M intervals.

        The intervals run from window time s0 to s1 (each of shape (M,)); ``weights`` are (alpha,
        beta, gamma) for their lengths, each of shape (n,) or (M, n), or the three stacked in an
        array of shape (M, 3, n).
        """
        s0 = np.asarray(s0, dtype=float).reshape(-1)
        s1 = np.asarray(s1, dtype=float).reshape(-1)
        n = self.n
        p0, p1 = powers(s0, n + 1), powers(s1, n + 1)
        T = self._binom * p0[:, self._power]  # (M, n, n): the shift to s0
        held = (p1[:, 1:] - p0[:, 1:]) / self._k1  # exact on the held force
        if isinstance(weights, np.ndarray):
            quad = weights
        else:
            quad = np.stack([np.broadcast_to(w, (s0.size, n)) for w in weights], axis=1)
        # quad (M, 3, n): rows for [z0, z1, v]. K = quad T^T, summed over j in order (T is lower
        # triangular: a sum of broadcast products takes half a matmul's time on these small matrices)
        K = np.empty((s0.size, 3, 2 * n))
        Kq = K[:, :, :n]
        np.multiply(quad[:, :, 0, None], T[:, None, :, 0], out=Kq)
        for j in range(1, n):
            Kq += quad[:, :, j, None] * T[:, None, :, j]
        K[:, 2, :n] += held
        K[:, 2, n:] = held
        K[:, :2, n:] = 0.0
        dU = np.einsum("mij,mj->mi", T, quad[:, 0] + quad[:, 1])
        return K, dU

    def solver(self, s: np.ndarray, U: np.ndarray) -> np.ndarray:
        """G of shape (M, n_unknowns, n_features) at window times s (M,), moments of 1 U (M, n).

        A scalar s (and U of shape (n,)) gives one G, shape (n_unknowns, n_features).
        """
        if np.ndim(s) == 0:  # one age: the scalar forms of P and q are faster
            return np.linalg.solve(self.eq.matrix(float(s), self.a, self.b, U), self._R1(float(s)))
        s = np.asarray(s, dtype=float).reshape(-1)
        F, used = self.n_features, self._used
        basis = np.broadcast_to(np.eye(F)[used], (s.size, used.size, F))
        mom = Moments(Y=basis[..., : self.n], V=basis[..., self.n : 2 * self.n], z=basis[..., 2 * self.n])
        R = self.eq.rhs(s[:, None], self.a, self.b, mom)  # (M, used, u): row f is q for feature f alone
        P = self.eq.matrix(s, self.a, self.b, U)
        G = np.zeros((s.size, self.n_unknowns, F))
        G[:, :, used] = np.linalg.solve(P, np.swapaxes(R, 1, 2))
        return G

    def fused(self, K: np.ndarray, G: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """The step matrices S of shape (M, 2n + u, 3 + 2n) from K (M, 3, 2n) and G (M, u, 2n + 1).

        Columns take [z0, z1, v, m]; rows give [m', gamma] (module docstring). A G of NaN (no
        solve wanted, or age 0) gives NaN rows of gamma and leaves the moments' rows intact.
        ``out`` (every entry is written) may be a view, such as a bank's stored layout.
        """
        K, G = np.asarray(K), np.asarray(G)
        n2 = 2 * self.n
        Gm, Gz = G[..., :n2], G[..., n2]
        S = np.empty((*K.shape[:-2], n2 + self.n_unknowns, 3 + n2)) if out is None else out
        S[..., :n2, :3] = np.swapaxes(K, -1, -2)
        S[..., :n2, 3:] = np.eye(n2)
        np.matmul(Gm, np.swapaxes(K, -1, -2), out=S[..., n2:, :3])  # G_m K^T (einsum took three times as long)
        S[..., n2:, 1] += Gz
        S[..., n2:, 3:] = Gm
        return S


class AgeTables:
    """K, U, G and the step matrices S for every age i h of a uniform grid of step h, built in
    blocks as windows age.

    Every window of a run sees the same ages 0, h, 2h, ..., so the tables are computed once per
    age and reused by every window and restart. Row 0 of :attr:`K` is zero (a slot with no window);
    row i + 1 is the interval from age i to i + 1. :attr:`S` holds the step matrix of each age
    as a bank of ``single`` run or a batch keeps them (:func:`.windows.stored`).
    """

    MAX_AGES = 20_000  # ages cached at most: about 3 kB each (5 kB for a single run), 100 MB at most per set
    BLOCK = 512

    def __init__(self, mats: StepMatrices, weights, h: float, single: bool = False) -> None:
        self.mats, self.h = mats, h
        self.tolerance = 1e-9 * h  # s: an interval within this of h is on the grid
        self._weights = weights
        self.single = single
        self._columns = COLUMNS[single]
        n, u, F = mats.n, mats.n_unknowns, mats.n_features
        self.K = np.zeros((1, 3, 2 * n))
        self.U = np.zeros((1, n))  # U at age i
        self.G = np.full((1, u, F), np.nan)  # G at age i; P(0) is singular
        self.S = stored(mats.fused(self.K, self.G), single)
        self._operands = self.S[:, :, self._columns]  # every age's step matrix as the bank takes it (a view)
        self.top = 0  # the oldest age with U and G

    def ensure(self, i: int) -> None:
        """Build the tables up to age i (U and G at age i, K up to the interval ending there)."""
        while self.top < i:
            lo, hi = self.top, self.top + self.BLOCK
            ages = np.arange(lo, hi + 1) * self.h
            K, dU = self.mats.interval(ages[:-1], ages[1:], self._weights)
            U = np.cumsum(np.concatenate([self.U[-1:], dU]), axis=0)[1:]  # sequential, as a window adds
            G = self.mats.solver(ages[1:], U)
            self.K = np.concatenate([self.K, K])
            self.U = np.concatenate([self.U, U])
            self.G = np.concatenate([self.G, G])
            self.S = np.concatenate([self.S, stored(self.mats.fused(K, G), self.single)])
            self._operands = self.S[:, :, self._columns]
            self.top = hi

    def fits(self, i: int) -> bool:
        return i < self.MAX_AGES

    def step_matrices(self, ages: list[int], out: np.ndarray) -> np.ndarray:
        """The step matrices of slots at age indices ``ages`` (ensured), stacked: (slots, ...).

        One or two slots need no copy: any two rows of an array are a slice of it, with a step.
        (A gather costs about as much as the product itself at one run, and two staggered windows
        are the recommended preset.) More slots are gathered into ``out``.
        """
        S = self._operands
        if len(ages) == 2:
            i, j = ages
            if j > i:
                return S[i : j + 1 : j - i]
            if j < i:
                return S[i : (j - 1 if j > 0 else None) : j - i]
        elif len(ages) == 1:
            i = ages[0]
            return S[i : i + 1]
        return np.take(self.S, ages, axis=0, out=out, mode="clip")[:, :, self._columns]  # "raise" would buffer out

    _shared: dict[tuple, AgeTables] = {}

    @classmethod
    def shared(cls, mats: StepMatrices, quadrature, h: float, single: bool = False) -> AgeTables:
        """The tables for this set, plant, quadrature and step, built once per process.

        They are deterministic, so every estimator with the same key (every run of a Monte Carlo,
        every figure of accfb-sim) reuses them instead of rebuilding P^-1 age by age.
        """
        key = (mats.eq.name, mats.a, mats.b, quadrature.name, h, single)
        if key not in cls._shared:
            if len(cls._shared) >= 8:
                cls._shared.clear()
            cls._shared[key] = cls(mats, quadrature.weights(h, mats.n), h, single)
        return cls._shared[key]
