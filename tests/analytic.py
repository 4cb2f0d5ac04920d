"""Closed-form truth for the tests: the spring-damper's free response and exact ZOH samples.

Nothing here comes from the package: the exponential is SciPy's, the free response the eigenbasis form.
"""

import numpy as np
import scipy.linalg


def free_response(a: float, b: float, x0: float, xdot0: float, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form x(t), xdot(t) of xddot = a xdot + b x from (x0, xdot0), via the eigenbasis."""
    A = np.array([[0.0, 1.0], [b, a]])
    lam, V = np.linalg.eig(A)
    c = np.linalg.solve(V, np.array([x0, xdot0], dtype=complex))
    states = np.real(V @ (c[:, None] * np.exp(np.outer(lam, t))))
    return states[0], states[1]


def zoh_discretisation(a: float, b: float, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact (Phi, Gamma) of [x, xdot]' = A [x, xdot] + [0, 1] v under a zero-order hold of length h."""
    A = np.array([[0.0, 1.0], [b, a]])
    lam, V = np.linalg.eig(A)
    Vi = np.linalg.inv(V)
    Phi = np.real(V @ np.diag(np.exp(lam * h)) @ Vi)
    # Gamma = A^-1 (Phi - I) B, valid since b != 0 makes A invertible
    Gamma = np.linalg.solve(A, (Phi - np.eye(2)) @ np.array([0.0, 1.0]))
    return Phi, Gamma


def expm(A: np.ndarray) -> np.ndarray:
    """The matrix exponential of SciPy (Pade approximation): independent of the package's own (Taylor)."""
    return scipy.linalg.expm(A)


def zoh(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact (Phi, Gamma) of x' = A x + B u, one input u held over h: the blocks of the exponential of
    [[A, B], [0, 0]] h (Van Loan), Phi = e^(A h) and Gamma = int_0^h e^(A s) ds B."""
    n = len(A)
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n] = A, np.ravel(B)
    E = expm(M * h)
    return E[:n, :n], E[:n, n]


def zoh_samples(a: float, b: float, h: float, v: np.ndarray, x0: float, xdot0: float) -> np.ndarray:
    """Exact samples [int x, x, xdot] at t_k = k h of the plant driven by v held over each interval.

    v[k] acts on [t_k, t_{k+1}); returns an array of shape (len(v) + 1, 3).
    """
    # augmented state [int x, x, xdot, v]: the input rides along as a constant
    A = np.array([[0, 1, 0, 0], [0, 0, 1, 0], [0, b, a, 1], [0, 0, 0, 0]], dtype=float)
    Phi = expm(A * h)
    out = np.empty((len(v) + 1, 3))
    s = np.array([0.0, x0, xdot0, 0.0])
    out[0] = s[:3]
    for k, vk in enumerate(v):
        s[3] = vk
        s = Phi @ s
        out[k + 1] = s[:3]
    return out


def zoh_samples_at(a: float, b: float, t: np.ndarray, v: np.ndarray, x0: float, xdot0: float) -> np.ndarray:
    """Exact samples [int x, x, xdot] at arbitrary increasing times t_k (t_0 = 0 of the run).

    v[k] acts on [t_k, t_{k+1}), so len(v) == len(t) - 1; returns an array of shape (len(t), 3).
    """
    A = np.array([[0, 1, 0, 0], [0, 0, 1, 0], [0, b, a, 1], [0, 0, 0, 0]], dtype=float)
    out = np.empty((len(t), 3))
    s = np.array([0.0, x0, xdot0, 0.0])
    out[0] = s[:3]
    for k, vk in enumerate(v):
        s[3] = vk
        s = expm(A * (t[k + 1] - t[k])) @ s
        out[k + 1] = s[:3]
    return out


def jittered_times(n: int, h: float, jitter: float, seed: int) -> np.ndarray:
    """n sample times from 0 with intervals h (1 + U(-jitter, jitter)), s."""
    rng = np.random.default_rng(seed)
    return np.concatenate([[0.0], np.cumsum(h * (1.0 + rng.uniform(-jitter, jitter, n - 1)))])
