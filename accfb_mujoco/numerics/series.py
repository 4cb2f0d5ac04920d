"""The estimator over whole arrays of samples, with irregular timestamps as cheap as uniform ones.

On a uniform grid the step matrices come from the per-process tables (:class:`.tables.AgeTables`).
Off it, every interval has its own length, so K and G = P^-1 R would be computed sample by sample.
Here they depend on the times alone, and the times are known in advance: a shadow
:class:`.schedule.Schedule` walks the times first, and the weights (:meth:`weights_many`), K, the
moments of 1 and G of every window at every sample come from a few vectorised calls per block of
samples. The estimator then runs its one sequential path (:meth:`.AlgebraicEstimator.update_values`),
taking the step matrices from the block.

Entry point: :func:`estimate_series`.
"""

from __future__ import annotations

import numpy as np

from .config import ESTIMATE_FIELDS
from .schedule import Schedule
from .windows import stored_empty

FIELDS = ("x_int", "x", "xdot", "x0", "xdot0", "window_x0", "window_xdot0")


class SeriesMatrices:
    """K for every interval, G for every solve, and the step matrices of one estimator over known
    sample times, the step matrices kept as a bank of ``single`` run or a batch multiplies with them
    (:func:`.windows.stored`)."""

    # Samples per block: about 1.3 MB of step matrices with two windows, in the caches still when
    # the samples take them (2048 samples, 10 MB, took twice as long per sample).
    BLOCK = 256

    def __init__(self, mats, quadrature, config, t: np.ndarray, single: bool = False) -> None:
        self._mats, self._quad, self._t = mats, quadrature, t
        self._single = single
        W, n = config.windows, mats.n
        self._shadow = Schedule(config)
        self._U = np.zeros((W, n))  # the moments of 1 of each slot, carried across blocks
        self._base = -1  # sample index of the block's first row
        self._K = np.zeros((0, W, 3, 2 * n))
        self._G = np.zeros((0, W, mats.n_unknowns, mats.n_features))
        self._S = np.zeros((0, W, 2 * n + mats.n_unknowns, 3 + 2 * n))  # the block's, as the bank takes them
        self._room = None  # the block's step matrices, as the bank takes them
        self.k = -1  # the sample being processed

    def step(self) -> np.ndarray | None:
        """Move to the next sample; the step matrix of every slot (None at the first sample)."""
        self.k += 1
        if self.k == 0:
            self._shadow.first(float(self._t[0]))
            return None
        if self.k - self._base >= len(self._S):
            self._build(self.k)
        return self._S[self.k - self._base]

    def G(self, j: int) -> np.ndarray:
        """G of slot j at the current sample."""
        return self._G[self.k - self._base, j]

    def _build(self, lo: int) -> None:
        sch, mats = self._shadow, self._mats
        hi = min(lo + self.BLOCK, len(self._t))
        t = self._t[lo:hi].tolist()  # Python floats: the schedule's arithmetic is scalar
        W = len(sch.start)
        intervals = []  # (row, slot, s0, s1)
        real = ([], [], [], [])  # the real intervals' rows, slots, s0 and s1
        solves = []  # (row, slot, s, record index of its last interval)
        where = []  # for each record, its row in U_at (the real intervals): -1 for a restart mark
        prev_age, age = sch.prev_age, sch.age
        for row in range(hi - lo):
            active = sch.advance(t[row], None)
            last = {}
            for j in active:
                last[j] = len(intervals)
                intervals.append((row, j, prev_age[j], age[j]))
                where.append(len(real[0]))
                for column, value in zip(real, (row, j, prev_age[j], age[j]), strict=True):
                    column.append(value)
            supply, resets = sch.supplied, sch.due
            need = []
            if supply is not None:
                old, new, weight = supply
                need = [old] if weight == 1.0 else sorted((old, new))
            for j, restart in resets:
                if restart and j not in need:
                    need = sorted(need + [j])
            solves += [(row, j, age[j], last[j]) for j in need]
            for j, _ in resets:
                sch.open(j, t[row])
                intervals.append((row, j, None, None))  # marks a restart: U starts again from 0
                where.append(-1)
        rows = hi - lo
        n = mats.n
        self._K = np.zeros((rows, W, 3, 2 * n))
        self._G = np.full((rows, W, mats.n_unknowns, mats.n_features), np.nan)
        dU = np.zeros((0, n))
        if real[0]:
            r_row, r_slot, s0, s1 = (np.array(c) for c in real)
            # the weights once per interval length: the windows' intervals of a sample share it
            weights = self._quad.weights_many(self._t[lo:hi] - self._t[lo - 1 : hi - 1], n)
            K, dU = mats.interval(s0, s1, tuple(w[r_row] for w in weights))
            self._K[r_row, r_slot] = K
        # U after each interval: sequential sums per slot and window life, as the streaming path
        # adds them (np.cumsum accumulates left to right)
        U_at = np.empty((len(real[0]), n))
        i_real = 0
        by_slot: dict[int, list[int]] = {}
        for _, j, s0, _ in intervals:
            if s0 is None:
                self._flush(j, by_slot.pop(j, []), dU, U_at)
                self._U[j] = 0.0
            else:
                by_slot.setdefault(j, []).append(i_real)
                i_real += 1
        for j, rows_j in by_slot.items():
            self._flush(j, rows_j, dU, U_at)
        if solves:
            g_row, g_slot, s, at = zip(*solves, strict=True)
            G = mats.solver(np.array(s), U_at[[where[i] for i in at]])
            self._G[list(g_row), list(g_slot)] = G
        if self._room is None:  # one room for every block's step matrices
            self._room = stored_empty((self.BLOCK, W, 2 * n + mats.n_unknowns, 3 + 2 * n), self._single)[1]
        self._S = mats.fused(self._K, self._G, out=self._room[:rows])
        self._base = lo

    def _flush(self, j: int, rows: list[int], dU: np.ndarray, U_at: np.ndarray) -> None:
        """U of slot j after each of its intervals ``rows`` (one window life), from its carried U."""
        if rows:
            U = np.cumsum(np.concatenate([self._U[j][None], dU[rows]]), axis=0)
            U_at[rows] = U[1:]
            self._U[j] = U[-1]


def estimate_series(estimator, t, y, v) -> dict[str, np.ndarray]:
    """Run a fresh ``estimator`` over whole arrays; irregular times cost about what uniform ones do.

    Parameters
    ----------
    estimator : AlgebraicEstimator
        Not yet fed any sample; its ``n_runs`` sets the number of runs R.
    t : array of shape (K,)
        Sample times in s, increasing (irregular allowed).
    y, v : arrays of shape (K,) or (R, K)
        Row k pairs the acceleration y read at t_k (m/s^2, NaN: dropped) with the normalised
        force v (m/s^2) acting when it was read, the one held over [t_(k-1), t_k].

    Returns
    -------
    dict
        ``valid`` (K,) bool; ``x_int``, ``x``, ``xdot``, ``x0``, ``xdot0``, ``window_x0``,
        ``window_xdot0`` and, for sets with a bias, ``bias``, each (R, K), NaN where no estimate
        exists; ``window_start`` (K,).
    """
    if estimator._t_prev is not None:
        raise ValueError("estimate_series needs a fresh estimator")
    t = np.asarray(t, dtype=float).reshape(-1)
    R, n_samples = estimator.n_runs, t.size
    y = np.broadcast_to(np.asarray(y, dtype=float), (R, n_samples))
    v = np.broadcast_to(np.asarray(v, dtype=float), (R, n_samples))
    if n_samples > 1 and not np.all(np.diff(t) > 0):
        k = int(np.argmax(~(np.diff(t) > 0))) + 1
        raise ValueError(f"samples must come in increasing time: got t = {t[k]} s after {t[k - 1]} s")
    names = FIELDS + (("bias",) if estimator._i_bias is not None else ())
    out = {name: np.full((R, n_samples), np.nan) for name in names}
    out["window_start"] = np.full(n_samples, np.nan)
    out["valid"] = np.zeros(n_samples, dtype=bool)
    h = np.diff(t)
    uniform = h.size == 0 or bool(np.all(np.abs(h - h[0]) <= 1e-9 * h[0]))
    if not uniform:
        estimator._tabled = False
        estimator._series = SeriesMatrices(
            estimator._mats, estimator._quad, estimator.config, t, estimator._bank.single
        )
    # per-run values (:mod:`.runs`): floats for a single run
    yT, vT = (y[0].tolist(), v[0].tolist()) if R == 1 else (np.ascontiguousarray(y.T), np.ascontiguousarray(v.T))
    times = t.tolist()
    where = [(out[name], ESTIMATE_FIELDS.index(name)) for name in names]
    try:
        for k in range(n_samples):
            e = estimator.update_values(times[k], yT[k], vT[k])
            if e is None:
                continue
            out["valid"][k] = True
            out["window_start"][k] = e[7]
            for column, i in where:
                column[:, k] = e[i]
    finally:
        estimator._series = None
    return out
