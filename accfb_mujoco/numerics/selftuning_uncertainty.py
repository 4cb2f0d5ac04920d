r"""The standard deviation of the self-tuning estimator's estimates, conditional on the model in use.

With m, c, k identified from the same samples the estimate is no longer linear in the noise. Its
first-order answer, carried here, is the standard deviation **conditional on the model in use**:
the noise of the estimate with each run's current (m, c, k) taken as known (docs/equations.md,
"The self-tuning estimator's standard deviation", eqs. (V8)-(V9)).

It is exact for that conditional question, because the self-tuning estimator's moments are
model-free (:mod:`.selftuning`): on each interval y = z + u/m, the sample part of every window's
moments, Y^samples_j, takes the samples through weights that depend on the window's age and the
step alone, y_prev A + y B (the force part carries no noise), so the noise state of
:class:`~.uncertainty.NoiseCovariance` (each window's Y^samples, the latest sample's noise, the
offsets of the integral carried into the windows, x(0) frozen) moves by (V2) with K's rows
[A; B] and no model at all. The model enters only where a window is solved, gamma = G(s; m, c, k) mu
with mu = [Y^samples + J/m, V, z]: a window's noise rows are G's columns of Y^samples and of z
(V8), per run, with the run's model at that sample; the estimate's are their cross-fade, and the
restarts' offsets and the frozen x(0) are assigned from them as in (V6), with the model of that
instant. So the covariance follows the model path each run took; it does not count the model's own
error (the identification's standard errors, :mod:`.identification`): with the model settled,
that error is a bias of the order of x dk/k, small beside the noise's share where the
identification is trusted (docs/identification.md has the Monte Carlo).

A dropped sample is predicted by the repair through the run's model (V7), and its noise follows
it, exact given the model (its own share of the model's error is left out): from the previous
sample's estimate, C Phi(h) times that estimate's rows (the anchor, assigned from the estimate
with the model that made it: at a restart before the windows restart, at a refresh before the
model changes); in a single window's blind spell from the estimate that began it, over every
interval since; before the run's first estimate the repair fitted it to the read samples (or held
it and found it later), linear in their noise: at the first estimate the noise state's
sensitivities to every sample's noise so far are rebuilt from the steps' rows (the moments are
model-free) and the repair's record (:func:`~.dropout.noise_weights`), and the run's covariance
is S S^T. Such a run's std is NaN only at the samples where the repair still holds a sample to
find after the first estimate (it is found at the next read ones; a sample dropped meanwhile,
predicted from an estimate, joins the record as its weights on every sample's noise then), and
from then on only if a window starts in that spell (not met: not covered, its offset is not in
the record).

When a run's samples predicted with its prior are predicted anew with the model it adopts (V12),
their noise follows exactly: each was made from a few components of the noise state (the
supplying windows' sample moments and the latest sample), kept as a *ghost* (frozen copies, with
their covariance with X and with each other, :meth:`SelfTuningCovariance.add_ghost`); the change
of the noise state is then a linear map of the ghosts, X' = X + D g
(:meth:`SelfTuningCovariance.repredict`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .uncertainty import EstimateStd, NoiseCovariance


class _Fresh:
    """A run of steps with fresh noise after one taken in full (V2), kept lazily: the covariance
    after the k-th is ``base`` with the moments' block plus S_k and the latest sample's noise in its
    component (:meth:`parts`).

    After a fresh step the latest sample's noise e_p has unit variance and its covariance with the
    rest is the step's B rows on the moments (exactly so: :meth:`~.uncertainty.NoiseCovariance.step`
    writes them as they are), so each further step adds to the moments' block alone
    M_i = a_i b_(i-1)^T + b_(i-1) a_i^T + a_i a_i^T + b_i b_i^T (a, b its A and B rows, model-free)
    and sets e_p's row to b_i: S_k is their sum, the same sequential sums however many samples
    ask for it at once."""

    def __init__(self, base: np.ndarray, b: np.ndarray, p: int, q: int, moments: int) -> None:
        self.base = base  # (1 or R, d, d): not changed while this lives (NoiseCovariance.P gives a new one)
        self.weights: list[np.ndarray] = []  # each further step's [A, B] rows (n_windows, 2, n)
        self.b0, self.p0, self.q0, self.m = b, p, q, moments
        self._S = np.zeros((64, moments, moments))  # S_0 (zero), S_1, ... as made so far
        self._B = np.zeros((64, moments))  # b_0, b_1, ...
        self._B[0] = b
        self._made = 0
        self._base: np.ndarray | None = None  # :meth:`parts`' base'
        self._subs: dict = {}  # :meth:`sub`'s base' on a support, and where the support's components lie

    def push(self, weights: np.ndarray) -> None:
        self.weights.append(np.array(weights[:, :2]))

    @property
    def k(self) -> int:
        """The steps taken lazily so far."""
        return len(self.weights)

    def _sums(self, k: int) -> None:
        """S_i and b_i for i <= k."""
        lo = self._made
        if k <= lo:
            return
        if k >= self._S.shape[0]:
            cap = 2 * (k + 1)
            S, B = np.zeros((cap, self.m, self.m)), np.zeros((cap, self.m))
            S[: lo + 1], B[: lo + 1] = self._S[: lo + 1], self._B[: lo + 1]
            self._S, self._B = S, B
        B = self._B
        if k == lo + 1:  # one step (a std read at every sample): the same operations on its rows alone
            w = self.weights[lo]
            a, b, bp = w[:, 0].reshape(self.m), w[:, 1].reshape(self.m), B[lo]
            B[k] = b
            ac = a[:, None]
            M = ac * bp
            M += bp[:, None] * a
            M += ac * a
            M += b[:, None] * b
            np.add(M, self._S[lo], out=self._S[k])
            self._made = k
            return
        w = np.array(self.weights[lo:k]).reshape(k - lo, -1, 2, self.m // len(self.weights[0]))
        a = w[:, :, 0].reshape(k - lo, self.m)
        B[lo + 1 : k + 1] = w[:, :, 1].reshape(k - lo, self.m)
        bp, b = B[lo:k], B[lo + 1 : k + 1]
        M = a[:, :, None] * bp[:, None, :]
        M += bp[:, :, None] * a[:, None, :]
        M += a[:, :, None] * a[:, None, :]
        M += b[:, :, None] * b[:, None, :]
        M[0] += self._S[lo]
        np.cumsum(M, axis=0, out=self._S[lo + 1 : k + 1])
        self._made = k

    def parts(self, ks) -> tuple[np.ndarray, np.ndarray]:
        """The covariance after the k-th further step for each k of ``ks`` as base' + E_k: base' (1 or R,
        d, d) the base without the latest samples' components (made once), E_k (len(ks), d, d) the
        moments' block S_k and the latest sample's components, the same for every run."""
        self._base_prime()
        m, d = self.m, self.base.shape[-1]
        if len(ks) == 1:  # (the same numbers, placed one by one)
            k = int(ks[0])
            self._sums(k)
            E = np.zeros((1, d, d))
            E[0, :m, :m] = self._S[k]
            p = self.q0 if k % 2 else self.p0
            b = self._B[k]
            E[0, p, :m] = b
            E[0, :m, p] = b
            E[0, p, p] = 1.0
            return self._base, E
        ks = np.asarray(ks)
        self._sums(int(ks.max()))
        E = np.zeros((ks.size, d, d))
        E[:, :m, :m] = self._S[ks]
        p = np.where((ks % 2).astype(bool), self.q0, self.p0)  # the latest sample's component alternates
        g = np.arange(ks.size)
        b = self._B[ks]
        E[g, p, :m] = b
        E[g, :m, p] = b
        E[g, p, p] = 1.0
        return self._base, E

    def _base_prime(self) -> np.ndarray:
        """:meth:`parts`' base', made once."""
        if self._base is None:
            base = self.base.copy()
            for c in (self.p0, self.q0):
                base[:, c, :] = 0.0
                base[:, :, c] = 0.0
            self._base = base
        return self._base

    def sub(self, k: int, key, sup: np.ndarray) -> np.ndarray:
        """The covariance after the k-th further step on the components ``sup`` (sorted, named by
        ``key``), (1 or R, s, s): base'[sup, sup] (made once per support) + E_k[sup, sup], placed from
        S_k and b_k without the d x d E_k (where base' is zero, E_k's numbers as they are): the
        numbers of (base' + E_k)[sup, sup] from :meth:`parts` (a std read at one sample)."""
        made = self._subs.get(key)
        if made is None:
            nm = int(np.searchsorted(sup, self.m))  # the moments' components come first
            im = sup[:nm]
            at = {int(c): int(np.searchsorted(sup, c)) for c in (self.p0, self.q0) if c in sup}
            made = self._subs[key] = (self._base_prime()[:, sup[:, None], sup], nm, (im[:, None], im), im, at)
        base, nm, ix, im, at = made
        self._sums(k)
        P = base.copy()
        P[:, :nm, :nm] += self._S[k][ix]
        i = at.get(self.q0 if k % 2 else self.p0)
        if i is not None:
            b = self._B[k][im]
            P[:, i, :nm] = b
            P[:, :nm, i] = b
            P[:, i, i] = 1.0
        return P

    def state(self, k: int) -> np.ndarray:
        """The covariance after the k-th further step, (1 or R, d, d)."""
        base, E = self.parts([k])
        return base + E[0]


class _LazyCovariance(NoiseCovariance):
    """:class:`~.uncertainty.NoiseCovariance` whose fresh steps may be kept lazily (:class:`_Fresh`):
    P is made when read."""

    fresh: _Fresh | None = None

    @property
    def P(self) -> np.ndarray:
        fresh = self.fresh
        if fresh is not None:
            self.fresh = None
            self._P = fresh.state(fresh.k)
        return self._P

    @P.setter
    def P(self, value: np.ndarray) -> None:
        self.fresh = None
        self._P = value

    def fresh_step(self, weights: np.ndarray) -> None:
        """A step with fresh noise (:meth:`~.uncertainty.NoiseCovariance.step`), kept lazily after the first."""
        fresh = self.fresh
        if fresh is None:
            self.step(weights, None)
            n = self.n
            self.fresh = _Fresh(self._P, weights[:, 1].reshape(-1).copy(), self._p, self._q, self.W * n)
            return
        fresh.push(weights)
        self._p, self._q = self._q, self._p
        self.opened_last = False

    def state(self):
        """What gives P now without making it: P itself (a copy), or (the lazy run, its steps)."""
        fresh = self.fresh
        return self._P.copy() if fresh is None else (fresh, fresh.k)


class SelfTuningCovariance:
    """The noise state's covariance of a self-tuning estimator (unit sigma), with per-run solutions.

    Parameters
    ----------
    n_windows, n : int
        Windows, and sample moments per window (the tables' n).
    rows : sequence
        gamma's rows of x_int, x, xdot, x0, xdot0 and the bias (None without one).
    n_ys, n_mu, z_column : int
        G's columns of the sample moments Y^samples_0 .. (the first ``n_ys``), their number in all,
        and the column of z (None when the set does not use it).
    n_runs : int
    """

    def __init__(self, n_windows: int, n: int, rows, n_ys: int, n_mu: int, z_column: int | None, n_runs: int) -> None:
        self.cov = _LazyCovariance(n_windows, n, rows, n_runs)
        self.rows = tuple(rows)
        self.n, self.n_ys, self.n_mu, self.z_column, self.n_runs = n, n_ys, n_mu, z_column, n_runs
        self.lost = np.zeros(n_runs, dtype=bool)  # runs whose covariance is not known (NaN until covered)
        self.any_lost = False  # lost.any(), kept by lose() and cover()
        self.anchored_at: float | None = None  # the time of the estimate the anchor's components hold
        self.anchor_rows: np.ndarray | None = None  # (1 or R, m, d): their rows of the noise state then
        # d/d(m, c, k) of what was made with the model of an earlier instant (V10): each window's
        # offset of the integral, and x(0), xdot(0) once frozen
        self.J_offset = np.zeros((n_runs, n_windows, 3))
        self.J_frozen = np.zeros((n_runs, 2, 3))
        # gamma's rows read: x_int, x, xdot, x0, xdot0, and the bias (x_int's again without one)
        self._sel = list(self.rows[:5]) + [self.rows[0] if self.rows[5] is None else self.rows[5]]
        self._int_fields = [i for i, r in enumerate(self._sel) if r == self.rows[0]]  # fields on x_int's row
        d = self.cov.d
        self._Z = np.zeros((n_runs, 6, d))  # the rows of the six fields on the noise state (:meth:`_rows`)
        self._frozen_rows = np.zeros((2, d))  # x(0), xdot(0) once frozen: their own components
        self._frozen_rows[0, self.cov.frozen[0]] = self._frozen_rows[1, self.cov.frozen[1]] = 1.0
        self._supports: dict[tuple, tuple] = {}  # :meth:`support`'s, made once each
        # ghosts (V12): frozen copies of the components a held prediction was made from, per run, with
        # their covariance with X (R, d, capacity) and with each other (R, capacity, capacity)
        self.n_ghosts = np.zeros(n_runs, dtype=np.int64)
        self.ghost_cov: np.ndarray | None = None
        self.ghost_gram: np.ndarray | None = None

    @property
    def field_rows(self) -> list:
        """gamma's rows of the fields of :class:`~.uncertainty.EstimateStd`, in their order (x_int's
        again in the bias's place without one)."""
        return self._sel

    def first(self) -> None:
        """The run's first sample: its noise, unit variance."""
        self.cov.first()

    def step(self, weights: np.ndarray, new=None) -> None:
        """Close one interval (V2): ``weights`` (n_windows, 3, n) the rows [A, B, H] of every window
        (zero for one not started); ``new``: None (fresh noise), or (rows (n_runs, d), runs) the
        predicted noise of the new sample in the runs that dropped it (V7). The rows are
        :meth:`~.uncertainty.NoiseCovariance.step`'s interval matrices as they are: it reads their
        A (on the previous sample's noise) and B (on the new one's)."""
        if self.ghost_cov is not None:
            self._step_ghosts(weights, new)
        if new is None:
            if self.ghost_cov is None:
                self.cov.fresh_step(weights)
            else:
                self.cov.step(weights, None)
        else:
            rows, runs = new
            if self.cov.P.shape[0] == 1 and runs.all():  # one covariance, the same model: one row
                rows = rows[:1]
            self.cov.step(weights, None, rows, runs)

    def _step_ghosts(self, weights: np.ndarray, new) -> None:
        """Cov(X, ghosts) through a step (V2): the ghosts do not move, X' = A X with e_q fresh (no
        covariance with them) or the prediction's row of X."""
        C, cov, n = self.ghost_cov, self.cov, self.n
        p, q = cov.p, cov.latest[1]
        if new is None:
            C[:, q] = 0.0
        else:
            rows, runs = new
            C[:, q] = np.where(runs[:, None], np.einsum("rd,rdg->rg", rows, C), 0.0)
        moments = C[:, : cov.W * n].reshape(self.n_runs, cov.W, n, -1)
        moments += (
            weights[None, :, 0, :, None] * C[:, None, None, p] + weights[None, :, 1, :, None] * C[:, None, None, q]
        )

    def add_ghost(self, r: int, components: list) -> int:
        """Run r's ghost of the noise state's ``components`` now (V12): frozen copies, with their
        covariance with X and the earlier ghosts; returns the first ghost column."""
        g0, size = int(self.n_ghosts[r]), len(components)
        cap = 0 if self.ghost_cov is None else self.ghost_cov.shape[2]
        if g0 + size > cap:
            new_cap = max(16, 2 * (g0 + size))
            C = np.zeros((self.n_runs, self.cov.d, new_cap))
            G = np.zeros((self.n_runs, new_cap, new_cap))
            if cap:
                C[:, :, :cap], G[:, :cap, :cap] = self.ghost_cov, self.ghost_gram
            self.ghost_cov, self.ghost_gram = C, G
        C, G = self.ghost_cov[r], self.ghost_gram[r]
        P = self.cov.P[r if self.cov.P.shape[0] > 1 else 0]
        new = slice(g0, g0 + size)
        C[:, new] = P[:, components]
        G[new, new] = P[np.ix_(components, components)]
        G[new, :g0] = C[components, :g0]
        G[:g0, new] = G[new, :g0].T
        self.n_ghosts[r] = g0 + size
        return g0

    def keep_ghosts(self, r: int, columns: list) -> None:
        """Run r keeps only the ghost ``columns`` (in that order): the others' predictions left the windows."""
        if self.ghost_cov is None or int(self.n_ghosts[r]) == len(columns):
            return
        C, G, k = self.ghost_cov[r], self.ghost_gram[r], len(columns)
        C[:, :k] = C[:, columns]
        G[:k, :k] = G[np.ix_(columns, columns)]
        C[:, k:] = 0.0
        G[k:, :] = 0.0
        G[:, k:] = 0.0
        self.n_ghosts[r] = k

    def repredict(self, r: int, D: np.ndarray) -> None:
        """Run r's held predictions made anew (V12): X' = X + D g, g its ghosts (D (d, n_ghosts));
        then its ghosts are dropped."""
        k = int(self.n_ghosts[r])
        self._per_run()
        C, G = self.ghost_cov[r, :, :k], self.ghost_gram[r, :k, :k]
        DC = D @ C.T
        self.cov.P[r] += DC + DC.T + D @ G @ D.T
        self.keep_ghosts(r, [])

    def anchor(self, supplied, G_of, shared: bool, t: float) -> list:
        """The state [x, xdot(, bias)] the estimate at t leaves, assigned to the anchor's components
        (V6), from which a dropped sample is predicted (V7); returns those components."""
        self._anchor_from(self.estimate(supplied, G_of)[0], shared)
        self.anchored_at = t
        return self.anchor_components

    @property
    def anchor_components(self) -> list:
        """The noise state's components of the anchor's state [x, xdot(, bias)]."""
        return list(self.cov.anchor[: 3 if self.rows[5] is not None else 2])

    def _anchor_from(self, L: np.ndarray, shared: bool) -> None:
        """The anchor's components := the state rows of the estimate's rows L (R, 6, d)."""
        L = L[:, [1, 2, 5][: len(self.anchor_components)]]  # (R, m, d)
        if shared:
            L = L[:1]
        else:
            self._per_run()
        self.anchor_rows = L  # their rows of the noise state they were assigned from
        self._assign(self.anchor_components, L)

    def _per_run(self) -> None:
        """One covariance per run from now on (the runs' rows differ)."""
        cov = self.cov
        if cov.P.shape[0] == 1 and self.n_runs > 1:
            cov.P = np.repeat(cov.P, self.n_runs, axis=0)

    def sensitivities(self, E: np.ndarray, weights: np.ndarray, begins: list) -> np.ndarray:
        """The noise state's sensitivities to every sample's noise so far, (B, d, K), for runs whose
        samples' noise is ``E`` (B, K, K) in terms of the samples' own (:func:`.dropout.noise_weights`).

        ``weights`` (K, n_windows, 3, n): each sample's step rows [A, B, H] (sample 0 closes no
        interval); ``begins``: the sample at which each window last started, None if not started.
        No estimate so far: the offsets and x(0) are not assigned (zero), so only the moments (the
        sum of A e_(k-1) + B e_k over the window's intervals) and the latest sample's noise have any.
        """
        cov, n = self.cov, self.n
        B, K, _ = E.shape
        S = np.zeros((B, cov.d, K))
        for j, k0 in enumerate(begins):
            if k0 is None or k0 >= K - 1:
                continue
            ks = slice(k0 + 1, K)  # the intervals the window has closed
            A, Bw = weights[ks, j, 0], weights[ks, j, 1]  # (k, n)
            S[:, j * n : (j + 1) * n] = np.einsum("kn,bik->bni", A, E[:, :, k0 : K - 1]) + np.einsum(
                "kn,bik->bni", Bw, E[:, :, ks]
            )
        S[:, cov.p] = E[:, :, K - 1]
        return S

    def cover(self, runs: np.ndarray, S: np.ndarray) -> None:
        """The covariance of runs ``runs`` from their sensitivities S (len(runs), d, K): S S^T."""
        self._per_run()
        self.cov.P[runs] = S @ np.swapaxes(S, 1, 2)
        self.lost[runs] = False
        self.any_lost = bool(self.lost.any())

    def fields(self, j: int, G: np.ndarray) -> np.ndarray:
        """Window j's solution as rows of the noise state (V8), in the order of the fields of
        :class:`~.uncertainty.EstimateStd` (x_int's again in the bias's place without one): (..., 6, d)
        from ``G`` (..., n_eq, n_mu), its G(s) = P^-1 Q with each run's model, at one age or at a
        plan's ages. z's column is left out: it lands on the latest sample's noise, whose component
        alternates from sample to sample (:meth:`z_fields`, placed when read)."""
        cov, n = self.cov, self.n
        Gs = G[..., self._sel, :]
        L = np.zeros((*Gs.shape[:-1], cov.d))
        L[..., j * n : j * n + self.n_ys] = Gs[..., : self.n_ys]
        L[..., self._int_fields, cov.offset[j]] = 1.0
        return L

    def z_fields(self, G: np.ndarray) -> np.ndarray | None:
        """The fields' rows on the latest sample's noise, G's column of z, (..., 6); None without z."""
        return None if self.z_column is None else G[..., self._sel, self.z_column]

    def _fields_of(self, G_of):
        """``rows_of`` of :meth:`_rows` from ``G_of``: window j's (:meth:`fields`, :meth:`z_fields`) now."""

        def rows_of(j: int) -> tuple:
            G = G_of(j)
            return self.fields(j, G), self.z_fields(G)

        return rows_of

    def _rows(self, supplied, rows_of) -> bool:
        """The estimate's rows on the noise state into Z (n_runs, 6, d) (V8); returns whether x(0) is
        known. The cross-fade w old + (1 - w) new on x_int, x, xdot and the bias; x(0) the oldest
        window's, or the frozen one (V4)."""
        old, new, w = supplied
        cov, Z = self.cov, self._Z
        L, z = rows_of(old)
        if w == 1.0:
            Z[...] = L
            if z is not None:
                Z[..., cov.p] = z
        else:
            Ln, zn = rows_of(new)
            np.multiply(L, w, out=Z)
            Z += (1.0 - w) * Ln
            if z is not None:
                Z[..., cov.p] = w * z + (1.0 - w) * zn
            Z[:, 3:5] = L[:, 3:5]  # x(0) is the oldest window's alone
            if z is not None:
                Z[:, 3:5, cov.p] = z[:, 3:5]
        if cov.is_frozen:
            Z[:, 3:5] = self._frozen_rows
        return cov.is_frozen or old == 0

    def estimate(self, supplied, G_of) -> tuple[np.ndarray, bool]:
        """The estimate's rows on the noise state in the order of the fields of
        :class:`~.uncertainty.EstimateStd` (n_runs, 6, d) (x_int's again in the bias's place without
        one), and whether x(0) is known (:meth:`_rows`)."""
        known = self._rows(supplied, self._fields_of(G_of))
        return self._Z.copy(), known

    def record(self, supplied, sources: list, sigma: np.ndarray, has_bias: bool, Sigma) -> tuple | None:
        """What the standard deviations (V9, V10) at this sample are made from, for :func:`std_rows`
        to make them with other samples' at once (a loop that records them a block at a time), or
        alone (:meth:`std_of`): the same arithmetic either way. ``sources``: per supplying window (the
        old one, then the new one in a cross-fade) ``(j, L, z, i, form, now, rows)``: its plan's rows
        of the fields on the noise state L (R, ages, 6, d) and on the latest sample z (R, ages, 6) or
        None (:meth:`fields`, :meth:`z_fields`), its age's index i in the plan, with the model's share
        what makes its d gamma / d(m, c, k) of the fields: the plan's :class:`ModelForm` and (f, gamma)
        now, or the plan's Wf (R, ages, 18, width) and the latest v (R, width) it multiplies
        (J = Wf v), else None, None; and the plan's dict for :func:`_plan_rows`. ``Sigma`` the model's
        covariance (R, 3, 3), or None (conditional on the model). None with none supplied."""
        if supplied is None:
            return None
        cov = self.cov
        frozen = cov.is_frozen
        return (
            supplied,
            sources,
            cov.p,
            frozen,
            self.J_offset,  # replaced (not changed in place) at a start
            self.J_frozen if frozen else None,
            self._frozen_rows,
            cov.state(),
            sigma,
            Sigma,
            frozen or supplied[0] == 0,
            self.lost.copy() if self.any_lost else None,
            has_bias,
            self.support,
        )

    def support(self, key: tuple) -> tuple[np.ndarray, int]:
        """The components an estimate's rows can touch, ``key`` (old window, new window or -1 without a
        cross-fade, the latest sample's component or -1 without z, whether x(0) is frozen): the
        windows' sample moments and offsets, z's component, the frozen x(0), in order; and where z's
        component lies among them (-1 without z)."""
        cols = self._supports.get(key)
        if cols is None:
            cov, n = self.cov, self.n
            old, new, p, frozen = key
            at = [c for j in (old, new) if j >= 0 for c in (*range(j * n, j * n + self.n_ys), cov.offset[j])]
            at += ([p] if p >= 0 else []) + (list(cov.frozen) if frozen else [])
            cols = np.array(sorted(at))
            cols = self._supports[key] = (cols, int(np.searchsorted(cols, p)) if p >= 0 else -1)
        return cols

    def std_of(self, record, has_bias: bool) -> EstimateStd:
        """The standard deviations of one sample's :meth:`record` (:func:`std_rows`' numbers for it)."""
        if record is None:
            nan = np.full(self.n_runs, np.nan)
            return EstimateStd(nan, nan, nan, nan, nan, nan if has_bias else None, nan)
        s, cov_x_xdot = _std_one(record, self.n_runs)
        return EstimateStd(*s.T[:5], bias=s[:, 5] if has_bias else None, cov_x_xdot=cov_x_xdot)

    def lose(self, runs: np.ndarray) -> None:
        """Runs ``runs`` (a mask) no longer know their covariance (NaN until :meth:`cover`)."""
        self.lost |= runs
        self.any_lost = bool(self.lost.any())

    def model_rows(self, supplied, J_of) -> np.ndarray:
        """The estimate's d/d(m, c, k) in the order of :meth:`estimate`'s rows, (n_runs, 6, 3): the
        cross-fade of the windows' (V10), with the sensitivities of the integral's offsets and of a
        frozen x(0), made with the model of their instant."""
        old, new, w = supplied
        Jo = self._window_rows(old, J_of)
        if w == 1.0:
            return Jo
        J = w * Jo + (1.0 - w) * self._window_rows(new, J_of)
        J[:, 3:5] = Jo[:, 3:5]
        return J

    def _window_rows(self, j: int, J_of) -> np.ndarray:
        """Window j's d/d(m, c, k) in the order of the fields, its offset's included, (n_runs, 6, 3);
        ``J_of(j)`` the window's alone, in that order, an array of the call's own."""
        J = J_of(j)
        J[:, 0] += self.J_offset[:, j]
        if self.cov.is_frozen:
            J[:, 3:5] = self.J_frozen
        return J

    def start(self, due, supplied, G_of, shared: bool, J_of, t: float) -> None:
        """Windows (re)started after the sample at t (V6): a restart carries the ending window's own
        integral (and at the first window's end freezes x(0)), a staggered start the estimate's;
        their moments emptied; the anchor holds the state the estimate leaves (for a drop at the
        next sample, or in a blind spell). ``shared``: every run has the same model (the rows are
        the same). ``J_of``: the windows' d gamma / d(m, c, k), for the sensitivities carried (V10)."""
        cov = self.cov
        L = None if supplied is None else self.estimate(supplied, G_of)[0]
        if L is not None:  # its rows do not read the anchor: assigned first, from the same old state
            self._anchor_from(L, shared)
            self.anchored_at = t
        J = None if supplied is None else self.model_rows(supplied, J_of)
        cs, ells, J_offset = [], [], self.J_offset.copy()
        for j, restart in due:
            if restart:
                G = G_of(j)
                Lj = self.fields(j, G)  # the window's rows now, in the order of the fields
                if self.z_column is not None:
                    Lj[..., cov.p] = self.z_fields(G)
                Jj = self._window_rows(j, J_of)
                if j == 0 and not cov.is_frozen:
                    cs += list(cov.frozen)
                    ells += [Lj[:, 3], Lj[:, 4]]
                    self.J_frozen = Jj[:, 3:5].copy()
                cs.append(cov.offset[j])
                ells.append(Lj[:, 0])
                J_offset[:, j] = Jj[:, 0]
            else:
                cs.append(cov.offset[j])
                ells.append(np.zeros((self.n_runs, cov.d)) if L is None else L[:, 0])
                J_offset[:, j] = 0.0 if J is None else J[:, 0]
        self.J_offset = J_offset
        E = np.stack(ells, axis=1)  # (R, m, d)
        if shared:
            E = E[:1]
        else:  # the runs' rows differ: one covariance per run
            self._per_run()
        self._assign(cs, E)
        if any(restart for j, restart in due if j == 0):
            cov.is_frozen = True
        for j, _ in due:
            cs = slice(j * self.n, (j + 1) * self.n)
            cov.P[:, cs, :] = 0.0
            cov.P[:, :, cs] = 0.0
            if self.ghost_cov is not None:
                self.ghost_cov[:, cs] = 0.0

    def _assign(self, cs: list, E: np.ndarray) -> None:
        """Components cs := E X, all from the old X (E (1 or R, m, d))."""
        P = self.cov.P
        if self.ghost_cov is not None:  # the ghosts' covariance with them, from the old X too
            self.ghost_cov[:, cs] = E @ self.ghost_cov
        R = E @ P  # their covariance with the old components
        cross = R @ np.swapaxes(E, 1, 2)  # with each other
        P[:, cs, :] = R
        P[:, :, cs] = np.swapaxes(R, 1, 2)
        for a, c in enumerate(cs):
            P[:, c, cs] = cross[:, a]


def _gather(items: list) -> np.ndarray:
    """(A, i) per sample, A (R, ages, ...) a plan's array and i an age's index: A[:, i] of every sample,
    stacked, (samples, R, ...); one gather per array (consecutive ages: a view)."""
    if len(items) == 1:
        a, i = items[0]
        return np.swapaxes(a[:, i : i + 1], 0, 1).copy()
    groups: dict[int, tuple] = {}
    for k, (a, i) in enumerate(items):
        g = groups.get(id(a))
        if g is None:
            g = groups[id(a)] = (a, [], [])
        g[1].append(k)
        g[2].append(i)
    a0 = items[0][0]
    out = np.empty((len(items), a0.shape[0], *a0.shape[2:]))
    for a, ks, idx in groups.values():
        out[ks] = np.swapaxes(a[:, idx], 0, 1)
    return out


@dataclass(frozen=True, eq=False)
class ModelForm:
    """d gamma / d(m, c, k) at a plan's ages where Q is square, free of the model and well conditioned
    (V10): [P | Q] moves with (a, b) on P's rows ``rows`` alone, so d gamma/da = P^-1 (-Aa_P gamma) and
    P^-1 = G Q^-1, and with the chain rule (da/dm = c/m^2, da/dc = -1/m; b alike) and d mu/dm (the
    force parts' 1/m: -f/m^2, f = [Ju, Uu(, -u_prev)] the force parts of mu times m)

        J = G sigma,  sigma = Q^-1[:, rows] chain^T (-[Aa_P; Ab_P] gamma) (- f/m^2 on m's column),

    from gamma and f of the sample, the plan's G and the ages' Q^-1.

    Attributes: Q_inv (ages, n_mu, r) Q^-1's columns of those rows; moved (ages, 2 r, n_eq) their
    rows of Aa_P, then Ab_P; G (runs, ages, 6, n_mu) G's rows of the fields; chain (2, 1, 3, runs)
    d(a, b)/d(m, c, k) of each run's model; dm (runs, 1) -1/m^2; sizes (ny, nv, uses_z) of mu."""

    Q_inv: np.ndarray
    moved: np.ndarray
    G: np.ndarray
    chain: np.ndarray
    dm: np.ndarray
    sizes: tuple

    @staticmethod
    def factors(mass: np.ndarray, damping: np.ndarray, stiffness: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``chain`` and ``dm`` of a model (runs,)."""
        inv = 1.0 / mass
        zero = np.zeros_like(mass)
        chain = np.array([[damping / mass**2, -inv, zero], [stiffness / mass**2, zero, -inv]])[:, None]
        return chain, (-(inv * inv))[:, None]


def _ages(idx: list):
    """A plan's ages ``idx`` as a slice where they follow each other (a view), else as they are."""
    i0 = idx[0]
    return slice(i0, i0 + len(idx)) if idx == list(range(i0, i0 + len(idx))) else idx


def _form_rows(groups: list, K: int, R: int) -> np.ndarray:
    """:class:`ModelForm`'s J (R, K, 6, 3) of K samples, ``groups`` (form, samples, ages, now) per plan,
    now each sample's (force moments [Ju; Uu] (R, 2, n), gamma, u_prev or None) (:class:`ModelForm`):
    the plans' rows gathered (views for one plan's ages in a row), then elementwise steps and
    products of the same shapes per sample (per sample, or per run and sample) for all of them at once."""
    form = groups[0][0]
    ages = _ages(groups[0][2])
    if len(groups) == 1 and isinstance(ages, slice):  # one plan, its ages in a row: views of its rows
        now = groups[0][3]
        Mp, Qi, G, chain, dm = form.moved[ages], form.Q_inv[ages], form.G[:, ages], form.chain, form.dm
    else:
        Mp = np.empty((K, *form.moved.shape[1:]))
        Qi = np.empty((K, *form.Q_inv.shape[1:]))
        G = np.empty((R, K, *form.G.shape[2:]))
        chain = np.empty((K, *form.chain.shape))
        dm = np.empty((K, R, 1))
        for form, ks, idx, _ in groups:
            ages = _ages(idx)
            Mp[ks], Qi[ks], G[:, ks] = form.moved[ages], form.Q_inv[ages], form.G[:, ages]
            chain[ks], dm[ks] = form.chain, form.dm
        now = [x for g in groups for x in g[3]]  # the groups' samples are in order
    f = np.array([x[0] for x in now])  # (K, R, n_mu): mu's force parts times m, (-u_prev on z)
    gamma = np.array([x[1] for x in now])  # (K, R, n_eq)
    rho = -(Mp @ np.swapaxes(gamma, 1, 2))  # (K, 2 r, R): -[Aa_P; Ab_P] gamma
    r = rho.shape[1] // 2
    rho = (rho.reshape(K, 2, r, 1, R) * chain).sum(axis=1)  # (K, r, 3, R): on m, c, k
    sigma = (Qi @ rho.reshape(K, r, 3 * R)).reshape(K, -1, 3, R)  # (K, n_mu, 3, R)
    sigma[:, :, 0] += np.swapaxes(f * dm, 1, 2)  # d mu/dm on m's
    return G @ sigma.transpose(3, 0, 1, 2)


def _model_rows(sources: list, offsets: list) -> np.ndarray:
    """The windows' d gamma / d(m, c, k) of the fields, their offsets' included, (samples, R, 6, 3):
    J = G sigma (:class:`ModelForm`, :func:`_form_rows`), or J = Wf v, one product per plan for its
    samples (consecutive ages: Wf a view, each product the same (18, width) by (width, 1) as a
    sample's alone). ``offsets``: each sample's (J_offset, window), the offset's rows J_offset[:, j]."""
    groups: dict[int, tuple] = {}
    for k, src in enumerate(sources):
        g = groups.get(id(src[4]))
        if g is None:
            g = groups[id(src[4])] = (src[4], [], [], [])
        g[1].append(k)
        g[2].append(src[3])
        g[3].append(src[5])
    R = offsets[0][0].shape[0]
    J = np.empty((len(sources), R, 6, 3))
    forms = [g for g in groups.values() if isinstance(g[0], ModelForm)]
    if len(sources) == 1 and forms:  # one sample (a std read at its sample): the same steps
        J = np.swapaxes(_form_rows(forms, 1, R), 0, 1)
        J[:, :, 0] += offsets[0][0][:, offsets[0][1]]
        return J
    if forms:
        at = [k for g in forms for k in g[1]]
        local = []  # the groups with their samples' places among ``at``
        i = 0
        for form, ks, idx, now in forms:
            local.append((form, list(range(i, i + len(ks))), idx, now))
            i += len(ks)
        J[at] = np.swapaxes(_form_rows(local, len(at), R), 0, 1)
    for Wf, ks, idx, vs in groups.values():
        if isinstance(Wf, ModelForm):
            continue
        W = Wf[:, _ages(idx)]
        v = np.ascontiguousarray(np.swapaxes(np.array(vs), 0, 1)[..., None])  # (R, g, width, 1)
        J[ks] = np.swapaxes((W @ v).reshape(R, len(idx), 6, 3), 0, 1)
    first = offsets[0]
    if all(o[0] is first[0] and o[1] == first[1] for o in offsets):  # (the same for every sample)
        J[:, :, 0] += first[0][:, first[1]]
    else:
        J[:, :, 0] += np.array([o[0][:, o[1]] for o in offsets])
    return J


def std_rows(parts: list, n_runs: int) -> np.ndarray:
    """The unit rows [x_int, x, xdot, x0, xdot0, bias, cov(x, xdot)] of the samples whose
    :meth:`SelfTuningCovariance.record` are ``parts`` (None: no estimate, NaN; ("made", std): read
    already at its sample, its numbers as they are), (samples, 7, n_runs) in m*s, m, m/s, m, m/s,
    m/s^2 and m^2/s: :meth:`SelfTuningCovariance.std_of`'s numbers, made here for every sample at
    once (elementwise, or stacked products of the same shapes per sample: the same bits for a
    sample in a block as alone); the bias NaN for a set without one."""
    out = np.full((len(parts), 7, n_runs), np.nan)
    at = []
    for i, part in enumerate(parts):
        if part is None:
            continue
        if isinstance(part[0], str):
            made = part[1]
            bias = made.bias if made.bias is not None else np.full(n_runs, np.nan)
            out[i] = np.stack([made.x_int, made.x, made.xdot, made.x0, made.xdot0, bias, made.cov_x_xdot])
            continue
        at.append(i)
    if not at:
        return out
    if len(at) == 1:  # (one sample: its own arrays, the same operations)
        s, cov_x_xdot = _std_one(parts[at[0]], n_runs)
        out[at[0], :6] = s.T
        out[at[0], 6] = cov_x_xdot
        if not parts[at[0]][12]:
            out[at[0], 5] = np.nan
        return out
    got = [parts[i] for i in at]
    K, R = len(got), n_runs
    # the estimate's rows Z (K, R, 6, d): the supplying window's, or the cross-fade w old + (1 - w) new
    # (x(0) the oldest window's alone), z's column on the latest sample; x(0) the frozen one (V4)
    ws = [g[0][2] for g in got]
    old = [g[1][0] for g in got]
    Z = _gather([(src[1], src[3]) for src in old])
    fade = [k for k, wk in enumerate(ws) if wk != 1.0]
    faded = [got[k][1][1] for k in fade]
    has_z = old[0][2] is not None
    if fade:
        w = np.array(ws)
        wf = w[fade][:, None, None, None]
        Zo = Z[fade]
        Zf = Zo * wf
        Zf += (1.0 - wf) * _gather([(src[1], src[3]) for src in faded])
        Zf[:, :, 3:5] = Zo[:, :, 3:5]
        Z[fade] = Zf
    if has_z:
        p = np.array([g[2] for g in got])
        z = _gather([(src[2], src[3]) for src in old])  # (K, R, 6)
        zk = z.copy()
        if fade:
            wz = w[fade][:, None, None]
            zf = z[fade] * wz
            zf += (1.0 - wz) * _gather([(src[2], src[3]) for src in faded])
            zf[:, :, 3:5] = z[fade][:, :, 3:5]
            zk[fade] = zf
        Z[np.arange(K), :, :, p] = zk
    frozen = [k for k, g in enumerate(got) if g[3]]
    if frozen:
        Z[frozen, :, 3:5] = got[frozen[0]][6]
    # the estimates' covariance (K, R, 6, 6): Z P Z^T sigma^2, a shared P in one product for every run's
    # rows, on the components the rows can touch alone (SelfTuningCovariance.support: by the sample's
    # windows, z and x(0), so the same for a sample in a block as alone)
    C = np.empty((K, R, 6, 6))
    by_P: dict[tuple, list[int]] = {}  # by the covariance's sharing, the lazy run that gives it, the support
    for k, g in enumerate(got):
        P = g[7]
        key = (P.shape[0], None) if isinstance(P, np.ndarray) else (P[0].base.shape[0], id(P[0]))
        fade = g[0][2] != 1.0
        key += ((g[1][0][0], g[1][1][0] if fade else -1, g[2] if has_z else -1, g[3]),)
        by_P.setdefault(key, []).append(k)
    for (shared, lazy, touched), ks in by_P.items():
        sup = got[ks[0]][13](touched)[0]
        Zg = Z[ks][..., sup]
        sigma = np.array([got[k][8] for k in ks])  # (g, R)
        g, _, _, d = Zg.shape
        on = (sup[:, None], sup)
        if lazy is None:
            P = np.array([got[k][7][(..., *on)] for k in ks])  # (g, 1 or R, d, d)
        else:  # P = base' + E_k (:meth:`_Fresh.parts`): base' the same over the lazy run, E_k for every run
            base, E = got[ks[0]][7][0].parts([got[k][7][1] for k in ks])
            P = base[(slice(None), *on)] + E[(slice(None), *on)][:, None]  # (g, 1 or R, d, d)
        if shared == 1 and R > 1:
            ZP = (Zg.reshape(g, R * 6, d) @ P[:, 0]).reshape(Zg.shape)
        else:
            ZP = Zg @ P
        ZP *= (sigma * sigma)[:, :, None, None]
        C[ks] = ZP @ np.swapaxes(Zg, -1, -2)
    # the model's share J Sigma J^T (V10): the windows' rows, their offsets', x(0)'s once frozen
    model = [k for k, g in enumerate(got) if g[9] is not None]
    if model:
        srcs = [got[k][1][0] for k in model]
        J = _model_rows(srcs, [(got[k][4], src[0]) for k, src in zip(model, srcs, strict=True)])
        fz = [i for i, k in enumerate(model) if got[k][3]]
        if fz:
            J[fz, :, 3:5] = np.array([got[model[i]][5] for i in fz])
        fm = [i for i, k in enumerate(model) if got[k][0][2] != 1.0]
        if fm:
            srcs = [got[model[i]][1][1] for i in fm]
            Jn = _model_rows(srcs, [(got[model[i]][4], src[0]) for i, src in zip(fm, srcs, strict=True)])
            fzn = [a for a, i in enumerate(fm) if got[model[i]][3]]
            if fzn:
                Jn[fzn, :, 3:5] = np.array([got[model[fm[a]]][5] for a in fzn])
            wm = w[[model[i] for i in fm]][:, None, None, None]
            Jo = J[fm]
            Jf = wm * Jo + (1.0 - wm) * Jn
            Jf[:, :, 3:5] = Jo[:, :, 3:5]
            J[fm] = Jf
        S = got[model[0]][9]
        if all(got[k][9] is S for k in model):  # (the same for every sample)
            S = S[None]
        else:
            S = np.array([got[k][9] for k in model])
        C[model] += J @ S @ np.swapaxes(J, -1, -2)
    var = C.reshape(K, R, 36)[:, :, ::7]
    cov_x_xdot = C[:, :, 1, 2]
    unknown = [k for k, g in enumerate(got) if not g[10]]
    if unknown:
        var[unknown, :, 3:5] = np.nan
    s = np.sqrt(np.maximum(var, 0.0))
    for k, g in enumerate(got):
        if g[11] is not None:
            s[k, g[11]] = np.nan
            cov_x_xdot[k, g[11]] = np.nan
    out[at, :6] = np.swapaxes(s, 1, 2)
    out[at, 6] = cov_x_xdot
    if not got[0][12]:  # no bias: x_int's rows stood in its place
        out[at, 5] = np.nan
    return out


def _std_one(g: tuple, R: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`std_rows` of one sample's record ``g`` (an estimate's, not read yet): the block's
    operations on this sample's arrays alone, in the same order and on the same shapes (no stacking,
    grouping or gathering, and the lazy covariance read on the estimate's components alone,
    :meth:`_Fresh.sub`), so the same bits; (s (R, 6) the unit rows' std, cov(x, xdot) (R,))."""
    old, new, w = g[0]
    src = g[1][0]
    fade, has_z = w != 1.0, src[2] is not None
    touched = (old, new if fade else -1, g[2] if has_z else -1, g[3])
    sup, ip = g[13](touched)
    # the estimate's rows on those components (R, 6, s): the supplying window's (z's column and the
    # frozen x(0) in place, :func:`_plan_rows`), or the cross-fade w old + (1 - w) new, x(0) the old's
    rows = (old, new if fade else -1, ip, g[3])
    Z = _plan_rows(src, rows, sup, g[6])
    if fade:
        srcn = g[1][1]
        Zo = Z
        Z = Zo * w
        Z += (1.0 - w) * _plan_rows(srcn, rows, sup, g[6])
        Z[:, 3:5] = Zo[:, 3:5]
    # Z P Z^T sigma^2 (R, 6, 6)
    P = g[7]
    P = P[:, sup[:, None], sup] if isinstance(P, np.ndarray) else P[0].sub(P[1], touched, sup)  # (1 or R, s, s)
    if P.shape[0] == 1 and R > 1:
        ZP = (Z.reshape(R * 6, sup.size) @ P[0]).reshape(R, 6, sup.size)
    else:
        ZP = Z @ P
    sigma = g[8]
    ZP *= (sigma * sigma)[:, None, None]
    C = ZP @ np.swapaxes(Z, -1, -2)
    # the model's share J Sigma J^T
    if g[9] is not None:
        J = _source_rows(src, g[4], R)
        if g[3]:
            J[:, 3:5] = g[5]
        if fade:
            Jo = J
            J = w * Jo + (1.0 - w) * _source_rows(srcn, g[4], R)
            J[:, 3:5] = Jo[:, 3:5]
        C += J @ g[9] @ np.swapaxes(J, -1, -2)
    var = C.reshape(R, 36)[:, ::7]
    cov_x_xdot = C[:, 1, 2]
    if not g[10]:
        var[:, 3:5] = np.nan
    s = np.sqrt(np.maximum(var, 0.0))
    if g[11] is not None:
        s[g[11]] = np.nan
        cov_x_xdot[g[11]] = np.nan
    return s, cov_x_xdot


def _plan_rows(src: tuple, key: tuple, sup: np.ndarray, frozen_rows: np.ndarray) -> np.ndarray:
    """A supplying window's rows of the fields on the components ``sup`` at its age, (R, 6, s) (a
    view): its plan's rows on them, z's column in place (at ``key[2]``, unless -1) and x(0)'s rows the
    frozen ones (if ``key[3]``), made once per plan and support (``key``: the support but for which of
    the latest samples' two adjacent components is z's, the same place in it), as (ages, R, 6, s).
    Where the block places them one by one, the same numbers."""
    cache = src[6]
    rows = cache.get(key)
    if rows is None:
        L = src[1][..., sup]  # (R, ages, 6, s)
        if key[2] >= 0:
            L[..., key[2]] = src[2]
        if key[3]:
            L[..., 3:5, :] = frozen_rows[:, sup]
        rows = cache[key] = np.ascontiguousarray(np.swapaxes(L, 0, 1))
    return rows[src[3]]


def _source_rows(src: tuple, J_offset: np.ndarray, R: int) -> np.ndarray:
    """:func:`_model_rows` of one sample's window ``src`` (R, 6, 3): :func:`_form_rows`' steps, or
    W v, on its arrays alone."""
    j, i, form, now = src[0], src[3], src[4], src[5]
    if isinstance(form, ModelForm):
        f, gamma = now
        rho = -(form.moved[i] @ gamma.T)  # (2 r, R)
        r = rho.shape[0] // 2
        rho = rho.reshape(2, r, 1, R) * form.chain
        rho = rho[0] + rho[1]  # (r, 3, R) (the block's sum over a and b)
        sigma = (form.Q_inv[i] @ rho.reshape(r, 3 * R)).reshape(-1, 3, R)  # (n_mu, 3, R)
        sigma[:, 0] += (f * form.dm).T
        J = form.G[:, i] @ sigma.transpose(2, 0, 1)
    else:
        J = (form[:, i] @ now[:, :, None]).reshape(R, 6, 3)
    J[:, 0] += J_offset[:, j]
    return J
