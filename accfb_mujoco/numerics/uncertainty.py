r"""The variance that travels with the estimate: the exact standard deviation of every estimate.

Every estimate of the algebraic estimator is linear in the samples (m, c, k known, the forces
given). Its noise part is therefore a linear function of the samples' noise, and for white noise
of standard deviation sigma its covariance is exact. It is carried here as the covariance of a
small *noise state* X, the noise part of everything the estimator keeps between samples
(docs/equations.md, "The variance of every estimate", eqs. (V1)-(V7) and (V11)):

* each window's moments of y, Y_j (the moments of the force carry no noise);
* the latest sample's noise e_k (it enters the next interval's quadrature, as z0);
* each window's offset of the integral of x (carried into it at its start);
* x(0) and xdot(0) of the run once frozen, and the state an estimate left for dropped samples.

A step adds the new interval to every window, m' = m + K^T [z0, z1, v] (:mod:`.tables`), so

.. math::
    X' = (I + k_0 e_p^T + k_1 e_q^T) X, \qquad \mathrm{Cov}\, X' = A\,\mathrm{Cov}\, X\,A^T
    \quad \text{(V2)}

with e_p the previous sample's noise and e_q the new one (fresh: unit variance, independent; a
dropped sample: the model's prediction from an earlier estimate, a row of X). Each window's
solution gamma_j = G_m Y_j + G_z e_k is a row L_j of X (V3); the estimate is one window's, or the
cross-fade w L_old + (1 - w) L_new (V4), and its covariance L Cov X L^T (V5). Restarts, the
staggered starts, the x(0) freeze and the dropout anchor assign new rows of X from old ones (V6).

Everything is in units of sigma = 1: the standard deviations scale with each run's sigma. The
covariance is the same for every run of a batch while they drop the same samples (one matrix);
once they differ, each run has its own.

On a uniform grid a run reads its standard deviations from a :class:`StdTable` of a reference run
that drops nothing, and after a drop through the difference Q between its covariance and the
reference's, which is constant while the latest sample was read: only the samples of a drop (and
the one after) carry the covariance itself (V11).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .table_growth import GrowingTable

FIELDS = ("x_int", "x", "xdot", "x0", "xdot0", "bias")


@dataclass(frozen=True)
class EstimateStd:
    """The standard deviation of each estimate at one sample, per run, shape (n_runs,).

    NaN where no estimate exists (before eps, a single window's blind spell after a restart, x(0)
    from a window that does not know it).

    Attributes
    ----------
    x_int : std of the integral of x, m*s.
    x : std of the position, m.
    xdot : std of the velocity, m/s.
    x0, xdot0 : std of the run's initial state x(0) in m and xdot(0) in m/s.
    bias : std of the accelerometer bias in m/s^2, for sets that estimate it; otherwise None.
    cov_x_xdot : covariance of (x, xdot) in m^2/s.
    """

    x_int: np.ndarray
    x: np.ndarray
    xdot: np.ndarray
    x0: np.ndarray
    xdot0: np.ndarray
    bias: np.ndarray | None
    cov_x_xdot: np.ndarray


class NoiseCovariance:
    """The covariance of the noise state of ``n_windows`` windows of ``n`` moments each (unit sigma).

    Parameters
    ----------
    n_windows, n : int
        Windows, and moments of y per window.
    unknowns : sequence of int
        gamma's rows of x_int, x, xdot, x0, xdot0 and the bias (None without one).
    n_runs : int
        Runs of the estimator (the covariance is shared while they drop the same samples).
    """

    def __init__(self, n_windows: int, n: int, unknowns, n_runs: int) -> None:
        W = n_windows
        self.W, self.n, self.n_runs = W, n, n_runs
        self.rows = tuple(unknowns)  # gamma's rows, in the order of FIELDS (bias None without one)
        self._sel = list(self.rows[:5]) + [self.rows[0] if self.rows[5] is None else self.rows[5]]
        self.d = d = W * n + W + 7
        self.offset = [W * n + j for j in range(W)]  # the integral of x carried into each window
        self._p, self._q = W * n + W, W * n + W + 1  # the latest sample's noise, and room for the next
        self.frozen = (W * n + W + 2, W * n + W + 3)  # x(0), xdot(0) of the run once frozen
        self.anchor = (W * n + W + 4, W * n + W + 5, W * n + W + 6)  # x, xdot, bias an estimate left
        self.is_frozen = False
        self.opened_last = False  # windows (re)started after the latest sample (its anchor is kept)
        self.P = np.zeros((1, d, d))
        # a step's [B, W reversed] (V2): B = A - I on its columns e_p, e_q (rows past the moments
        # zero), so that A P A^T = P + B W^T + W B^T = P + H H[:, ::-1]^T
        self._H = np.zeros((d, 4))
        self._H_moments = self._H[: W * n, :2].reshape(W, n, 2)  # B's rows on the moments, slot by slot (a view)
        self._eye = np.eye(d)  # step_some's identity, and its maps of a fresh and of a dropped sample
        self._maps = np.empty((2, d, d))
        self.lost = np.zeros(n_runs, dtype=bool)  # runs not covered (dropped before their first estimate, until it)
        self._L: dict[tuple, np.ndarray] = {}  # _rows_of's buffers of one window's rows
        self.keep_rows = False  # keep the estimate's rows of each read (a StdTable's reference run)
        self.rows_read: np.ndarray | None = None  # they, (6, d), when kept

    @property
    def p(self) -> int:
        """The component of the latest sample's noise."""
        return self._p

    @property
    def latest(self) -> list[int]:
        """The components of the latest sample's noise and of the next one's (stale until then)."""
        return [self._p, self._q]

    @property
    def latest_span(self) -> slice:
        """:attr:`latest` as a slice: the two components are adjacent, in either order."""
        return slice(self.d - 7, self.d - 5)

    def set_layout(self, p: int, opened_last: bool, is_frozen: bool) -> None:
        """The layout of another run at the same sample (:meth:`StdTable.layout_at`)."""
        a, b = self.d - 7, self.d - 6
        self._p, self._q = p, (b if p == a else a)
        self.opened_last, self.is_frozen = opened_last, is_frozen

    def hold(self) -> None:
        """A step that moves nothing, as for a difference Q of two runs that read the sample (V11)."""
        self._p, self._q = self._q, self._p
        self.opened_last = False

    def Y(self, j: int) -> slice:
        return slice(j * self.n, (j + 1) * self.n)

    # -- the noise state's moves ------------------------------------------------------------------
    def first(self) -> None:
        """The run's first sample: its noise, unit variance."""
        self._fresh(self._p)

    def step(self, K: np.ndarray, slots, new=None, dropped=None) -> None:
        """Close one interval in every started slot (V2).

        K: (n_windows, 3, 2n) the interval matrices; ``slots`` the started ones. ``new``: the new
        sample's noise as a row of X (B, d) for dropped samples, used where ``dropped`` (n_runs,)
        is True; fresh unit noise elsewhere.
        """
        q, n, p = self._q, self.n, self._p
        # the columns of A - I on the moments (slots not started have K = 0): k0 on e_p, k1 on e_q
        H = self._H
        np.copyto(self._H_moments, np.swapaxes(K[:, :2, :n], 1, 2))
        P = self.P
        if P.shape[0] == 1 and (dropped is None or not dropped.any()):  # one covariance, the new noise fresh
            # e_q fresh: Cov(X, [e_p, e_q]) = [c, e_q] with c = P[:, p], so W = [c + P_pp k0 / 2, e_q + k1 / 2]
            P2 = P[0]
            P2[q, :] = 0.0
            P2[:, q] = 0.0
            P2[q, q] = 1.0
            np.multiply(H[:, 1], 0.5, out=H[:, 2])
            H[q, 2] += 1.0
            np.multiply(H[:, 0], 0.5 * P2[p, p], out=H[:, 3])
            H[:, 3] += P2[:, p]
            P2 += H @ H[:, ::-1].T  # B W^T + W B^T in one product (H = [B, W reversed])
            self._p, self._q = q, p
            self.opened_last = False
            return
        # every run its own covariance, or the new noise a prediction: X' = M X per run, M = A T, with
        # A = I + k0 e_p^T + k1 e_q^T and T the new noise's assignment to e_q, as one map: a fresh
        # one zeroes e_q's row (its unit variance added as a_q a_q^T, a_q = A e_q), a dropped one
        # sets it to its row ell, so that M = M0 + a_q ell^T with M0 = A less its column q
        some = dropped is not None and bool(dropped.any())
        if some and not dropped.all():
            self._per_run()
        P = self.P
        A = np.eye(self.d)
        A[:, p] += H[:, 0]
        A[:, q] += H[:, 1]
        a_q = A[:, q].copy()
        A[:, q] = 0.0  # M0
        if not some:
            M, fresh = A, None
        else:
            ell = np.asarray(new)
            Md = A + a_q[:, None] * ell[..., None, :]  # (d, d), or (B, d, d) for rows per run
            if dropped.all():
                M, fresh = Md, False
            else:
                M, fresh = np.where(dropped[:, None, None], Md, A), ~dropped
        out = M @ P @ np.swapaxes(M, -1, -2)
        if fresh is None:
            out += np.outer(a_q, a_q)
        elif fresh is not False:
            out[fresh] += np.outer(a_q, a_q)
        P[...] = out
        self._p, self._q = q, p
        self.opened_last = False

    def step_some(self, K: np.ndarray, runs: np.ndarray, new=None, dropped=None, reference=None):
        """:meth:`step` of the covariances ``runs`` (indices of P's first axis, one per run) alone,
        in one batch: the others hold a difference that does not move (V11). ``dropped``: which
        of ``runs`` drop this sample (None: none), their new noise the row ``new`` (d,).

        With ``reference`` (the reference run's covariance after this sample), the runs that read
        the sample return to it at once: their covariance becomes the difference Q = P - reference,
        zero on the latest samples' noise (V11). Returns the runs' covariances after the step
        (B, d, d), those back to the reference as their Q."""
        q, n, p = self._q, self.n, self._p
        H = self._H
        np.copyto(self._H_moments, np.swapaxes(K[:, :2, :n], 1, 2))
        # M = A T as in step: A = I + k0 e_p^T + k1 e_q^T less its column q (M0) for a fresh sample,
        # M0 + a_q ell^T for a dropped one, a_q = A e_q = e_q + k1; both in one buffer, picked per run
        maps = self._maps
        A = maps[0]
        np.copyto(A, self._eye)
        A[:, p] += H[:, 0]
        a_q = H[:, 1].copy()
        a_q[q] += 1.0
        A[:, q] = 0.0
        X = self.P[runs]
        n_dropped = 0 if dropped is None else np.count_nonzero(dropped)
        some = n_dropped > 0
        if some:
            np.add(A, a_q[:, None] * new, out=maps[1])
            M = maps[dropped.view(np.int8)]  # (B, d, d): each run's map
        else:
            M = A
        out = M @ X @ np.swapaxes(M, -1, -2)
        fresh = ~dropped if some else slice(None)  # the runs that read the sample
        add = a_q[:, None] * a_q  # its unit variance
        if reference is not None:
            add -= reference  # and back to the reference: Q = P - reference
        if n_dropped < runs.size:
            out[fresh] += add
            if reference is not None:  # Q structurally zero on the latest sample (read) and the stale one
                pq = self.latest_span
                out[fresh, pq, :] = 0.0
                out[fresh, :, pq] = 0.0
        self.P[runs] = out
        self._p, self._q = q, p
        self.opened_last = False
        return out

    def window(self, j: int, G: np.ndarray) -> np.ndarray:
        """Slot j's solution as rows of X (V3): (n_unknowns, d), with the offset on x_int's row."""
        n = self.n
        L = np.zeros((G.shape[0], self.d))
        L[:, self.Y(j)] = G[:, :n]
        L[:, self._p] = G[:, 2 * n]
        L[self.rows[0], self.offset[j]] = 1.0
        return L

    def estimate(self, supplied, G_of) -> np.ndarray:
        """The estimate's rows of X in the order of FIELDS (V4): (6, d), NaN rows where none exists."""
        old, new, w = supplied
        Lo = self.window(old, G_of(old))
        L = np.full((6, self.d), np.nan)
        mixed = [0, 1, 2] + ([5] if self.rows[5] is not None else [])
        rows = [self.rows[i] for i in mixed]
        if w == 1.0:
            L[mixed] = Lo[rows]
        else:
            L[mixed] = w * Lo[rows] + (1.0 - w) * self.window(new, G_of(new))[rows]
        if self.is_frozen:
            L[3:5] = 0.0
            L[3, self.frozen[0]] = L[4, self.frozen[1]] = 1.0
        elif old == 0:
            L[3:5] = Lo[list(self.rows[3:5])]
        return L

    def start(self, due, supplied, G_of) -> None:
        """Windows (re)started after this sample (V6): the offsets, the x(0) freeze, the anchor."""
        L = None if supplied is None else self.estimate(supplied, G_of)
        if L is not None:  # the state this estimate leaves for dropped samples in a blind spell
            self._anchor_from(L)
        assigned = []
        for j, restart in due:
            if restart:
                Lj = self.window(j, G_of(j))
                if j == 0 and not self.is_frozen:
                    assigned += [(self.frozen[0], Lj[self.rows[3]]), (self.frozen[1], Lj[self.rows[4]])]
                assigned.append((self.offset[j], Lj[self.rows[0]]))
            else:
                assigned.append((self.offset[j], None if L is None else L[0]))
        self._assign_many([c for c, _ in assigned], [np.zeros(self.d) if ell is None else ell for _, ell in assigned])
        if any(restart for j, restart in due if j == 0):
            self.is_frozen = True
        for j, _ in due:
            self._zero(range(j * self.n, (j + 1) * self.n))
        self.opened_last = L is not None

    def predicted_now(self, supplied, G_of, Phi: np.ndarray, C: np.ndarray, L=None) -> np.ndarray:
        """A dropped sample's noise as a row of X, predicted from the latest sample's estimate over
        one interval: C Phi times its x, xdot (bias) rows. The same row, to rounding, as that state
        made the anchor and then :meth:`predicted`, without setting the anchor (a per-run
        assignment): nothing but this drop would read it (the next drop predicts from its own
        latest estimate; a blind spell from the anchor :meth:`start` sets). ``L``: those rows
        when known (a :class:`StdTable`'s at the same sample, the same numbers)."""
        if L is None:
            L = self._rows_of(supplied, G_of)[0]
        if self.rows[5] is None:
            return (C @ Phi).reshape(-1) @ L[1:3]
        return (C @ Phi).reshape(-1) @ L[[1, 2, 5]]

    def predicted(self, Phi: np.ndarray, C: np.ndarray) -> np.ndarray:
        """A dropped sample's noise as a row of X: C Phi times the anchor's state (B rows)."""
        ell = np.zeros(self.d)
        row = (C @ Phi).reshape(-1)
        ell[list(self.anchor[: row.size])] = row
        return ell

    # -- the covariance of the estimate -------------------------------------------------------------
    def std(self, supplied, G_of, sigma: np.ndarray, has_bias: bool) -> EstimateStd:
        """The standard deviations (V5) for ``sigma`` (n_runs,) in m/s^2 (None supplied: all NaN)."""
        return from_row(self.unit_rows(supplied, G_of), sigma, has_bias)

    def unit_rows(self, supplied, G_of, runs=None) -> np.ndarray:
        """The unit-sigma standard deviations (V5) as a :class:`StdTable`'s rows: (B, 7), one row
        per covariance (B = 1 while the runs share one, else n_runs); NaN where no estimate
        exists (None supplied: all), and the bias NaN for a set without one. ``runs``: those
        covariances alone (indices of P's first axis), the lost runs not set to NaN."""
        self.rows_read = None
        if supplied is None:
            return np.full((1, 7), np.nan)
        L, known = self._rows_of(supplied, G_of)
        if self.keep_rows:
            self.rows_read = L.copy()
        P = self.P if runs is None else self.P[runs]
        LPL = L @ P @ L.T  # (B, 6, 6): L P L^T of every run
        rows = np.empty((P.shape[0], 7))
        np.sqrt(np.maximum(np.diagonal(LPL, axis1=1, axis2=2), 0.0), out=rows[:, :6])
        rows[:, 6] = LPL[:, 1, 2]  # cov(x, xdot)
        if not known:  # x(0) from a window that does not know it
            rows[:, 3:5] = np.nan
        if self.rows[5] is None:
            rows[:, 5] = np.nan
        if runs is not None:
            return rows
        lost = self.lost
        if lost[0] if self.n_runs == 1 else lost.any():
            rows = np.repeat(rows, self.n_runs, axis=0) if rows.shape[0] == 1 else rows
            rows[self.lost] = np.nan
        return rows

    def _rows_of(self, supplied, G_of) -> tuple[np.ndarray, bool]:
        """:meth:`estimate` for reading: (6, d) without NaN (a set without a bias has x_int's row in
        the bias's place), and whether x(0) is known."""
        old, new, w = supplied
        n, p = self.n, self._p
        sel = self._sel
        Go = G_of(old)[sel]
        if w == 1.0:  # one window: its rows in a buffer per slot, p and freeze (zero elsewhere), G's columns rewritten
            key = (old, p, self.is_frozen)
            L = self._L.get(key)
            if L is None:
                L = self._L[key] = np.zeros((6, self.d))
                L[0, self.offset[old]] = 1.0
                if self.is_frozen:
                    L[3, self.frozen[0]] = L[4, self.frozen[1]] = 1.0
            Y = self.Y(old)
            L[:, Y] = Go[:, :n]
            L[:, p] = Go[:, 2 * n]
            if self.is_frozen:  # x(0), xdot(0) are the frozen ones
                L[3:5, Y] = 0.0
                L[3:5, p] = 0.0
                return L, True
            return L, old == 0
        L = np.zeros((6, self.d))  # a cross-fade
        Gn = G_of(new)[sel]
        c = 1.0 - w
        L[:, self.Y(old)] = w * Go[:, :n]
        L[:, self.Y(new)] = c * Gn[:, :n]
        L[:, p] = w * Go[:, 2 * n] + c * Gn[:, 2 * n]
        L[0, self.offset[old]] = w
        L[0, self.offset[new]] = c
        L[3:5] = 0.0  # x(0) is the oldest window's alone
        L[3:5, self.Y(old)] = Go[3:5, :n]
        L[3:5, p] = Go[3:5, 2 * n]
        if self.is_frozen:
            L[3:5] = 0.0
            L[3, self.frozen[0]] = L[4, self.frozen[1]] = 1.0
            return L, True
        return L, old == 0

    # -- the algebra of (V6) --------------------------------------------------------------------------
    def _anchor_from(self, L: np.ndarray, runs=None) -> None:
        m = 3 if self.rows[5] is not None else 2
        self._assign_many(self.anchor[:m], L[[1, 2, 5][:m]], runs)

    def _assign_many(self, cs, ells, runs=None) -> None:
        """Components cs := ells X, all from the old X (ells (m, d), NaN-free), in the runs ``runs``
        (bool (n_runs,); all when None, or while the runs share one covariance)."""
        cs, L = list(cs), np.asarray(ells)
        some = runs is not None and self.P.shape[0] > 1
        idx = np.flatnonzero(runs) if some else None
        P = self.P[idx] if some else self.P  # a copy of those runs' (written back), or the covariance itself
        R = L @ P  # (B, m, d): their covariance with the old components
        cross = R @ L.T  # (B, m, m): with each other
        P[:, cs, :] = R
        P[:, :, cs] = np.swapaxes(R, 1, 2)
        for a, c in enumerate(cs):
            P[:, c, cs] = cross[:, a]
        if some:
            self.P[idx] = P

    def _per_run(self) -> None:
        if self.P.shape[0] == 1 and self.n_runs > 1:
            self.P = np.repeat(self.P, self.n_runs, axis=0)

    def _fresh(self, c: int) -> None:
        """Component c := new noise, unit variance, independent of the rest."""
        P = self.P
        P[:, c, :] = 0.0
        P[:, :, c] = 0.0
        P[:, c, c] = 1.0

    def _zero(self, cs) -> None:
        cs = list(cs)
        self.P[:, cs, :] = 0.0
        self.P[:, :, cs] = 0.0


class StdTable(GrowingTable):
    """The unit-sigma standard deviations of every estimate per sample index of a uniform grid,
    shared per process (the fast path: a lookup per sample, nothing per run).

    On a uniform grid with no dropped sample the covariance depends on the sample index alone (the
    windows' ages, the schedule, the cross-fade), so one reference run, fed zeros at t = i h, gives
    it for every run and every estimator of the same set, plant, quadrature, windows and h. Its
    rows are [x_int, x, xdot, x0, xdot0, bias, cov(x, xdot)], NaN where no estimate exists.

    For the runs that drop samples (V11) it also keeps, over the first :attr:`cov_max` samples, the
    reference's whole covariance P after each sample, the estimate's rows L it was read through
    (zero where no estimate exists), and the noise state's layout then (the latest sample's
    component, the anchor just set, x(0) frozen).

    Parameters
    ----------
    reference : callable
        ``reference()``: a fresh estimator that carries its covariance itself (unit sigma, one run).
    h : float
        The grid's step in s.
    """

    MAX = 200_000  # samples tabled at most (11 MB); a longer run carries its covariance itself
    limit = MAX
    COV_BYTES = 32 * 2**20  # P and L kept for this many bytes (10240 samples at 17 components; with H 34.8 MB)

    def __init__(self, reference, h: float) -> None:
        super().__init__()
        self.reference, self.h = reference, h
        self.values = np.zeros((0, 7))
        self._ref = None
        self.cov_max = 0  # samples whose P and L are kept (known once the reference exists)
        self.P = self.L = self.layout = self.H = None  # views of the rows built, as values (below cov_max)

    def _build(self, n: int) -> None:
        """Feed the reference zeros up to n rows: each row (and P, L, layout below cov_max) as the
        reference gives it, the same values however many are built at a time."""
        if self._ref is None:
            self._ref = self.reference()
            var = self._ref._variance
            var.keep_rows = True
            d = var.d
            self.cov_max = max(self.BLOCK, self.COV_BYTES // (8 * d * (d + 6)) // self.BLOCK * self.BLOCK)
            # allocated once (pages are only touched as rows are built): growing copies nothing
            self._values = np.empty((self.MAX + self.BLOCK, 7))
            self._P, self._L = np.empty((self.cov_max, d, d)), np.zeros((self.cov_max, 6, d))
            self._H = np.zeros((self.cov_max, d, 2))  # each step's columns of A - I (V2), for a block's drops
            self._layout = np.empty((self.cov_max, 4), dtype=np.int64)
        if n > self._values.shape[0]:  # past MAX (asked for anyway): room for them
            self._values = np.concatenate([self._values, np.empty((n - self._values.shape[0] + self.BLOCK, 7))])
        ref, var = self._ref, self._ref._variance
        values, P, L, layout, cov_max = self._values, self._P, self._L, self._layout, self.cov_max
        H, schedule = self._H, ref._schedule
        h = self.h
        for i in range(self.built, n):
            values[i] = row_of(feed_zero(ref, i * h))
            if i < cov_max:
                P[i] = var.P[0]
                if var.rows_read is not None:
                    L[i] = var.rows_read
                if i > 0:
                    H[i] = var._H[:, :2]
                layout[i] = var.p, var.opened_last, var.is_frozen, bool(schedule.due)
        self.built = n
        self.values = values[:n]
        kept = min(n, cov_max)
        self.P, self.L, self.layout, self.H = P[:kept], L[:kept], layout[:kept], H[:kept]

    def layout_at(self, k: int) -> tuple[int, bool, bool]:
        """The noise state's layout after sample k (k < :attr:`cov_max`): the latest sample's
        component p, whether windows were (re)started at k, and whether x(0) is frozen."""
        p, opened, frozen, _ = self.layout[k].tolist()
        return p, bool(opened), bool(frozen)

    def reader(self, k: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What reads the samples k .. k + n - 1 (k + n <= :attr:`cov_max`) through a difference Q
        (V11), for :meth:`rows_with`: the components the estimate's rows L touch there (bar the
        latest samples' noise, on which Q is zero), as the pairs (i, j), i <= j, of the upper
        triangle, and each field's weights on them, field by field: (pairs, 7 * n), so that the
        fields' L Q L^T (and L_x Q L_xdot^T) are one product with Q's upper triangles; then the
        table's variances and cov(x, xdot) there in the same order, (7 * n,)."""
        L = self.L[k : k + n]
        touched = np.any(L, axis=(0, 1))
        touched[-7:-5] = False  # e_p, e_q
        support = np.flatnonzero(touched)
        i, j = np.triu_indices(support.size)
        Ls = L[:, :, support]
        A = np.concatenate([Ls, Ls[:, 1:2]], axis=1)  # (n, 7, s): the fields, then x for cov(x, xdot)
        C = np.concatenate([Ls, Ls[:, 2:3]], axis=1)  # the fields, then xdot
        pairs = A[:, :, i] * C[:, :, j] + A[:, :, j] * C[:, :, i]  # each off-diagonal pair twice
        pairs[:, :, i == j] *= 0.5
        table = self.values[k : k + n].T.copy()  # (7, n)
        table[:6] **= 2
        return (
            support[i],
            support[j],
            np.ascontiguousarray(pairs.transpose(2, 1, 0).reshape(i.size, 7 * n)),
            table.ravel(),
        )

    def rows_with(self, reader, Q: np.ndarray, skip: int = 0) -> np.ndarray:
        """The unit-sigma rows of the samples :meth:`reader` covers (from its k), bar the first ``skip``,
        of the runs whose covariance differs from the reference's by the constant Q (B, d, d)
        (V11), field by field: (B, 7, n - skip), the table's variances plus L Q L^T."""
        i, j, pairs, table = reader
        n = pairs.shape[1] // 7
        Qp = Q[:, i, j]
        # by BLAS, a few runs at a time: up to 2^18 multiply-adds a product, OpenBLAS stays on one
        # thread (its threads on a shared machine cost more than they give; numpy's einsum 3-5x slower)
        some = max(1, 2**18 // max(pairs.size, 1))  # (no pair: no estimate in these samples)
        if Qp.shape[0] <= some:
            out = Qp @ pairs
        else:
            out = np.empty((Qp.shape[0], pairs.shape[1]))
            for r in range(0, Qp.shape[0], some):
                np.matmul(Qp[r : r + some], pairs, out=out[r : r + some])
        out += table  # (B, 7 * n), field by field: the elementwise steps on contiguous rows
        var = out[:, : 6 * n]
        np.maximum(var, 0.0, out=var)
        np.sqrt(var, out=var)
        return out.reshape(-1, 7, n)[:, :, skip:]

    def state_at(self, k: int):
        """A reference estimator that has taken the samples 0 .. k (its covariance is a run's at k)."""
        ref = self.reference()
        for i in range(k + 1):
            feed_zero(ref, i * self.h)
        return ref

    _shared: dict[tuple, StdTable] = {}

    @classmethod
    def shared(cls, key: tuple, reference, h: float) -> StdTable:
        return cls._shared_table(key, lambda: cls(reference, h))


def feed_zero(estimator, t: float) -> EstimateStd:
    """A zero sample at t into a reference estimator; its standard deviations there."""
    estimator.update_values(t, 0.0, 0.0)
    return estimator.std


def row_of(s: EstimateStd) -> list[float]:
    """The table's row of one run's standard deviations."""
    bias = np.nan if s.bias is None else s.bias[0]
    return [s.x_int[0], s.x[0], s.xdot[0], s.x0[0], s.xdot0[0], bias, s.cov_x_xdot[0]]


def from_row(row: np.ndarray, sigma: np.ndarray, has_bias: bool) -> EstimateStd:
    """The standard deviations of every run at sigma from a table's row (7,), or from rows (B, 7)
    of :meth:`NoiseCovariance.unit_rows` (B = 1 or one per run)."""
    row = np.asarray(row)
    if row.ndim == 1:
        s = row[:6, None] * sigma
        return EstimateStd(*s[:5], bias=s[5] if has_bias else None, cov_x_xdot=row[6] * sigma * sigma)
    s = row[:, :6].T * sigma  # (6, n_runs)
    cov = row[:, 6] * sigma * sigma
    return EstimateStd(*s[:5], bias=s[5] if has_bias else None, cov_x_xdot=cov)
