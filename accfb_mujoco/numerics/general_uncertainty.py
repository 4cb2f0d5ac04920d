r"""The exact covariance of the general estimator's estimates under white accelerometer noise.

Every estimate of :class:`~.general_estimator.GeneralEstimator` is linear in the samples' noise:
a window's moments are q = sum_i omega_i W_i z_i, its estimate J q (J = [H_k; G_k], per-age tables
on a uniform grid, its own off it), and everything the driver adds is linear too: the integral
offset a window starts with, the cross-fade w (old) + (1 - w) (new), a dropped sample predicted
from the latest estimate, x(0) frozen when the first window ends. So with white noise e_i of
standard deviation sigma_r on accelerometer r, independent of the force (in the closed loop: the
variance conditional on the applied forces),

.. math::
    v = [q_1, \dots, q_N,\ o_1, \dots, o_N,\ a,\ e], \qquad
    \mathrm{Cov}\,\hat\gamma = \sum_r \sigma_r^2\, E\, Q^{(r)} E^T,

with v every noise-dependent quantity the estimator carries: the N windows' moments q_j, their
integral offsets o_j, the anchor a (the full state an estimate leaves at a restart, which predicts
a dropped sample until the next estimate) and the latest sample's noise e; Q^(r) is Cov v per
unit variance of accelerometer r, and E maps v to the estimate. Each step of the estimator is a
linear map T of v, so Q <- T Q T^T:

* a sample: e <- the fresh noise (read outputs: variance 1 on output r of copy r) or, for a
  dropped output, C_r Phi(t - t_a) times the latest estimate's full-state rows of v (no window
  restarted since, so v has not moved), or times a after a restart;
* a window takes it: q_j <- q_j + omega_i W_i e;
* the estimate: E = [H_j on q_j, I on o_j for the integral], blended w E_old + (1 - w) E_new in a
  hand-over; v does not move (the same map for every run: :mod:`.general_difference`);
* a restart of slot j: o_j <- o_j + (its integral rows) q_j, or for a staggered first start the
  estimate's integral; q_j <- 0 (then it takes the sample); with an estimate, a <- its state rows.

That is O(D^3) per sample with D = N (mq + c) + n + p (17 on chain2 with two windows), whatever
the number of samples: exact at every sample, windows, cross-fade, drops and irregular times
included. Q depends on the sample times and the drops only, never on the data: without drops it
is one for every run of a batch (its cost does not grow with the runs); from the first drop on it
is kept per run. On a uniform grid with nothing dropped it depends on the sample index alone: a
shared table (:class:`StdTable`) then holds it per index, filled once per process by a reference
run; a run that drops samples keeps to it through a constant difference (:mod:`.general_difference`),
and carries Q itself only from its first interval off the grid.

Before the first estimate a dropped sample is predicted from a least-squares fit of the read
samples, or held and found once they determine the state (:mod:`.dropout`, which then reports the
fit's weights on the read samples): v then holds the windows' moments only, and the dropped
sample's noise is its weights on the read samples' fresh noises (:meth:`NoiseCovariance.predicted`,
:meth:`NoiseCovariance.mend`), exact too. Not covered: a held sample found only after the first
estimate (a nearly unobservable plant whose fits stay ill-conditioned past eps); that run is
marked ``exact`` False.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import islice

import numpy as np

from .table_growth import GrowingTable


@dataclass(frozen=True)
class GeneralEstimateStd:
    """The standard deviation of each field of a :class:`~.general_estimator.GeneralEstimate`, at one sample.

    The names are those of the one-cart :class:`~accfb_mujoco.numerics.uncertainty.EstimateStd`,
    with a last axis per cart (c) or accelerometer (p). NaN where no estimate exists (before eps, a
    single window's blind spell after a restart, x(0) of the run from a window other than the first
    before the first ends).

    Attributes
    ----------
    x, xdot, x_int, x0, xdot0 : (n_runs, c) in m, m/s, m*s, m and m/s.
    bias : (n_runs, p) in m/s^2 with a bias state, else None.
    cov_x_xdot : (n_runs, c) the covariance of each cart's position and velocity, m^2/s.
    state : (n_runs, n, n) the covariance of the whole state [q; qdot] (cross-cart terms included).
    noise_std : (n_runs, p) the sigma of each accelerometer's white noise used, in m/s^2.
    exact : (n_runs,) bool; False for a run whose held sample was found only after its first estimate
        (its correction is then left out of the covariance).
    """

    x: np.ndarray
    xdot: np.ndarray
    x_int: np.ndarray
    x0: np.ndarray
    xdot0: np.ndarray
    bias: np.ndarray | None
    cov_x_xdot: np.ndarray
    state: np.ndarray
    noise_std: np.ndarray
    exact: np.ndarray


def noise_levels(noise_std, n_runs: int, p: int) -> np.ndarray:
    """sigma per run and accelerometer, (n_runs, p), from a float, (p,) or (n_runs, p) in m/s^2 (finite, >= 0)."""
    s = np.asarray(noise_std, dtype=float)
    if s.ndim == 0 or s.shape == (p,):
        s = np.broadcast_to(s, (n_runs, p))
    elif s.shape != (n_runs, p):
        raise ValueError(
            f"noise_std must be one number, one per accelerometer ({p}) or (n_runs, p), got shape {s.shape}"
        )
    if not (np.isfinite(s).all() and (s >= 0).all()):
        raise ValueError("noise_std must be finite standard deviations >= 0 m/s^2")
    return np.array(s)


class NoiseCovariance:
    """Cov v per unit variance of each accelerometer's noise, stepped with the estimator (module docstring).

    Parameters
    ----------
    windows, mq, c, n_full, n_plant, p : int
        Slots, moments per window, positions, the estimated state's size (bias included), the
        plant's states (2c) and accelerometers.
    n_runs : int
    """

    def __init__(self, windows: int, mq: int, c: int, n_full: int, n_plant: int, p: int, n_runs: int) -> None:
        self.N, self.mq, self.c, self.nf, self.npl, self.p, self.n_runs = windows, mq, c, n_full, n_plant, p, n_runs
        self.na = n_full + c  # the augmented estimate [x; bias; int q]
        self._o = windows * mq  # first column of the offsets
        self._a = self._o + windows * c  # of the anchor
        self._e = self._a + n_full  # of the latest sample's noise
        self.D = self._e + p
        self.Q = np.zeros((1, p, self.D, self.D))  # (1 or n_runs, p, D, D)
        self.has_anchor = False  # whether an estimate exists to predict a dropped sample from
        # whether the latest estimate's rows (_E) still map the current v: no window (re)started since
        # (then a dropped sample is predicted from them; else from the anchor a, assigned at the restart)
        self.rows_valid = False
        self.x0_mode: str | None = None  # the latest estimate's x(0) ("frozen", "own", "missing")
        # this sample's restart map T and x(0)'s freeze (G rows, q slice), for a run kept to the table (V11)
        self.last_T: np.ndarray | None = None
        self.last_freeze: tuple | None = None
        self.frozen: np.ndarray | None = None  # Cov of x(0) per unit variance, (1 or R, p, npl, npl), once frozen
        self.cov: np.ndarray | None = (
            None  # the latest estimate's, (1 or R, p, m, m): [xa; x0 of the window; x0 of run]
        )
        self.x0_known = False  # whether the latest estimate's x(0) of the run exists
        self._eye_p, self._eye_c = np.eye(p), np.eye(c)
        self._fresh = self._eye_p[:, :, None] * self._eye_p[:, None, :]  # copy r: unit variance on e_r
        self._pos, self._vel = np.arange(c), np.arange(c, 2 * c)
        self.inexact = np.zeros(n_runs, dtype=bool)  # runs with a held sample found after the first estimate
        # before the first estimate: each predicted or held output's noise, per run, as weights on the read
        # outputs' fresh noises: reps[r][(t, output)] = {(t_l, output_l): weight}
        self.reps: list[dict] = [{} for _ in range(n_runs)]
        self._E: np.ndarray | None = None  # the latest estimate's map (m, D)

    def q(self, j: int) -> slice:
        return slice(j * self.mq, (j + 1) * self.mq)

    def off(self, j: int) -> slice:
        return slice(self._o + j * self.c, self._o + (j + 1) * self.c)

    def sample(self, read: np.ndarray, predict: np.ndarray | None) -> None:
        """The latest sample's noise e: fresh where read ((n_runs, p) bool), ``predict`` (p, n_full) @ a
        where dropped after the first estimate (C Phi(t - t_a)); zero where dropped before it."""
        Q, e = self.Q, slice(self._e, self.D)
        self.last_T = self.last_freeze = None
        if read.all():
            Q[:, :, e, :] = 0.0
            Q[:, :, :, e] = 0.0
            Q[:, :, e, e] = self._fresh
            return
        if Q.shape[0] == 1:  # from the first drop on, one Q per run
            self.Q = Q = np.repeat(Q, self.n_runs, axis=0)
        M = np.zeros((self.n_runs, self.p, self.D))  # e of each run as a map of v
        if predict is not None and self.has_anchor:
            if self.rows_valid:  # C Phi(t - t_a) times the latest estimate's state rows (v unchanged since)
                M[:] = np.where(read[:, :, None], 0.0, (predict @ self._E[: self.nf])[None])
            else:  # ... or times the anchor the restart since assigned from them
                M[:, :, self._a : self._e] = np.where(read[:, :, None], 0.0, predict[None])
        # else: before the first estimate, predicted() gives the dropped outputs' rows
        rows = M[:, None] @ Q  # (R, copies, p, D)
        Q[:, :, e, :] = rows
        Q[:, :, :, e] = np.swapaxes(rows, -1, -2)
        Q[:, :, e, e] = rows @ np.swapaxes(M, -1, -2)[:, None]
        fresh = read.astype(float)  # copy s: variance 1 on e_s where read
        Q[:, :, e, e] += np.einsum("rs,sp,sq->rspq", fresh, self._eye_p, self._eye_p)

    def take(self, j: int, omega: float, W: np.ndarray, run: int | None = None) -> None:
        """Window j takes the sample: q_j += omega W e (W of shape (mq, p)); in one run only with ``run``."""
        Q, qj, e = self.Q if run is None else self.Q[run : run + 1], self.q(j), slice(self._e, self.D)
        K = omega * W
        Q[:, :, qj, :] += K @ Q[:, :, e, :]
        Q[:, :, :, qj] += Q[:, :, :, e] @ K.T

    # -- samples predicted before the first estimate (:mod:`.dropout`'s least-squares fit) --------------------
    # Then v holds the windows' moments only, each q_j = sum_i omega_i W_i z_i over the samples it took (their
    # (omega, W) in its log), and every z_i is a read output's fresh noise or a combination of them (a rep).

    def rep_of(self, r: int, t: float, o: int) -> dict:
        """The noise of output o of the sample at t of run r, as weights on fresh noises."""
        got = self.reps[r].get((t, o))
        return {(t, o): 1.0} if got is None else got

    def _cov_q(self, r: int, rep: dict, logs: list) -> np.ndarray:
        """Cov(v, z) per copy, (p, D), for z = rep (run r, before the first estimate: the q blocks only)."""
        out = np.zeros((self.p, self.D))
        times, outputs, weights = _arrays(rep)
        for j, log in logs:  # the windows that took a fresh noise of the combination: sum of w omega W[:, s]
            T, KW = log.arrays()
            if not T.size:
                continue
            at = np.minimum(np.searchsorted(T, times), T.size - 1)
            hit = T[at] == times
            if hit.any():
                s = outputs[hit]
                np.add.at(out[:, self.q(j)], s, weights[hit, None] * KW[at[hit], :, s])
        for (t_d, o_d), rep_d in self.reps[r].items():  # ... and a predicted sample that shares some
            overlap = _overlap(rep, rep_d, self.p)
            if not overlap.any():
                continue
            for j, log in logs:
                got = log.get(t_d)
                if got is not None:
                    out[:, self.q(j)] += overlap[:, None] * (got[0] * got[1][:, o_d])[None]
        return out

    def _var(self, reps: list) -> np.ndarray:
        """Cov of the combinations ``reps`` per copy, (p, len, len)."""
        out = np.zeros((self.p, len(reps), len(reps)))
        for a, ra in enumerate(reps):
            for b, rb in enumerate(reps):
                out[:, a, b] = _overlap(ra, rb, self.p)
        return out

    def predicted(self, r: int, t: float, outputs, reps: list, logs: list) -> None:
        """Run r's sample at t has ``outputs`` predicted from the read samples (before the first estimate), their
        noises ``reps``: the e rows of those outputs (after :meth:`sample`, before the windows take it)."""
        Q = self.Q[r]  # per run already: sample() saw the drop
        for k, o in enumerate(outputs):
            row = self._cov_q(r, reps[k], logs)
            Q[:, self._e + o, :] = row
            Q[:, :, self._e + o] = row
        e = self._e + np.asarray(outputs)
        Q[:, e[:, None], e[None, :]] = self._var(reps)
        for k, o in enumerate(outputs):
            self.reps[r][(t, o)] = Rep(reps[k])

    def mend(self, r: int, t: float, o: int, found: dict, logs: list) -> None:
        """Run r's held output o at t is found (:mod:`.dropout`): each window that took it takes the correction
        found - held too. Uses the e rows as scratch (before the first estimate nothing else reads them)."""
        held = self.rep_of(r, t, o)
        delta = dict(found)
        for key, w in held.items():
            delta[key] = delta.get(key, 0.0) - w
        Q, e = self.Q[r], self._e + o
        row = self._cov_q(r, delta, logs)
        Q[:, e, :] = row
        Q[:, :, e] = row
        Q[:, e, e] = self._var([delta])[:, 0, 0]
        for j, log in logs:
            got = log.get(t)
            if got is not None:
                W = np.zeros_like(got[1])
                W[:, o] = got[1][:, o]
                self.take(j, got[0], W, run=r)
        self.reps[r][(t, o)] = Rep(found)

    def window_map(self, j: int, H: np.ndarray, G: np.ndarray) -> np.ndarray:
        """E of window j alone: rows [x_a (na): H q_j, + o_j on the integral rows; x0 of the window (npl): G q_j]."""
        E = np.zeros((self.na + self.npl, self.D))
        qj = self.q(j)
        E[: self.na, qj] = H
        E[self.nf : self.na, self.off(j)] = self._eye_c
        E[self.na :, qj] = G[: self.npl]
        return E

    def estimate(self, E_old: np.ndarray, E_new: np.ndarray | None, weight: float, x0: str) -> None:
        """The estimate's covariance, from the supplying windows' maps and the oldest's weight; ``x0`` is
        "frozen", "own" (the first window's own, E_old's) or "missing". A dropped sample is predicted from
        its rows until a window restarts (:meth:`sample`, :meth:`restart`): v itself is left alone."""
        na, npl = self.na, self.npl
        if E_new is None or weight == 1.0:
            E = np.concatenate([E_old, E_old[na:]])
        else:
            mixed = weight * E_old[:na] + (1.0 - weight) * E_new[:na]
            own = E_old[na:] if weight >= 0.5 else E_new[na:]
            E = np.concatenate([mixed, own, E_old[na:]])
        Q = self.Q
        EQ = E @ Q
        cov = EQ @ E.T
        if x0 == "frozen":
            cov[:, :, na + npl :, :] = np.nan
            cov[:, :, :, na + npl :] = np.nan
            cov[:, :, na + npl :, na + npl :] = self.frozen  # (1 or R): Q is never shared again once per run
        elif x0 == "missing":
            cov[:, :, na + npl :, :] = np.nan
            cov[:, :, :, na + npl :] = np.nan
        self.cov, self._E, self.x0_mode = cov, E, x0
        self.has_anchor = self.rows_valid = True

    def restart(self, due: list, endings: dict, blind: bool) -> None:
        """Slots (j, restart) open after the sample: o_j <- o_j + (integral rows of H_j) q_j (``endings[j]``
        = (H, G) of the ending window) or the estimate's integral (zero while ``blind``); q_j <- 0. The
        first window's x(0) freezes at its first restart. With an estimate at this sample, the anchor
        a <- its state rows (a dropped sample is predicted from it until the next estimate)."""
        T = np.eye(self.D)
        nf, na = self.nf, self.na
        if self.cov is not None:
            T[self._a : self._e] = self._E[:nf]
        for j, restart in due:
            qj, oj = self.q(j), self.off(j)
            if restart:
                H, G = endings[j]
                if j == 0 and self.frozen is None:
                    Gq = G[: self.npl]
                    Qq = self.Q[:, :, qj, qj]
                    self.frozen = np.einsum("am,rsmk,bk->rsab", Gq, Qq, Gq)
                    self.last_freeze = (Gq, qj)
                row = np.zeros((self.c, self.D))
                row[:, oj] = np.eye(self.c)
                row[:, qj] = H[nf:na]
            else:
                row = np.zeros((self.c, self.D)) if blind else self._E[nf:na]
            T[oj] = row
            T[qj] = 0.0
        self.Q = T @ self.Q @ T.T
        self.last_T, self.rows_valid = T, False

    def record(self) -> Row:
        """What a run kept to the table needs of this sample (one run's Q, per copy): :class:`Row`."""
        est = self.cov is not None
        return Row(
            self.Q[0].copy(),
            self._E if est else None,
            self.x0_mode if est else None,
            self.frozen,
            self.has_anchor,
            self.rows_valid,
            self._E,
            self.last_T,
            self.last_freeze,
        )

    def copies(self) -> np.ndarray | None:
        """The latest estimate's unit-variance moments per copy, while every run shares Q, (p, m + c + npl^2):
        the variance of every estimated row (m of them), cov(x, xdot) per cart, the state's covariance;
        None without an estimate. What :class:`StdTable` keeps per sample."""
        cov = self.cov
        if cov is None:
            return None
        cov = cov[0]
        npl = self.npl
        diag = np.einsum("smm->sm", cov)
        return np.concatenate([diag, cov[:, self._pos, self._vel], cov[:, :npl, :npl].reshape(self.p, -1)], axis=1)

    def std(self, sigma: np.ndarray, bias: bool, weights: Weights | None = None) -> GeneralEstimateStd:
        """The latest estimate's standard deviations for noise of std ``sigma`` (n_runs, p); NaN without one.
        ``weights``: ``Weights(sigma)``, if the caller keeps it.

        While every run shares Q and sigma, the arrays are computed once and copied to the runs
        (read-only)."""
        c, npl, nf, na = self.c, self.npl, self.nf, self.na
        if self.cov is None or self.cov.shape[0] == 1:
            return std_of(self.copies(), weights or Weights(sigma), bias, c, npl, nf, ~self.inexact)
        var2 = sigma**2
        cov = self.cov
        pos, vel = self._pos, self._vel
        var = np.einsum("rs,rsm->rm", var2, np.einsum("rsmm->rsm", cov))
        cxv = np.einsum("rs,rsc->rc", var2, cov[:, :, pos, vel])
        state = np.einsum("rs,rsab->rab", var2, cov[:, :, :npl, :npl])
        std = np.sqrt(np.maximum(var, 0.0))  # NaN stays NaN (x(0) from a younger window, no estimate)
        return _fields(std, cxv, state, sigma, bias, c, npl, nf, na, ~self.inexact)


class Rep(dict):
    """A sample's noise as weights on the read samples' fresh noises, {(t, output): weight}, with its
    arrays (:func:`_arrays`) once made."""

    arrays: tuple | None = None


def _arrays(rep: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(times, outputs, weights) of a noise's combination ``rep``; kept on a :class:`Rep`."""
    got = getattr(rep, "arrays", None)
    if got is None:
        keys = list(rep)
        got = (
            np.array([key[0] for key in keys], dtype=float),
            np.array([key[1] for key in keys], dtype=np.intp),
            np.fromiter(rep.values(), dtype=float, count=len(keys)),
        )
        if isinstance(rep, Rep):
            rep.arrays = got
    return got


def _overlap(a: dict, b: dict, p: int) -> np.ndarray:
    """Cov of two combinations of fresh unit noises per copy (output), (p,): their common terms' products."""
    ta, sa, wa = _arrays(a)
    tb, sb, wb = _arrays(b)
    out = np.zeros(p)
    for s in range(p):
        if p == 1:
            ia, ib = np.intersect1d(ta, tb, assume_unique=True, return_indices=True)[1:]
            out[0] = wa[ia] @ wb[ib]
        else:
            ma, mb = np.flatnonzero(sa == s), np.flatnonzero(sb == s)
            ia, ib = np.intersect1d(ta[ma], tb[mb], assume_unique=True, return_indices=True)[1:]
            out[s] = wa[ma[ia]] @ wb[mb[ib]]
    return out


class WeightLog(dict):
    """(omega, W) of each sample a window took, by time, while a held sample may still be mended; with
    omega W stacked in time order when asked for (the covariance's sums over the samples,
    :meth:`NoiseCovariance._cov_q`), extended by the samples taken since (entries are only added)."""

    def __init__(self, mq: int, p: int) -> None:
        super().__init__()
        self._t, self._kw, self.n = np.empty(0), np.empty((0, mq, p)), 0

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(times (n,), omega W (n, mq, p)) in the order taken."""
        if len(self) > self.n:
            new = list(islice(self.items(), self.n, None))
            self._t = np.concatenate([self._t, [t for t, _ in new]])
            self._kw = np.concatenate([self._kw, [omega * W for _, (omega, W) in new]])
            self.n = len(self)
        return self._t, self._kw


@dataclass(frozen=True)
class Row:
    """The reference's noise state after one sample of the grid (:meth:`NoiseCovariance.record`): what a
    run that differs from it by a constant Delta (:mod:`.general_difference`) reads and starts from.

    Attributes
    ----------
    Q : (p, D, D) Cov v per copy, after the sample (its restarts included).
    E : (m, D) the estimate's map at the sample, None without one; x0 : its x(0) ("frozen", "own", "missing").
    frozen : (1, p, npl, npl) x(0)'s covariance once frozen, else None.
    has_anchor, rows_valid : the state of :meth:`NoiseCovariance.sample`'s prediction; E_last its rows.
    T : the sample's restart map (D, D), None without one; freeze : (G rows, q slice) at x(0)'s freeze.
    """

    Q: np.ndarray
    E: np.ndarray | None
    x0: str | None
    frozen: np.ndarray | None
    has_anchor: bool
    rows_valid: bool
    E_last: np.ndarray | None
    T: np.ndarray | None
    freeze: tuple | None


class Weights:
    """The copies' weights sigma^2 of a noise level ``sigma`` (n_runs, p): one row while every run shares it."""

    def __init__(self, sigma: np.ndarray) -> None:
        self.sigma, self.n_runs = sigma, sigma.shape[0]
        self.shared = self.n_runs == 1 or bool((sigma == sigma[0]).all())
        self.var2 = sigma[:1] ** 2 if self.shared else sigma**2  # (1 or R, p)
        self._first = np.zeros(self.n_runs, dtype=np.intp)

    def spread(self, a: np.ndarray) -> np.ndarray:
        """The one row of ``a`` (1, ...) for every run, (n_runs, ...), a read-only copy."""
        out = a.take(self._first, axis=0)
        out.flags.writeable = False
        return out


def std_of(copies, weights: Weights, bias: bool, c: int, npl: int, nf: int, exact: np.ndarray) -> GeneralEstimateStd:
    """The standard deviations from the unit-variance moments per copy shared by every run
    (:meth:`NoiseCovariance.copies`, None: no estimate) for the noise level of ``weights``."""
    na = nf + c
    m = na + 2 * npl
    var2, R = weights.var2, weights.n_runs
    if copies is None:
        std = np.full((len(var2), m), np.nan)
        cxv, state = np.full((len(var2), c), np.nan), np.full((len(var2), npl, npl), np.nan)
    else:  # weigh each copy's diagonal, not whole matrices
        v = var2 @ copies
        std = np.sqrt(np.maximum(v[:, :m], 0.0))  # NaN stays NaN (x(0) from a younger window)
        cxv, state = v[:, m : m + c], v[:, m + c :].reshape(-1, npl, npl)
    if weights.shared and R > 1:  # the one row for every run, read-only (np.broadcast_to's views cost more)
        std, cxv, state = weights.spread(std), weights.spread(cxv), weights.spread(state)
    return _fields(std, cxv, state, weights.sigma, bias, c, npl, nf, na, exact)


def _fields(std, cxv, state, sigma, bias: bool, c: int, npl: int, nf: int, na: int, exact) -> GeneralEstimateStd:
    x0 = std[:, na + npl :]
    return GeneralEstimateStd(
        x=std[:, :c],
        xdot=std[:, c:npl],
        x_int=std[:, nf:na],
        x0=x0[:, :c],
        xdot0=x0[:, c:npl],
        bias=std[:, npl:nf] if bias else None,
        cov_x_xdot=cxv,
        state=state,
        noise_std=sigma,
        exact=exact,
    )


class StdTable(GrowingTable):
    """The unit-variance moments of every estimate per sample index of a uniform grid, shared per
    process (the fast path of :class:`~.general_estimator.GeneralEstimator`: a lookup per sample).

    On a uniform grid with no dropped sample Q, and so every estimate's covariance, depends on the
    sample index alone (the windows' ages, the schedule, the cross-fade), never on the data or the
    first sample's time; one reference run of one copy, fed zeros at t = i h, gives them for every
    run and every estimator of the same system, configuration and h. A run that drops a sample keeps
    to the table through its difference from the reference (:mod:`.general_difference`, which reads
    the reference's noise states, :meth:`state`, kept for the first :attr:`cov_max` samples); at an
    interval off the grid (or past :attr:`rows` or :attr:`cov_max` samples) a run carries its own Q
    from there (:meth:`state_at`). Rows are :meth:`NoiseCovariance.copies`, None where no estimate exists.

    Parameters
    ----------
    reference : callable
        ``reference()``: a fresh estimator that carries its covariance itself (one run).
    h : float
        The grid's step in s.
    row_size : int
        Floats per row (bounds the table's memory to about 32 MB).
    """

    BYTES = 32e6
    COV_BYTES = 48e6  # the reference's noise states (:class:`Row`), kept for the first cov_max samples

    def __init__(self, reference, h: float, row_size: int, cov_size: int = 0) -> None:
        super().__init__()
        self.reference, self.h = reference, h
        self.rows = int(min(200_000, max(self.BLOCK, self.BYTES // (8 * row_size))))  # samples tabled at most
        # samples whose noise state is kept too (a run that drops samples keeps to the table through them)
        self.cov_max = 0 if not cov_size else int(min(self.rows, max(self.BLOCK, self.COV_BYTES // (8 * cov_size))))
        self.values: list = []
        self.states: list[Row] = []
        self._ref = None

    @property
    def limit(self) -> int:
        """Rows a prefetch builds at most (:attr:`rows`)."""
        return self.rows

    def at(self, k: int):
        """Row k (k < :attr:`rows`), built :attr:`AHEAD` rows at a time (a live run's are kept ahead
        of it a row or two per sample, :mod:`.table_growth`)."""
        self.ensure(k)
        return self.values[k]

    def _build(self, n: int) -> None:
        """Feed the reference zeros up to n rows, each row as the reference gives it."""
        if self._ref is None:
            self._ref = self.reference()
        ref, values = self._ref, self.values
        zero = np.zeros((1, ref.sys.p))
        states = self.states
        for i in range(len(values), n):
            ref.update(i * self.h, zero, 0.0)
            values.append(ref._var.copies())
            if i < self.cov_max:
                states.append(ref._var.record())
        self.built = n

    def state(self, k: int) -> Row:
        """The reference's noise state after sample k (k < :attr:`cov_max`)."""
        self.ensure(k)
        return self.states[k]

    def state_at(self, k: int):
        """A reference estimator that has taken the samples 0 .. k (its covariance is a run's at k)."""
        ref = self.reference()
        zero = np.zeros((1, ref.sys.p))
        for i in range(k + 1):
            ref.update(i * self.h, zero, 0.0)
        return ref

    _shared: dict[tuple, StdTable] = {}

    @classmethod
    def shared(cls, key: tuple, reference, h: float, row_size: int, cov_size: int = 0) -> StdTable:
        return cls._shared_table(key, lambda: cls(reference, h, row_size, cov_size))
