r"""A chain's run that drops samples keeps to the shared table through a constant difference (GV6).

On a uniform grid with nothing dropped the noise state's covariance Q_f (:mod:`.general_uncertainty`)
depends on the sample index alone, and the shared :class:`~.general_uncertainty.StdTable` holds it.
A run that drops samples has its own Q_r; both move by the same maps at a sample (the windows' takes,
the restarts, the x(0) freeze: the schedule is the index's), and differ only where the run predicts
a sample (GV2) instead of reading it. Where both read the sample, e is the same fresh unit noise in
both: with Delta = Q_r - Q_f zeroed on e's rows and columns, the take q_j <- q_j + omega W e adds the
same to both, and the estimate reassigns nothing (a dropped sample is predicted from the latest
estimate's rows, or from the anchor a restart assigned, the same map for both). So

.. math::
    Q_r = Q_f + \Delta, \qquad \Delta \text{ constant while the run reads its samples,}

    \Delta \leftarrow T \Delta T^T \text{ at a restart}, \qquad
    \mathrm{Cov}\,\hat\gamma = \sum_r \sigma_r^2 (E Q_f E^T + E \Delta E^T),

and x(0)'s frozen covariance differs by F = G Delta_qq G^T, taken at the freeze. A run carries
Q_r = Q_f + Delta itself over the sample it drops only (:meth:`KeptToTable.open`, every run dropping
it at once), then folds it back (:meth:`KeptToTable.step`). Before the first estimate the same holds
for a sample predicted from a least-squares fit of the read ones (its e rows are set from the fit's
weights, whatever Q holds), and a held sample found later is mended in Delta itself (its increments
depend on the e rows it sets alone). The same numbers as the carried Q_r to rounding, not the same
bits (tests/test_general_difference.py).
"""

from __future__ import annotations

import numpy as np

from .general_uncertainty import NoiseCovariance, Row, StdTable


class KeptToTable:
    """The differences Delta (and F) of ``n_runs`` runs from ``home``'s reference (module docstring).

    Parameters
    ----------
    home : StdTable
        The shared table, with its reference's noise states (:attr:`StdTable.cov_max` of them).
    dims : tuple
        (windows, mq, c, n_full, n_plant, p) of :class:`NoiseCovariance`.
    n_runs : int
    """

    def __init__(self, home: StdTable, dims: tuple, n_runs: int) -> None:
        self.home, self.dims, self.n_runs = home, dims, n_runs
        layout = NoiseCovariance(*dims, 1)
        self.D, self._e = layout.D, slice(layout._e, layout.D)
        self.m, self.na, self.npl, self.c = layout.na + 2 * layout.npl, layout.na, layout.npl, layout.c
        p = dims[-1]
        self.delta = np.zeros((n_runs, p, self.D, self.D))
        self.F = np.zeros((n_runs, p, self.npl, self.npl))  # x(0)'s frozen covariance less the reference's
        self.differs = np.zeros(n_runs, dtype=bool)  # runs whose Delta or F is not zero
        self.reps: list[dict] = [{} for _ in range(n_runs)]  # as NoiseCovariance.reps, per run
        self.inexact = np.zeros(n_runs, dtype=bool)
        self.runs: np.ndarray | None = None  # the runs carried over this sample (None: none)
        self._local: dict[int, int] = {}
        self._read: tuple | None = None  # (k, Delta, F, runs, their cov) for the std of sample k
        self.version = 0  # counts the changes of Delta or F (a block of rows is good until the next)
        self._block: tuple | None = None  # (version, first sample, rows (n, B, p, L), runs)

    def make(self, runs: np.ndarray, row: Row) -> NoiseCovariance:
        """The runs ``runs``' own noise state after the sample of ``row``: Q_f + Delta."""
        var = NoiseCovariance(*self.dims, runs.size)
        var.Q = row.Q[None] + self.delta[runs]
        var.frozen = None if row.frozen is None else row.frozen + self.F[runs]
        var.has_anchor, var.rows_valid, var._E = row.has_anchor, row.rows_valid, row.E_last
        var.reps = [self.reps[r] for r in runs]
        return var

    def open(self, runs: np.ndarray, k: int) -> NoiseCovariance:
        """The runs dropping sample k carry their own noise state over it, from the reference's at k - 1."""
        self.runs = runs
        self._local = {int(r): i for i, r in enumerate(runs)}
        return self.make(runs, self.home.state(k - 1))

    def local(self, r: int) -> int | None:
        """Run r's index in this sample's carried noise state, or None."""
        return self._local.get(r)

    def mend_view(self, r: int) -> NoiseCovariance:
        """Run r's Delta as a one-run noise state (a view) for :meth:`NoiseCovariance.mend`, which sets
        e's rows and adds to q what they give: the same to Q_r as to Delta. :meth:`mended` after."""
        var = NoiseCovariance(*self.dims, 1)
        var.Q = self.delta[r : r + 1]
        var.reps = [self.reps[r]]
        return var

    def mended(self, r: int) -> None:
        self._zero_e(self.delta[r : r + 1])
        self.differs[r] = True
        self.version += 1

    def _zero_e(self, d: np.ndarray) -> None:
        e = self._e
        d[:, :, e, :] = 0.0
        d[:, :, :, e] = 0.0

    def step(self, k: int, carried: NoiseCovariance | None) -> None:
        """After sample k: the restarts' map on every Delta (and x(0)'s freeze), then the carried runs'
        Delta = Q_r - Q_f (zero on e: the next sample sets e in both)."""
        row = self.home.state(k)
        runs = self.runs
        if row.T is None and runs is None:
            return
        delta, F = self.delta, self.F
        if row.T is not None and self.differs.any():
            read = delta.copy(), F.copy()  # sample k's std reads them as they were before the restart
            on = np.flatnonzero(self.differs)
            if row.freeze is not None:
                G, qj = row.freeze
                F[on] = np.einsum("am,rsmk,bk->rsab", G, delta[on][:, :, qj, qj], G)
            T = row.T
            delta[on] = T @ delta[on] @ T.T
        else:
            read = delta, F
        cov = None
        if runs is not None:
            cov = carried.cov
            d = carried.Q - row.Q[None]
            self._zero_e(d)
            delta[runs] = d
            if carried.frozen is not None:
                F[runs] = carried.frozen - row.frozen
            self.differs[runs] = True
            self.inexact[runs] |= carried.inexact
        self._read = (k, *read, runs, cov)
        self.runs, self._local = None, {}
        self.version += 1

    def rows(self, k: int) -> np.ndarray | None:
        """Every run's unit-variance moments of sample k's estimate per copy, (n_runs, p, L), as
        :meth:`NoiseCovariance.copies` lays them out; None without an estimate."""
        base = self.home.at(k)
        if base is None:
            return None
        got = self._read
        if got is not None and got[0] == k:
            _, delta, F, carried, cov = got
        elif not self.differs.any():
            return np.broadcast_to(base, (self.n_runs, *base.shape))
        else:  # Delta as it is now, until it changes: the rows of the next samples at once
            block = self._block
            if block is None or block[0] != self.version or not 0 <= k - block[1] < block[2].shape[0]:
                block = self._block = self._rows_ahead(k)
            d, runs = block[2][k - block[1]], block[3]
            if runs.size == self.n_runs:  # every run differs
                return base + d
            out = np.repeat(base[None], self.n_runs, axis=0)
            out[runs] += d
            return out
        out = np.broadcast_to(base, (self.n_runs, *base.shape))
        on = self.differs.copy()
        if carried is not None:
            on[carried] = False
        if not on.any() and carried is None:
            return out
        out = out.copy()
        runs = np.flatnonzero(on)
        if runs.size:
            row = self.home.state(k)
            E = row.E
            d = self._copies(E @ delta[runs] @ E.T)
            if row.x0 == "frozen":
                d[:, :, self.na + self.npl : self.m] = np.einsum("rsmm->rsm", F[runs])
            out[runs] += d
        if carried is not None:
            out[carried] = self._copies(cov)
        return out

    AHEAD = 256  # run-samples whose rows one block computes (64 samples of one run, 1 of 256 runs)

    def _rows_ahead(self, k: int) -> tuple:
        """The rows E Delta E^T of the differing runs at samples k, k + 1, ... while Delta holds."""
        runs = np.flatnonzero(self.differs)
        n = max(1, min(64, self.AHEAD // runs.size, self.home.cov_max - k))
        states = [self.home.state(i) for i in range(k, k + n)]
        zero = np.zeros((self.m, self.D))
        E = np.stack([zero if st.E is None else st.E for st in states])[:, None, None]  # (n, 1, 1, m, D)
        d = self._copies(E @ self.delta[runs][None] @ np.swapaxes(E, -1, -2))  # (n, B, p, L)
        diag_F = np.einsum("rsmm->rsm", self.F[runs])
        for i, st in enumerate(states):
            if st.x0 == "frozen":
                d[i, :, :, self.na + self.npl : self.m] = diag_F
        return self.version, k, d, runs

    def _copies(self, cov: np.ndarray) -> np.ndarray:
        """(..., p, L) of covariances (..., p, m, m): diagonal, cov(x, xdot) per cart, the state's block."""
        c, npl = self.c, self.npl
        diag = np.einsum("...mm->...m", cov)
        cxv = cov[..., np.arange(c), np.arange(c, 2 * c)]
        state = cov[..., :npl, :npl].reshape(*cov.shape[:-2], npl * npl)
        return np.concatenate([diag, cxv, state], axis=-1)
