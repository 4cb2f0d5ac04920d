"""The running moments of every window of every run, stacked: a step of all windows is one product.

Slot j holds, per run, the rows [z0, z1, v | Y_0 .. Y_(n-1), V_0 .. V_(n-1) | gamma]: the
interval's inputs (z at its two ends and the held force v, the same in every slot), the window's
moments int s^k y ds and int s^k v ds (time counted from the window's start), and the solution
gamma of its equations at the latest sample. A step writes the inputs and multiplies every slot
by its step matrix S (:mod:`.tables`): [m', gamma] = S [z0, z1, v, m], the new moments and the
solution in one product. Two buffers take turns, the product reading one and writing the other;
nothing is allocated per step.

The product, and the same bits for a run alone and in a batch. BLAS picks its kernels, and the
order of its sums, by size: a run must not depend on the batch it is in (the run alone is the
batch of one, bit for bit). So every sum over the contracted axis is taken in order, multiplying
then adding, from zero, as written out:

* a batch: einsum with the runs as its innermost loop (runs last in memory), which sums over the
  contracted axis in order. It takes the product in two parts that give the same sums: the
  moments' rows, m' = m + (K^T [z0, z1, v]) (S's identity block adds m in one exact addition,
  its zeros add nothing), and gamma's rows only for the windows read at this sample;
* a single run has no runs axis to loop on (einsum would then sum along the contracted axis
  with vector partial sums). It takes matmul on step matrices stored with a zero column after
  each column (:func:`stored`): a matrix with no unit stride is one BLAS cannot take, and numpy
  then multiplies with its own loop, which sums in order. At this size, matmul's call costs less
  than half of einsum's, and the product is the largest part of a single run's estimator step.

tests/test_estimator_paths.py checks both products against the sum written out.
"""

from __future__ import annotations

import numpy as np


def stored(S: np.ndarray, single: bool) -> np.ndarray:
    """Step matrices (..., 2n + u, 3 + 2n) as a bank of ``single`` run or a batch multiplies
    with them: for a single run, each column followed by a column of zeros (module docstring);
    take the operand as ``stored(S)[..., COLUMNS[single]]``."""
    kept, view = stored_empty(S.shape, single)
    view[...] = S
    return kept


COLUMNS = {False: slice(None), True: slice(None, None, 2)}  # the step matrices' columns in stored()


def stored_empty(shape: tuple[int, ...], single: bool) -> tuple[np.ndarray, np.ndarray]:
    """Room for step matrices of ``shape`` (..., 2n + u, 3 + 2n) in :func:`stored`'s layout: the
    kept array, and the view of its step matrices to fill (every entry)."""
    if not single:
        out = np.empty(shape)
        return out, out
    out = np.zeros((*shape[:-1], 2 * shape[-1]))
    return out, out[..., ::2]


class WindowBank:
    """Moments of ``n_windows`` windows for ``n_runs`` runs, ``n`` moments of y and v, ``n_unknowns`` in gamma.

    Per-run values (the inputs, the offsets, gamma's rows) are plain floats for a single run and
    arrays of shape (n_runs,) for a batch (:mod:`.runs`).
    """

    def __init__(self, n_windows: int, n_runs: int, n: int, n_unknowns: int) -> None:
        self.n, self.n_unknowns, self.n_runs = n, n_unknowns, n_runs
        W, R, K = n_windows, n_runs, 3 + 2 * n
        rows = K + n_unknowns
        self._bufs = (np.zeros((W, rows, R)), np.zeros((W, rows, R)))
        self._cur = 0
        self.single = R == 1  # the layout of the step matrices this bank multiplies with (stored())
        # each buffer's (inputs and moments, where the product writes), reading one, writing the other
        self._operands = [(b[:, :K], c[:, 3:]) for b, c in zip(self._bufs, self._bufs[::-1], strict=True)]
        if self.single:
            # A single run's scalars go in and out through memoryviews of the buffers: Python
            # floats, with no numpy call per value (numpy's per-call cost is most of a step).
            self._views = [memoryview(b.reshape(-1)) for b in self._bufs]
            self._single_ops = [(view, *ops) for view, ops in zip(self._views, self._operands, strict=True)]
            self._slots = tuple((at, at + 1, at + 2) for at in range(0, W * rows, rows))  # each slot's inputs in a view
            self._gammas = tuple(slice(at + K, at + rows) for at in range(0, W * rows, rows))  # and its gamma
        else:
            self._inputs = [b[:, :3] for b in self._bufs]  # (W, 3, R) <- (z0, z1, v) arrays
            self._delta = np.empty((W, 2 * n, R))  # K^T [z0, z1, v] of every slot
        zero = 0.0 if R == 1 else np.zeros(R)
        self.x_int_offset = [zero] * W  # int x from t = 0 to each window's start, m*s (per-run values)
        self._m = slice(3, K)  # the moments' rows
        self._y = slice(3, 3 + n)
        self._g = slice(K, rows)  # gamma's rows

    def open(self, j: int, x_int_offset) -> None:
        """Start slot j afresh: no moments yet; ``x_int_offset`` (per-run values) is int x up to its start."""
        self._bufs[self._cur][j, self._m] = 0.0
        self.x_int_offset[j] = x_int_offset

    def step(self, z0, z1, v, S: np.ndarray, read=None) -> None:
        """Close one interval in every slot: [m', gamma] = S [z0, z1, v, m].

        z0, z1: z at the interval's ends; v: the force held over it (per-run values). S: every
        slot's step matrix, (slots, 2n + u, 3 + 2n), a view of :func:`stored` ones. A slot with
        no window has K = 0 in S, so its moments stay 0. ``read``: the slots whose gamma is read
        at this sample (a batch solves only those; None: every slot).
        """
        c = self._cur
        if self.single:
            view, inputs, out = self._single_ops[c]
            for a0, a1, a2 in self._slots:  # every slot's inputs, floats
                view[a0], view[a1], view[a2] = z0, z1, v
            np.matmul(S, inputs, out)  # numpy's own loop: S has no unit stride (module docstring)
        else:
            inputs, out = self._operands[c]
            self._inputs[c][...] = (z0, z1, v)
            n2, nxt = 2 * self.n, self._bufs[1 - c]
            np.einsum("wfk,wkr->wfr", S[:, :n2, :3], inputs[:, :3], out=self._delta)
            np.add(inputs[:, 3:], self._delta, out=out[:, :n2])
            for j in range(len(S)) if read is None else read:
                np.einsum("ok,kr->or", S[j, n2:], inputs[j], out=nxt[j, self._g])
        self._cur = 1 - c

    def moments(self, j: int) -> np.ndarray:
        """Slot j's moments [Y, V], (2n, n_runs), a view."""
        return self._bufs[self._cur][j, self._m]

    def gamma(self, j: int):
        """Slot j's solution at the latest sample: indexable by unknown, per-run values.

        A list of floats for a single run; for a batch, an (n_unknowns, n_runs) view, valid until
        the step after next.
        """
        if self.single:
            return self._views[self._cur][self._gammas[j]].tolist()
        return self._bufs[self._cur][j, self._g]

    def solve(self, j: int, G: np.ndarray, z) -> None:
        """Solve slot j again from its moments and the latest z, after they were corrected: gamma = G [m; z]."""
        f = np.concatenate([self.moments(j), np.broadcast_to(z, (1, self.n_runs))])
        if self.single:  # pad to two runs: the same sums as a batch (module docstring)
            f = np.concatenate([f, np.zeros_like(f)], axis=1)
        self._bufs[self._cur][j, self._g] = np.einsum("uf,fr->ur", G, f)[:, : self.n_runs]

    def add_to_y(self, j: int, delta: np.ndarray, share: np.ndarray) -> None:
        """Y += share delta^T in slot j: a sample's z corrected by delta (n_runs,), weighing share (n,)."""
        self._bufs[self._cur][j, self._y] += share[:, None] * delta
