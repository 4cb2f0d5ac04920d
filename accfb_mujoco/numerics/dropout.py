"""Dropped samples: a non-finite y is never integrated; its z is predicted through the plant model.

From the latest estimate when there is one; before the first estimate, from the two previous
samples. The second sample of a run, with one sample before it, is held and then corrected in
the moments once the third arrives (if the third is dropped too, the hold stays uncorrected: a
limitation, of probability P^2 at drop rate P). Drops are counted per run in
:attr:`DropoutRepair.dropped`.
"""

from __future__ import annotations

import numpy as np

from .quadrature import shift, zoh_step
from .runs import kept
from .windows import WindowBank


class DropoutRepair:
    """Replaces dropped samples of ``n_runs`` runs of the plant (a, b); weights from ``quadrature``."""

    def __init__(self, a: float, b: float, quadrature, n: int, n_runs: int) -> None:
        self.a, self.b = a, b
        self._quad = quadrature
        self._n = n
        self.dropped = np.zeros(n_runs, dtype=int)  # non-finite samples replaced, per run
        self.bad = np.zeros(n_runs, dtype=bool)  # the latest sample was dropped
        self.bad_any = False
        self._none_bad = self.bad
        self._backfill: tuple | None = None  # a held second sample, to correct with the third
        self.holding = False  # a held second sample waits for the next
        # (z, v, h): the sample before the previous, the force held from it to the previous one,
        # and that interval's length
        self._history: tuple = (None, None, None)

    def continuous_part(self, t, y, v, t_prev, z_prev, last) -> np.ndarray:
        """z = y - v, with dropped (non-finite) samples predicted through the plant model.

        With an estimate (``last``), its state is propagated over the interval. Before the first
        estimate, the state at the previous sample is reconstructed from the two previous values
        of z (exact for the model, like the exact-zoh quadrature) and propagated; after a single
        previous sample, z is held.
        """
        z = y - v
        bad = ~np.isfinite(z)
        self.bad = bad
        self.bad_any = bool(bad.any())
        if self.bad_any:
            if z_prev is None:
                raise ValueError("the first sample of a run must be finite: nothing to hold or predict from")
            self.dropped += bad
            z = z.copy()
            z[bad] = self._predict(t, v, t_prev, z_prev, last)[bad]
            if last is None and self._history[0] is None:  # the second sample: held for now
                self._backfill = (t, bad.copy(), z.copy(), v.copy(), t - t_prev)
                self.holding = True
        return z

    def clear(self) -> None:
        """The latest sample was read in every run (the caller checked): nothing to replace."""
        self.bad, self.bad_any = self._none_bad, False

    def pending(self, t: float) -> bool:
        """A held second sample waits for this, the sample after it."""
        return self._backfill is not None and self._backfill[0] < t

    def mend(self, t, z, v, t_prev, z_prev, bank: WindowBank, starts) -> np.ndarray:
        """The second sample of a run was held; with the third, find it exactly and mend the moments.

        From z at the first and third samples and the two held forces, the model gives the state
        at the first sample, hence the true z at the second. Its share in each window's moments
        is linear (right end of the first interval, left end of the second), so the difference
        is added once. Returns z at the second sample, corrected where it could be.
        """
        _, bad, z1_held, v01, h1 = self._backfill
        self._backfill, self.holding = None, False
        fix = bad & ~self.bad  # the third sample itself must have been read
        z0 = self._history[0]
        if z0 is None or not fix.any():
            return z_prev
        a, b = self.a, self.b
        C = np.array([b, a])
        Phi1, Gamma1 = zoh_step(a, b, h1)
        h2 = t - t_prev
        Phi2, Gamma2 = zoh_step(a, b, h2)
        # z2 = C (Phi2 (Phi1 X0 + Gamma1 v01) + Gamma2 v12), with z0 = C X0
        X0 = state_from_two(C, Phi2 @ Phi1, np.atleast_1d(z0), z - (C @ Phi2 @ Gamma1) * v01 - (C @ Gamma2) * v)
        z1 = np.einsum("j,jr->r", C @ Phi1, X0) + (C @ Gamma1) * v01
        delta = np.where(fix, z1 - z1_held, 0.0)
        n = self._n
        _, beta1, _ = self._quad.weights(h1, n)
        alpha2, _, _ = self._quad.weights(h2, n)
        for j, t_start in enumerate(starts):
            if t_start is None:
                continue
            if t_start < t_prev:  # z1 closed its first interval and opened its second
                share = shift(t_prev - h1 - t_start, n) @ beta1 + shift(t_prev - t_start, n) @ alpha2
            else:  # a window that started at the held sample: z1 opened its first interval
                share = shift(0.0, n) @ alpha2
            bank.add_to_y(j, delta, share)
        return np.where(fix, z1, z_prev)  # so that later predictions start from it

    def record(self, z_prev, v, h: float) -> None:
        """Keep the previous sample, the force held since, and the interval, for the next prediction.

        z_prev and v are per-run values (:mod:`.runs`): floats for a single run, else arrays. Only
        a prediction without an estimate, or a held sample's mend, reads them: the caller records
        after the samples that gave no estimate and while a sample is held.
        """
        self._history = (z_prev, kept(v), h)

    def _predict(self, t, v, t_prev, z_prev, last) -> np.ndarray:
        a, b = self.a, self.b
        Phi, Gamma = zoh_step(a, b, t - t_prev)
        if last is not None:
            X = np.stack([last.x, last.xdot])  # the latest estimate, at t_prev
            offset = last.bias if last.bias is not None else 0.0
        else:
            z2, v2, h2 = self._history
            if z2 is None:
                return z_prev  # one sample so far: hold
            z2, v2 = np.atleast_1d(z2), np.atleast_1d(v2)
            C = np.array([b, a])
            Phi2, Gamma2 = zoh_step(a, b, h2)
            # the state at t_prev - h2 from z there and at t_prev, then at t_prev
            X2 = state_from_two(C, Phi2, z2, z_prev - (C @ Gamma2) * v2)
            X = np.einsum("ij,jr->ir", Phi2, X2) + Gamma2[:, None] * v2
            offset = 0.0
        X = np.einsum("ij,jr->ir", Phi, X) + Gamma[:, None] * v
        return b * X[0] + a * X[1] + offset


def state_from_two(C: np.ndarray, Phi: np.ndarray, z_a: np.ndarray, z_b_free: np.ndarray) -> np.ndarray:
    """[x, xdot] at sample a, shape (2, n_runs), from z_a = C X and z_b_free = C Phi X.

    ``z_b_free`` is z at a later sample less the held forces' share, and Phi propagates the state
    from a to b. einsum keeps each run's arithmetic independent of the batch size.
    """
    return np.einsum("ij,jr->ir", np.linalg.inv(np.array([C, C @ Phi])), np.stack([z_a, z_b_free]))
