r"""Dropped samples: one repair, from the plant model, for every estimator.

A non-finite sample is never integrated: it is predicted through the model. Every estimator works
on the continuous part of its samples, z = y - D u (the sample less the force it feeds straight
through), and z = C X with X the state the estimator knows, a constant accelerometer bias
included when it estimates one. Sampled with the force held over each interval,

.. math::
    X_{i+1} = \Phi(h_i) X_i + \Gamma(h_i) u_i, \qquad z_i = C X_i .

A dropped z is predicted

* from the latest estimate of X (bias included), propagated over the intervals since it;
* before the first estimate, from the read samples so far: X is fitted to them by least squares,
  exact for the model. While they do not determine it yet (the second sample of a run; with a
  bias state, the second and third), the dropped sample holds the previous value and is marked
  pending. As soon as the read samples determine X, every pending sample is found exactly and its
  correction handed to the estimator (:meth:`DropoutRepair.record` returns them), which adds its
  share to its moments.

So noise-free, a dropped sample costs nothing but rounding, with or without a bias state.

The estimator calls :meth:`DropoutRepair.fill` at a sample with non-finite entries, and
:meth:`DropoutRepair.record` at every sample that gives no estimate (and while a sample is
pending); :meth:`DropoutRepair.clear` once it has an estimate again. Drops are counted per run in
:attr:`DropoutRepair.dropped`.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .samples import FIRST_SAMPLE

# The status of a kept sample's outputs: read; dropped and found from the read ones (exact for the
# model); dropped and held (pending); dropped and predicted from an estimate. Only read outputs
# enter a fit.
READ, EXACT, HELD, PREDICTED = 0, 1, 2, 3
# The read samples determine X when their rows are at most this badly conditioned (a young run's
# two samples, with a bias state, are not: its dropped samples are then held). A least-squares fit
# predicts the samples near its rows well even when X itself is ill-determined: 1e8 kept a weak
# spring's held second sample (k = 1e-3 N/m with a bias) from ever being found, 187 m at eps.
COND_MAX = 1e12
LS_SAMPLES = 256  # the latest read samples a prediction fits (more cost more, predict no better)
# A held sample not found within this many samples after it stays held (the read samples never
# determined X well: a nearly unobservable plant), so that the kept samples stay few.
MAX_PENDING = LS_SAMPLES
MAX_ORIGINS = 8  # fits' origins whose transitions are kept (each up to LS_SAMPLES + its drops products)


class DropoutRepair:
    """Predicts the dropped samples of ``n_runs`` runs of X' = A X + B u, z = C X.

    Parameters
    ----------
    step : callable
        ``step(h)`` -> (Phi, Gamma) of the zero-order hold over h s, shapes (nx, nx) and (nx,).
    C : array, shape (p, nx)
        The continuous part of the p outputs, z = C X.
    n_runs : int
        Runs estimated at once; every array here has them along its first axis.
    track : bool
        Also keep, in :attr:`predictions`, how each sample predicted from the read ones depends on
        them (its noise weights), for an estimator's covariance. Off: nothing is computed.
    """

    def __init__(
        self, step: Callable[[float], tuple[np.ndarray, np.ndarray]], C, n_runs: int, track: bool = False
    ) -> None:
        self._step = step
        self.C = np.atleast_2d(np.asarray(C, dtype=float))
        self.p, self.nx = self.C.shape
        self.n_runs = n_runs
        self.dropped = np.zeros(n_runs, dtype=int)  # samples with a non-finite entry, per run
        self.pending = False  # a held sample waits to be found exactly
        self.kept = False  # samples are kept (call clear() once an estimate exists and nothing is pending)
        self._zoh: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        # the kept samples, in time order: (t, h since the previous sample, z (R, p), u (R,), status (R, p))
        self._samples: list[tuple] = []
        self._status: tuple | None = None  # (t, status) of the sample fill() took last
        self._read: np.ndarray | None = None  # the status of a sample read whole (_all_read)
        self._masks = np.zeros((0, n_runs, self.p), dtype=bool)  # the kept samples' read outputs (_read_masks)
        # with track: (kind, t, run, outputs (p,) bool, rows, weights) per prediction not from an estimate:
        # kind "exact" or "found" (a held sample found), z = weights @ [the read z of ``rows``, (t_l, output)
        # pairs] + terms free of noise; kind "held", rows None and weights the time of the sample it holds
        self.track = track
        self.predictions: list[tuple] = []
        self._fit: tuple | None = None  # (rows, pinv(obs)) of the latest fit, with track
        self._transitions: dict[int, list] = {}  # origin -> the transitions to each kept sample after it
        self._observed: dict[int, dict] = {}  # origin -> {kept sample: C Phi(origin -> it)} (every output read)

    def zoh(self, h: float) -> tuple[np.ndarray, np.ndarray]:
        """(Phi, Gamma) over h s, computed once per interval length."""
        got = self._zoh.get(h)
        if got is None:
            if len(self._zoh) >= 256:  # irregular times: keep the memory bounded
                self._zoh.clear()
            got = self._zoh[h] = self._step(h)
        return got

    def fill(self, t: float, h: float | None, z: np.ndarray, u: np.ndarray, anchor: tuple | None) -> np.ndarray:
        """z (n_runs, p) at t with its non-finite entries predicted; a new array.

        ``h``: s since the previous sample (None at the first); ``u``: (n_runs,) force held over
        that interval. ``anchor``: (t_a, X_a) the latest estimate of the state, X_a of shape
        (nx, n_runs) at time t_a, or None before the first.
        """
        bad = ~np.isfinite(z)
        if h is None:
            raise ValueError(FIRST_SAMPLE)
        self.dropped += bad.any(axis=1)
        z = np.array(z, dtype=float)
        status = np.where(bad, PREDICTED, READ)
        if anchor is not None:
            z[bad] = self._from_anchor(anchor, t, h, u)[bad]
        else:
            runs = np.flatnonzero(bad.any(axis=1))
            found = self._reconstruct_runs(runs, h, u) if runs.size else {}
            for r in runs:
                got = found.get(int(r))
                if got is None:  # the read samples do not determine X yet: hold, find it later
                    z[r, bad[r]] = self._samples[-1][2][r, bad[r]]
                    status[r, bad[r]] = HELD
                    self.pending = True
                    if self.track:
                        self.predictions.append(("held", t, r, bad[r].copy(), None, self._samples[-1][0]))
                else:
                    zr, fit = got
                    z[r, bad[r]] = zr[bad[r]]
                    status[r, bad[r]] = EXACT
                    if self.track:
                        rows, weights = self._fit = fit
                        self.predictions.append(("exact", t, r, bad[r].copy(), rows, weights[bad[r]]))
        self._status = (t, status)
        return z

    def record(self, t: float, h: float | None, z: np.ndarray, u: np.ndarray) -> list[tuple]:
        """Keep the sample at t (z (n_runs, p) as filled, u (n_runs,) held over the h s before it).

        Returns the corrections of pending samples that this one resolves: a list of
        (t_before, t_i, t_after, delta), delta of shape (n_runs, p) the exact z at t_i less the
        held one (0 in the other runs), t_before and t_after the neighbouring sample times.
        """
        filled, self._status = self._status, None
        status = filled[1] if filled is not None and filled[0] == t else self._all_read(np.shape(z))
        self._samples.append((t, h, np.array(z, dtype=float), np.array(u, dtype=float).reshape(-1), status))
        self.kept = True
        if not self.pending or not (status == READ).any():
            return []
        return self._resolve()

    def _all_read(self, shape: tuple) -> np.ndarray:
        """The status of a sample read whole, (n_runs, p): one read-only array shared by every such sample
        (only the statuses of dropped samples change later, and fill() makes those)."""
        got = self._read
        if got is None or got.shape != shape:
            got = self._read = np.full(shape, READ)
            got.flags.writeable = False
        return got

    def clear(self) -> None:
        """An estimate exists and nothing is pending: the kept samples are no longer needed."""
        if not self.pending:
            self._samples = []
            self._masks = np.zeros((0, self.n_runs, self.p), dtype=bool)
            self._transitions = {}
            self._observed = {}
            self.kept = False

    def transition_since(self, t_a: float, h: float) -> np.ndarray:
        """Phi (nx, nx) from an anchor's time t_a to the sample h s after the latest kept one: the
        state's propagation :meth:`fill` applies to an anchor (its forced part aside)."""
        T = np.eye(self.nx)
        for t_i, h_i, *_ in self._samples:
            if t_i > t_a:
                T = self.zoh(h_i)[0] @ T
        return self.zoh(h)[0] @ T

    def _from_anchor(self, anchor: tuple, t: float, h: float, u: np.ndarray) -> np.ndarray:
        """C X at t, X propagated from the anchor over the kept intervals after it and the latest one."""
        t_a, X = anchor
        for t_i, h_i, _, u_i, _ in self._samples:
            if t_i > t_a:
                Phi, Gamma = self.zoh(h_i)
                X = np.einsum("ij,jr->ir", Phi, X) + Gamma[:, None] * u_i
        Phi, Gamma = self.zoh(h)
        X = np.einsum("ij,jr->ir", Phi, X) + Gamma[:, None] * u
        return self._output(X)

    def _output(self, X: np.ndarray) -> np.ndarray:
        """C X, (n_runs, p) from X (nx, n_runs), summed over the states in order."""
        C = self.C
        z = C[:, 0, None] * X[0]
        for j in range(1, self.nx):
            z = z + C[:, j, None] * X[j]
        return z.T

    def _rows(self, r: int, used: list[int]) -> tuple[np.ndarray, np.ndarray]:
        """obs X_origin = zfree for run r, origin = used[0]: the rows C Phi(origin -> i) of the read
        outputs of the kept samples ``used`` (ascending), and their z less the forced response from
        zero at the origin under the held forces."""
        origin = used[0]
        P, xf = np.eye(self.nx), np.zeros(self.nx)  # Phi(origin -> i) and the forced response at i
        obs, zfree, wanted = [], [], set(used)
        for i in range(origin, used[-1] + 1):
            if i > origin:
                _, h_i, _, u_i, _ = self._samples[i]
                Phi, Gamma = self.zoh(h_i)
                P, xf = Phi @ P, Phi @ xf + Gamma * u_i[r]
            if i in wanted:
                rows = self._samples[i][4][r] == READ
                obs.append(self.C[rows] @ P)
                zfree.append(self._samples[i][2][r, rows] - self.C[rows] @ xf)
        return np.concatenate(obs), np.concatenate(zfree)

    def _state(self, r: int, before: int | None = None) -> tuple[int, np.ndarray] | None:
        """(origin, X at the origin sample, shape (nx, 1)) for run r, the least-squares fit of the
        model to the latest LS_SAMPLES read samples (all of them back to one before sample
        ``before``, when given); None while they do not determine X well (cond > COND_MAX).

        Exact noise-free. Under noise, a fit to many samples predicts a dropped one within about
        the noise; an exact solve from the fewest (two, or three with a bias state) would
        extrapolate it, amplified several times, and predicted samples would compound it.
        """
        read = [i for i, s in enumerate(self._samples) if (s[4][r] == READ).any()]
        first = max(0, len(read) - LS_SAMPLES)
        if before is not None:
            earlier = [j for j, i in enumerate(read) if i < before]
            if not earlier:
                return None
            first = min(first, earlier[-1])
        used = read[first:]
        if sum(int((self._samples[i][4][r] == READ).sum()) for i in used) < self.nx:
            return None
        obs, zfree = self._rows(r, used)
        sv = np.linalg.svd(obs, compute_uv=False)
        if not (sv[-1] > 0 and sv[0] <= COND_MAX * sv[-1]):
            return None
        if self.track:  # X's dependence on the read z, in the order _rows stacks them
            self._fit = (self._fit_rows(r, used), self._pinv(obs))
        return used[0], np.linalg.lstsq(obs, zfree, rcond=None)[0][:, None]

    def _propagate(self, r: int, origin: int, X: np.ndarray, to: int) -> np.ndarray:
        """X (nx, 1) at sample ``origin`` of run r carried to kept sample ``to``."""
        for m in range(origin + 1, to + 1):
            _, h_m, _, u_m, _ = self._samples[m]
            Phi, Gamma = self.zoh(h_m)
            X = np.einsum("ij,jr->ir", Phi, X) + Gamma[:, None] * u_m[r]
        return X

    def _reconstruct_runs(self, runs: np.ndarray, h: float, u: np.ndarray) -> dict[int, tuple]:
        """z of each of the ``runs`` at the sample h s after the kept ones, exact for the model: {run: (z (p,),
        the fit's (rows, weights) with track, else None)} for the runs whose read samples determine X (the
        others are left out: held). Each run's X is fitted by :meth:`_state`'s rule and carried over the kept
        intervals and h with its forces. Runs whose kept samples were read alike
        (an impulse oracle's batch, a batch on one clock with the same drops) share the fit's rows, its
        conditioning and its weights: computed once per such group, bit for bit as for each run alone."""
        samples = self._samples
        read = self._read_masks()[:, runs]  # (kept, runs, p)
        groups: dict[bytes, list[int]] = {}
        first: dict[bytes, int] = {}  # each group's first run's column of read
        for b, r in enumerate(runs.tolist()):
            key = read[:, b].tobytes()
            groups.setdefault(key, []).append(r)
            first.setdefault(key, b)
        out = {}
        for key, members in groups.items():
            got = self._state_runs(members, read[:, first[key]])
            if got is None:
                continue
            origin, X = got  # X (runs, nx): a row per run
            last = len(samples) - 1
            for m in range(origin + 1, last + 1):  # :meth:`_propagate`, a row per run
                _, h_m, _, u_m, _ = samples[m]
                Phi, Gamma = self.zoh(h_m)
                X = np.einsum("ij,rj->ri", Phi, X) + Gamma[None, :] * u_m[members][:, None]
            Phi, Gamma = self.zoh(h)
            X = np.einsum("ij,rj->ri", Phi, X) + Gamma[None, :] * u[members][:, None]
            fit = None
            if self.track:  # the prediction's weights on the read z: C Phi(h) Phi(origin -> latest) pinv(obs)
                rows, pinv = self._fit
                fit = (rows, self.C @ Phi @ self._transition(origin, last) @ pinv)
            z = self._output(X.T)
            for k, r in enumerate(members):
                out[r] = (z[k], fit)
        return out

    def _read_masks(self) -> np.ndarray:
        """Which outputs of every kept sample were read, (kept, n_runs, p) bool: extended by the samples kept
        since the previous call (a kept sample's read outputs never change: only a held one's status does)."""
        masks, kept = self._masks, len(self._samples)
        if masks.shape[0] < kept:
            new = np.array([s[4] == READ for s in self._samples[masks.shape[0] :]])
            masks = self._masks = new if masks.shape[0] == 0 else np.concatenate([masks, new])
        return masks

    def _state_runs(self, members: list[int], readable: np.ndarray) -> tuple[int, np.ndarray] | None:
        """:meth:`_state` (no ``before``) of runs whose kept samples were read alike, ``readable`` (kept, p)
        which of their outputs were: (origin, X (runs, nx))."""
        r = members[0]
        samples = self._samples
        read = np.flatnonzero(readable.any(axis=1)).tolist()
        used = read[max(0, len(read) - LS_SAMPLES) :]
        if int(readable[used].sum()) < self.nx:
            return None
        # :meth:`_rows` with a row per run: the rows C Phi(origin -> i) shared, each run's forced response
        origin = used[0]
        self._transition(origin, used[-1])  # the products Phi(origin -> i), shared by the groups of one origin
        chain = self._transitions[origin]
        observed = self._observed.setdefault(origin, {})
        xf = np.zeros((len(members), self.nx))
        forced, wanted = [], set(used)  # x_f (runs, nx) at each used sample
        for i in range(origin, used[-1] + 1):
            if i > origin:
                _, h_i, _, u_i, _ = samples[i]
                Phi, Gamma = self.zoh(h_i)
                xf = np.matmul(Phi, xf[:, :, None])[:, :, 0] + Gamma[None, :] * u_i[members][:, None]
            if i in wanted:
                forced.append(xf)
        # z - C x_f of the samples read whole in one product: a stacked np.matmul takes each sample's
        # (p, nx) @ (nx, 1) products as it does alone, the same bits (the others', their read rows, one by one)
        every = readable[used].all(axis=1).tolist()
        z = np.array([samples[i][2] for i in used])[:, members]  # (used, runs, p)
        whole = z - np.matmul(self.C, np.stack(forced)[:, :, :, None])[:, :, :, 0]
        obs, zfree = [], []
        for k, i in enumerate(used):
            if every[k]:
                row = observed.get(i)
                if row is None:
                    row = observed[i] = self.C @ chain[i - origin]
                obs.append(row)
                zfree.append(whole[k])
            else:
                Cr = self.C[readable[i]]
                obs.append(Cr @ chain[i - origin])
                zfree.append(z[k][:, readable[i]] - np.matmul(Cr, forced[k][:, :, None])[:, :, 0])
        obs, zfree = np.concatenate(obs), np.concatenate(zfree, axis=1)
        sv = np.linalg.svd(obs, compute_uv=False)
        if not (sv[-1] > 0 and sv[0] <= COND_MAX * sv[-1]):
            return None
        if self.track:
            self._fit = (self._fit_rows(r, used), self._pinv(obs))
        return used[0], np.array([np.linalg.lstsq(obs, zf, rcond=None)[0] for zf in zfree])

    def _fit_rows(self, r: int, used: list[int]) -> list[tuple]:
        """The (time, output) of each row of run r's fit to the kept samples ``used``, in :meth:`_rows`' order."""
        samples = self._samples
        if self.p == 1:  # a used sample's one output is read
            return [(samples[i][0], 0) for i in used]
        at, outputs = np.nonzero(np.array([samples[i][4][r] for i in used]) == READ)  # sample by sample
        return [(samples[used[a]][0], o) for a, o in zip(at.tolist(), outputs.tolist(), strict=True)]

    @staticmethod
    def _pinv(obs: np.ndarray) -> np.ndarray:
        """X's dependence on the fitted z: np.linalg.pinv's own steps, every singular value kept."""
        u, s, vt = np.linalg.svd(obs, full_matrices=False)
        return vt.T @ ((1.0 / s)[:, None] * u.T)

    def _transition(self, origin: int, to: int) -> np.ndarray:
        """The state transition from kept sample ``origin`` to kept sample ``to``, (nx, nx): the
        product Phi(h_to) ... Phi(h_origin+1), kept per origin and extended (the runs of a batch
        share their origins: the same products, not one per run and sample)."""
        chain = self._transitions.get(origin)
        if chain is None:
            if len(self._transitions) >= MAX_ORIGINS:  # the oldest origin's, recomputed if needed again
                oldest = next(iter(self._transitions))
                del self._transitions[oldest]
                self._observed.pop(oldest, None)
            chain = self._transitions[origin] = [np.eye(self.nx)]
        for m in range(origin + len(chain), to + 1):
            chain.append(self.zoh(self._samples[m][1])[0] @ chain[-1])
        return chain[to - origin]

    def _resolve(self) -> list[tuple]:
        """Find the held samples of every run whose read samples now determine X."""
        samples = self._samples
        deltas: dict[int, np.ndarray] = {}
        still = False
        for r in range(self.n_runs):
            # held outputs of earlier samples (one of the latest stays pending until the next)
            held = [i for i, s in enumerate(samples[:-1]) if (s[4][r] == HELD).any()]
            still |= bool((samples[-1][4][r] == HELD).any())
            if not held:
                continue
            got = self._state(r, before=held[0])
            if got is None:
                if len(samples) - held[0] <= MAX_PENDING:
                    still = True
                else:  # give up: they stay as held
                    for i in held:
                        status = samples[i][4][r]
                        status[status == HELD] = PREDICTED
                continue
            origin, X = got
            at = origin
            for i in held:
                X = self._propagate(r, at, X, i)
                at = i
                status = samples[i][4][r]
                mask = status == HELD
                exact = self._output(X)[0]
                delta = deltas.setdefault(i, np.zeros((self.n_runs, self.p)))
                delta[r, mask] = exact[mask] - samples[i][2][r, mask]
                samples[i][2][r, mask] = exact[mask]
                status[mask] = EXACT
                if self.track:
                    rows, pinv = self._fit
                    weights = (self.C @ self._transition(origin, i) @ pinv)[mask]
                    self.predictions.append(("found", samples[i][0], r, mask.copy(), rows, weights))
        self.pending = still
        return [(samples[i - 1][0], samples[i][0], samples[i + 1][0], d) for i, d in sorted(deltas.items())]


def noise_weights(predictions: list, times: list, runs) -> np.ndarray:
    """Each sample's noise as weights on the samples' own noise, per run, from a repair's
    ``predictions`` (``track``): (len(runs), K, K), [b, i, k] the weight of the noise of sample i
    (at ``times[i]``) in sample k as the estimator took it, for run ``runs[b]`` (the other runs'
    predictions are left out).

    A read sample is its own noise; a dropped one as the repair made it, in the order it predicted,
    held and found them: fitted (its weights on the read samples), held (the previous sample's, as
    it was then), or held and found later (the found weights replace the held ones). An estimator
    fed these columns as samples has, for its noise state, the sensitivities to every sample's noise.
    """
    K = len(times)
    index = {t: k for k, t in enumerate(times)}
    where = {int(r): b for b, r in enumerate(runs)}
    y = np.zeros((len(where), K, K))
    y[:, np.arange(K), np.arange(K)] = 1.0
    for kind, t, r, _, rows, weights in predictions:
        if r not in where:  # another run's
            continue
        b, k = where[r], index[t]
        if kind == "held":  # the previous sample's value, as it was then
            y[b, :, k] = y[b, :, index[weights]]
        else:
            column = y[b, :, k]  # a view
            column[:] = 0.0
            if len(rows) != weights.shape[1]:
                raise ValueError(f"{len(rows)} rows for {weights.shape[1]} weights")
            np.add.at(column, [index[t_l] for t_l, _ in rows], weights[0])  # in order, as += one by one
    return y
