r"""A batch's dropped samples taken a block at a time: the error bars of many runs that each drop
their own samples, in a few stacked products per block instead of a dozen calls per sample.

On a uniform grid every run keeps to the reference run's covariance P_f through a constant
difference Q (docs/equations.md, (V11)): a run reads its standard deviations as the table's plus
L Q L^T, and only a dropped sample (and the one after it) moves Q. The moves are the same maps for
every run at the same sample, and a run's moves involve its own Q alone, so the drops of a block of
samples need not be taken sample by sample: once the block's samples are in, :func:`replay` takes
each run's drops in order (the j-th drop of every run in one stacked product), with the maps of
each sample from the table:

* a run dropping sample k, from its Q: P = P_f(k-1) + Q, then P <- M_d(k) P M_d(k)^T (V2), M_d the
  step's map with the dropped sample's noise the prediction's row ell(k) = C Phi L(k-1);
  its rows at k read from P through the table's L(k) (V5);
* back at the next read sample k: Q = M(k) P M(k)^T + a a^T - P_f(k), zero on the latest samples'
  noise (V11), and its rows from k on are the table's with that Q.

The results are the sample-by-sample path's (:class:`~.estimator.AlgebraicEstimator`), to rounding.
"""

from __future__ import annotations

import numpy as np

from .uncertainty import StdTable


def replay(table: StdTable, P: np.ndarray, carried: np.ndarray, ka: int, drops: list, c_phi: np.ndarray, sel):
    """The unit-sigma rows of the samples ka .. kb of every run, and each run's state after kb.

    ``P`` (R, d, d), changed in place: each run's Q after sample ka - 1, or where ``carried`` (R,)
    its own covariance (it dropped ka - 1). ``drops``: one entry per sample ka .. kb, None or the
    runs (R,) bool that dropped it. ``c_phi``: C Phi over the grid's step, raveled; ``sel``: the
    estimate's rows (x, xdot and the bias) a dropped sample is predicted from.

    Returns (rows (n, R, 7) in the order of a table's row, carried after kb (R,) bool, the runs
    whose Q moved (R,) bool).
    """
    n = len(drops)
    R, d = P.shape[0], P.shape[1]
    reader = table.reader(ka, n)
    base = table.rows_with(reader, P)  # (R, 7, n): from each run's Q (a carried run's are replaced below)
    moved = carried.copy()
    at = [i for i, mask in enumerate(drops) if mask is not None]
    if not at and not carried.any():
        return np.ascontiguousarray(base.transpose(2, 0, 1)), carried, moved
    is_drop = np.zeros((n + 1, R), dtype=bool)  # (a row past the block: nothing known of it yet)
    if at:
        is_drop[at] = np.stack([drops[i] for i in at])
    span = slice(d - 7, d - 5)  # the latest samples' noise: zero in Q
    # the maps of every sample of the block, made once: a read sample's A and a_q (V2), a dropped
    # one's M_d = A + a_q ell^T, its read L M_d (V5), a drop then a read N = A(k + 1) M_d(k), and
    # F = a_q a_q^T - P_f at each sample (the return to the table, (V11))
    A, a = _maps(table, np.arange(ka, ka + n))
    ell = np.einsum("j,bjd->bd", c_phi, table.L[ka - 1 : ka + n - 1][:, sel])
    Md = A + a[:, :, None] * ell[:, None, :]
    LM = table.L[ka : ka + n] @ Md
    N = A[1:] @ Md[:-1]
    F = a[:, :, None] * a[:, None, :] - table.P[ka : ka + n]
    versions, v_k, v_r = [], [], []  # each return's Q, the sample it holds from, the run

    def hold(i, r, X):  # Q from sample ka + i on, zero on the span
        X[:, span, :] = 0.0
        X[:, :, span] = 0.0
        P[r] = X
        versions.append(X)
        v_k.append(i)
        v_r.append(r)

    r0 = np.flatnonzero(carried & ~is_drop[0])  # carried into the block and reading its first sample
    if r0.size:
        hold(np.zeros(r0.size, dtype=np.int64), r0, A[0] @ P[r0] @ A[0].T + F[0])
    # each run's drops in order, the j-th of every run in one batch; a drop whose next sample is read
    # in the block returns to the table at it in the same batch
    rs, dk = np.nonzero(is_drop[:n].T)  # sorted by run, then sample
    starts = np.flatnonzero(np.r_[True, rs[1:] != rs[:-1]])
    rank = np.arange(rs.size) - np.repeat(starts, np.diff(np.r_[starts, rs.size]))
    from_q = ~np.where(dk > 0, is_drop[dk - 1, rs], carried[rs])  # a drop from a Q: P_f(k - 1) added first
    returns = ~is_drop[dk + 1, rs] & (dk + 1 < n)
    rows_d = np.empty((rs.size, 7))
    for j in range(int(rank.max()) + 1 if rs.size else 0):
        sel_j = np.flatnonzero(rank == j)
        i, r = dk[sel_j], rs[sel_j]
        X = P[r]
        add = from_q[sel_j]
        if add.any():
            X[add] += table.P[ka + i[add] - 1]
        Li = LM[i]  # the rows at the dropped sample, on X before it (V5)
        LX = Li @ X
        nan = table.values[ka + i] * 0.0  # NaN where no estimate exists
        rows_d[sel_j, :6] = np.sqrt(np.maximum(np.einsum("bij,bij->bi", LX, Li), 0.0)) + nan[:, :6]
        rows_d[sel_j, 6] = np.einsum("bj,bj->b", LX[:, 1], Li[:, 2]) + nan[:, 6]
        ret = returns[sel_j]
        if ret.any():
            ir = i[ret]
            Ni = N[ir]
            hold(ir + 1, r[ret], Ni @ X[ret] @ np.swapaxes(Ni, 1, 2) + F[ir + 1])
        if not ret.all():
            stay = ~ret
            Mi = Md[i[stay]]
            P[r[stay]] = Mi @ X[stay] @ np.swapaxes(Mi, 1, 2)  # (V2), the dropped sample's noise its prediction
    moved[rs] = True
    # the rows: each run's from its Q of the time (the base's until its first return), a drop's own
    stamp = np.full((n, R), -1, dtype=np.int64)
    stamp[0] = np.arange(R)
    if versions:
        vk, vr = np.concatenate(v_k), np.concatenate(v_r)
        stamp[vk, vr] = R + np.arange(vk.size)
        rows_all = np.concatenate([base, table.rows_with(reader, np.concatenate(versions))])
    else:
        rows_all = base
    last = np.where(stamp >= 0, np.arange(n)[:, None], 0)
    np.maximum.accumulate(last, axis=0, out=last)
    which = stamp[last, np.arange(R)]
    out = rows_all[which, :, np.arange(n)[:, None]]  # (n, R, 7)
    out[dk, rs] = rows_d
    return out, is_drop[n - 1].copy(), moved


def _maps(table: StdTable, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The step's maps at the samples k (B,), as :meth:`~.uncertainty.NoiseCovariance.step_some` makes
    them: M0 = A less its column q, and a_q = A e_q, A = I + k0 e_p^T + k1 e_q^T (V2); p the latest
    sample's component before the step, q the new sample's."""
    B = k.size
    d = table.P.shape[1]
    H = table.H[k]  # (B, d, 2)
    p = table.layout[k - 1, 0]
    q = table.layout[k, 0]
    b = np.arange(B)
    A = np.empty((B, d, d))
    A[:] = np.eye(d)
    A[b, :, p] += H[:, :, 0]
    a = H[:, :, 1].copy()
    a[b, q] += 1.0
    A[b, :, q] = 0.0
    return A, a
