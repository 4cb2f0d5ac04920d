"""The running moments of every window of every run, stacked in one preallocated array.

Slot j of :attr:`WindowBank.features` holds, per run, f = [Y_0 .. Y_(n-1), V_0 .. V_(n-1), z]:
the window's moments int s^k y ds and int s^k v ds (time counted from the window's start) and z
= y - v at the latest sample. A step of all windows is one fused product with their matrices K
(:mod:`.tables`), a solve one product with G; nothing is allocated for the state.

einsum, not matmul: BLAS picks kernels by batch size, and a run must not depend on it (the run
alone is the batch of one, bit for bit).
"""

from __future__ import annotations

import numpy as np


class WindowBank:
    """Moments of ``n_windows`` windows for ``n_runs`` runs, each with ``n`` moments of y and v."""

    def __init__(self, n_windows: int, n_runs: int, n: int) -> None:
        self.n = n
        self.features = np.zeros((n_windows, n_runs, 2 * n + 1))
        self._moments = self.features[:, :, : 2 * n]  # views, written in place
        self._z = self.features[:, :, 2 * n]
        self.x_int_offset = np.zeros((n_windows, n_runs))  # int x from t = 0 to each window's start, m*s

    def open(self, j: int, z: np.ndarray, x_int_offset: np.ndarray) -> None:
        """Start slot j afresh at a sample with continuous part z."""
        self.features[j] = 0.0
        self._z[j] = z
        self.x_int_offset[j] = x_int_offset

    def advance(self, zzv: np.ndarray, K: np.ndarray) -> None:
        """Close one interval in every slot: moments += [z0, z1, v] K; zzv (n_runs, 3), K (slots, 3, 2n).

        A slot with no window has K = 0 and stays 0 (its z is overwritten when it opens).
        """
        self._moments += np.einsum("rk,wkf->wrf", zzv, K)
        self._z[:] = zzv[:, 1]

    def solve(self, j: int, G: np.ndarray) -> np.ndarray:
        """gamma = G f for slot j, shape (n_runs, n_unknowns)."""
        return np.einsum("rf,uf->ru", self.features[j], G)

    def add_to_y(self, j: int, delta: np.ndarray, share: np.ndarray) -> None:
        """Y += delta share^T in slot j: a sample's z corrected by delta (n_runs,), weighing share (n,)."""
        self.features[j, :, : self.n] += delta[:, None] * share
