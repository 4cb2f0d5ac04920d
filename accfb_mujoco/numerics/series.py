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
from .uncertainty import FIELDS as STD_FIELDS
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

    def K(self) -> np.ndarray:
        """K of every slot for the current sample's interval, (n_windows, 3, 2n)."""
        return self._K[self.k - self._base]

    def G(self, j: int) -> np.ndarray:
        """G of slot j at the current sample."""
        return self._G[self.k - self._base, j]

    def _build(self, lo: int) -> None:
        mats = self._mats
        hi = min(lo + self.BLOCK, len(self._t))
        rows, n = hi - lo, mats.n
        W = len(self._shadow.start)
        walk = _Walk(self._shadow, self._t, lo, hi)
        r_row, r_slot, s0, s1 = walk.intervals()
        self._K = np.zeros((rows, W, 3, 2 * n))
        self._G = np.full((rows, W, mats.n_unknowns, mats.n_features), np.nan)
        dU = np.zeros((0, n))
        if r_row.size:
            # the weights once per interval length: the windows' intervals of a sample share it
            weights = self._quad.weights_many(self._t[lo:hi] - self._t[lo - 1 : hi - 1], n)
            K, dU = mats.interval(s0, s1, np.stack(weights, axis=1)[r_row])
            self._K[r_row, r_slot] = K
        # U after each interval: sequential sums per slot and window life, as the streaming path
        # adds them (np.cumsum accumulates left to right); a (re)start begins a life from U = 0
        U_at = np.empty((r_row.size, n))
        for j in range(W):
            mine = np.flatnonzero(r_slot == j)  # in row order
            marks = walk.marks[j]
            life = np.searchsorted(marks, r_row[mine], side="left") if marks else np.zeros(mine.size, int)
            for g in range(len(marks) + 1):
                at = mine[life == g] if marks else mine
                U0 = self._U[j] if g == 0 else np.zeros(n)
                U = np.cumsum(np.concatenate([U0[None], dU[at]]), axis=0)
                U_at[at] = U[1:]
                self._U[j] = U[-1]
        g_row, g_slot = walk.solves()
        if g_row.size:
            at = walk.index[g_row, g_slot]
            self._G[g_row, g_slot] = mats.solver(s1[at], U_at[at])
        if self._room is None:  # one room for every block's step matrices
            self._room = stored_empty((self.BLOCK, W, 2 * n + mats.n_unknowns, 3 + 2 * n), self._single)[1]
        self._S = mats.fused(self._K, self._G, out=self._room[:rows])
        self._base = lo


class _Walk:
    """The shadow schedule walked over the samples lo..hi-1 of a block, with numpy between its events.

    Between two (re)starts the started slots, their start times and their order do not change, so
    each slot's ages are t - start over the whole stretch and the supplying slots follow from
    them, computed as :class:`.schedule.Schedule` computes them sample by sample (the same float
    operations). A sample where a window (re)starts goes through the schedule itself. It reads the
    schedule's thresholds (``_ends_at``, ``_live_from``, ``_fade``, ``start_threshold``), so a change to
    :class:`.schedule.Schedule`'s rules must be made here too (the irregular-grid tests compare the
    two paths).
    """

    def __init__(self, sch: Schedule, t_all: np.ndarray, lo: int, hi: int) -> None:
        self.sch = sch
        W = len(sch.start)
        rows = hi - lo
        t, t_prev = t_all[lo:hi], t_all[lo - 1 : hi - 1]
        self._chunks: list[tuple] = []  # (rows, slots, s0, s1) of real intervals, in row order
        self._solve: list[tuple] = []  # (rows, slots) of the solves
        self.marks: list[list[int]] = [[] for _ in range(W)]  # rows where each slot (re)starts
        r = 0
        while r < rows:
            # the next sample where something (re)starts: the schedule's own test (Schedule.resets)
            due = np.zeros(rows - r, dtype=bool)
            if sch.order:
                due |= t[r:] - sch.start[sch.order[0]] >= sch._ends_at
            if sch._waiting:
                due |= t[r:] - sch.t0 >= sch.start_threshold(sch._waiting[0])
            e = r + int(np.argmax(due)) if due.any() else rows
            if e > r:
                self._stretch(np.arange(r, e), t[r:e], t_prev[r:e])
            if e < rows:
                self._event(e, float(t[e]))
            r = e + 1
        parts = list(zip(*self._chunks, strict=True)) if self._chunks else [()] * 4
        self._real = tuple(
            np.concatenate(c) if c else np.zeros(0, dtype=int if i < 2 else float) for i, c in enumerate(parts)
        )
        self.index = np.full((rows, W), -1)
        self.index[self._real[0], self._real[1]] = np.arange(self._real[0].size)

    def intervals(self) -> tuple[np.ndarray, ...]:
        """Rows, slots, s0 and s1 of every real interval (a started window over a sample)."""
        return self._real

    def solves(self) -> tuple[np.ndarray, np.ndarray]:
        """Rows and slots of every solve the samples read."""
        if not self._solve:
            return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
        g_row, g_slot = zip(*self._solve, strict=True)
        return np.concatenate(g_row), np.concatenate(g_slot)

    def _stretch(self, rows: np.ndarray, t: np.ndarray, t_prev: np.ndarray) -> None:
        """Samples where nothing (re)starts: every started slot ages, as Schedule.advance does."""
        sch = self.sch
        age = {}
        for j in sch.active:
            start = sch.start[j]
            age[j] = t - start
            s0 = t_prev - start  # the age at the sample before (0 exactly at the start itself)
            self._chunks.append((rows, np.full(rows.size, j), s0, age[j]))
            sch.prev_age[j], sch.age[j], sch.index[j] = float(s0[-1]), float(age[j][-1]), -1
        order = sch.order
        if not order:
            return
        # Schedule.supply over the stretch
        old = order[0]
        live = age[old] >= sch._live_from
        self._solve.append((rows[live], np.full(int(live.sum()), old)))
        if len(order) >= 2 and sch._fade > 0:
            new = order[1]
            both = live & (age[new] >= sch._live_from)
            weight = (sch.config.t_max - age[old][both]) / sch._fade
            faded = np.flatnonzero(both)[weight < 1.0]  # weight 1.0 only when >= 1 (clipped)
            self._solve.append((rows[faded], np.full(faded.size, new)))

    def _event(self, row: int, t: float) -> None:
        """A sample where a window (re)starts, through the schedule itself."""
        sch = self.sch
        active = sch.advance(t, None)
        rows = np.array([row])
        for j in active:
            self._chunks.append((rows, np.array([j]), np.array([sch.prev_age[j]]), np.array([sch.age[j]])))
        need = []
        if sch.supplied is not None:
            old, new, weight = sch.supplied
            need = [old] if weight == 1.0 else sorted((old, new))
        for j, restart in sch.due:
            if restart and j not in need:
                need = sorted(need + [j])
        if need:
            self._solve.append((np.full(len(need), row), np.array(need)))
        for j, _ in sch.due:
            sch.open(j, t)
            self.marks[j].append(row)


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
        exists; ``window_start`` (K,). With an estimator made with ``noise_std``, also their
        standard deviations ``x_int_std``, ``x_std``, ``xdot_std``, ``x0_std``, ``xdot0_std`` (and
        ``bias_std``) and the covariance ``cov_x_xdot``, each (R, K), NaN where no estimate exists
        (:mod:`.uncertainty`).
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
    stds = ()
    if estimator._variance is not None:
        stds = tuple(f"{name}_std" for name in STD_FIELDS if name != "bias" or "bias" in names) + ("cov_x_xdot",)
        out.update({name: np.full((R, n_samples), np.nan) for name in stds})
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
    tabled: list[int] = []  # samples whose standard deviations the shared table holds (:class:`.uncertainty.StdTable`)
    try:
        for k in range(n_samples):
            e = estimator.update_values(times[k], yT[k], vT[k])
            if e is None:
                continue
            out["valid"][k] = True
            out["window_start"][k] = e[7]
            for column, i in where:
                column[:, k] = e[i]
            if stds:
                if estimator._std_table is not None and estimator._gate is None:  # tabled: filled below, all at once
                    tabled.append(k)
                    continue
                s = estimator.std
                for name in stds:
                    out[name][:, k] = getattr(s, name.removesuffix("_std"))
    finally:
        estimator._series = None
    if tabled:
        table, sigma = estimator._std_table or estimator._left_table, estimator._sigma[:, None]
        table.ensure(tabled[-1])
        rows = table.values[tabled]
        for name in stds:
            i = 6 if name == "cov_x_xdot" else STD_FIELDS.index(name.removesuffix("_std"))
            out[name][:, tabled] = rows[:, i] * (sigma * sigma if i == 6 else sigma)
    return out
