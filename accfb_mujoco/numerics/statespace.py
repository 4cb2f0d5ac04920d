r"""Linear mechanisms measured by accelerometers, in state-space form.

A chain of carts on a rail, springs and dampers to the wall and between carts, one force:

.. math::
    M \ddot q + D \dot q + K q = b\,u, \qquad x = [q; \dot q], \qquad \dot x = A x + B u,

    A = \begin{bmatrix} 0 & I \\ -M^{-1}K & -M^{-1}D \end{bmatrix}, \quad
    B = \begin{bmatrix} 0 \\ M^{-1} b \end{bmatrix}, \quad
    y = C x + D_y u \quad (y = S \ddot q,\ \text{one row of } S \text{ per accelerometer}).

The accelerometers feed the force straight through (D_y = S M^-1 b), so each sample must be
paired with the force that acted when it was read. Sampled with a zero-order hold of period h,
x_{i+1} = Phi x_i + Gamma u_i with Phi = e^(A h) and Gamma = int_0^h e^(A s) ds B, computed here
by the exponential of one augmented matrix (numpy only, scaling and squaring of a Taylor series).

Observability: x is recoverable from y and u exactly when [C; CA; ...; CA^(n-1)] has rank n.
Without a spring to the wall (K singular) the positions are not.

Run:  python -c "from accfb_mujoco.numerics.statespace import *; print(from_mechanical(1, 2, 4, [1], 1).A)"
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# A smallest singular value of the (scaled) observability matrix below this fraction of its largest
# makes the estimate that much more sensitive to noise: such a plant is called nearly unobservable.
NEARLY_UNOBSERVABLE = 1e-6


class UnobservableError(ValueError):
    """The state cannot be recovered from the accelerometers and the force."""


@dataclass(frozen=True)
class LinearSystem:
    """x' = A x + B u, y = C x + D_y u, with n states, one input and p outputs.

    Attributes
    ----------
    A : (n, n) array, B : (n,) array, C : (p, n) array, Dy : (p,) array.
    state_names : names of the n states (positions first, then velocities).
    output_names : names of the p outputs.

    Examples
    --------
    The slider m = 1 kg, c = 2 N*s/m, k = 4 N/m read by an accelerometer on the cart, and its
    zero-order hold at 1 kHz:

    >>> from accfb_mujoco import from_mechanical
    >>> sys = from_mechanical([[1.0]], [[2.0]], [[4.0]], [1.0], [[1.0]])
    >>> sys.n, sys.c, sys.p, sys.state_names
    (2, 1, 1, ('q1 position', 'q1 velocity'))
    >>> sys.A
    array([[ 0.,  1.],
           [-4., -2.]])
    >>> sys.C, sys.Dy  # y = -k/m x - c/m xdot + u/m
    (array([[-4., -2.]]), array([1.]))
    >>> Phi, Gamma = sys.zoh(1e-3)
    >>> Phi.shape, Gamma.shape
    ((2, 2), (2,))
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    Dy: np.ndarray
    state_names: tuple[str, ...]
    output_names: tuple[str, ...]
    positions: int | None = None  # how many leading states are positions (default n/2)

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def c(self) -> int:
        """The number of positions: the first c states."""
        return self.n // 2 if self.positions is None else self.positions

    @property
    def p(self) -> int:
        return self.C.shape[0]

    def zoh(self, h: float) -> tuple[np.ndarray, np.ndarray]:
        """(Phi, Gamma) of the zero-order hold of period h in s: x_{i+1} = Phi x_i + Gamma u_i."""
        return zoh(self.A, self.B, h)


def from_mechanical(M, D, K, b, S, joint_names=None, output_names=None) -> LinearSystem:
    """The state-space form of M q'' + D q' + K q = b u measured by y = S q''.

    Parameters
    ----------
    M, D, K : (c, c) arrays
        Mass matrix in kg, damping in N*s/m and stiffness in N/m, for c carts.
    b : (c,) array
        Joint force per unit of u.
    S : (p, c) array
        Each accelerometer's reading per joint acceleration (its projection on the rail).
    joint_names, output_names : names of the joints and of the accelerometers.

    Returns
    -------
    LinearSystem
        n = 2c states [q; qdot], one input u, p outputs.

    Examples
    --------
    Two carts (1 kg and 0.5 kg; springs of 4 N/m to the wall and 2 N/m between them), the force on
    the first, one accelerometer on the second:

    >>> from accfb_mujoco import from_mechanical
    >>> sys = from_mechanical([[1.0, 0.0], [0.0, 0.5]], [[0.0, 0.0], [0.0, 0.0]], [[6.0, -2.0], [-2.0, 2.0]],
    ...                       [1.0, 0.0], [[0.0, 1.0]], joint_names=["slide1", "slide2"], output_names=["accel2"])
    >>> sys.A.shape, sys.B.shape, sys.C.shape, sys.Dy.shape
    ((4, 4), (4,), (1, 4), (1,))
    >>> sys.C  # the second cart's acceleration: (2 q1 - 2 q2) / 0.5
    array([[ 4., -4.,  0.,  0.]])
    >>> sys.output_names, sys.state_names[:2]
    (('accel2',), ('slide1 position', 'slide2 position'))
    """
    M, D, K = (np.atleast_2d(np.asarray(X, dtype=float)) for X in (M, D, K))
    b = np.asarray(b, dtype=float).reshape(-1)
    S = np.atleast_2d(np.asarray(S, dtype=float))
    c = M.shape[0]
    for name, X in (("D", D), ("K", K)):
        if X.shape != (c, c):
            raise ValueError(f"{name} must be {c} x {c} like M, got {X.shape}")
    if b.shape != (c,) or S.shape[1] != c:
        raise ValueError(f"b must have {c} entries and S {c} columns, got {b.shape} and {S.shape}")
    Minv = np.linalg.inv(M)
    A = np.block([[np.zeros((c, c)), np.eye(c)], [-Minv @ K, -Minv @ D]])
    B = np.concatenate([np.zeros(c), Minv @ b])
    C = S @ A[c:]  # y = S qddot = S (-M^-1 K q - M^-1 D qdot + M^-1 b u)
    Dy = S @ B[c:]
    joints = tuple(joint_names) if joint_names is not None else tuple(f"q{j + 1}" for j in range(c))
    outputs = tuple(output_names) if output_names is not None else tuple(f"y{j + 1}" for j in range(S.shape[0]))
    states = tuple(f"{j} position" for j in joints) + tuple(f"{j} velocity" for j in joints)
    return LinearSystem(A, B, C, Dy, states, outputs)


def with_bias(sys: LinearSystem) -> LinearSystem:
    """The system with a constant bias beta per accelerometer appended to the state: y = C x + beta + D_y u.

    The bias is observable with the rest exactly when A has no eigenvalue at 0 (a spring to the wall).
    """
    n, p = sys.n, sys.p
    A = np.zeros((n + p, n + p))
    A[:n, :n] = sys.A
    C = np.hstack([sys.C, np.eye(p)])
    names = sys.state_names + tuple(f"{o} bias" for o in sys.output_names)
    return LinearSystem(A, np.concatenate([sys.B, np.zeros(p)]), C, sys.Dy, names, sys.output_names, sys.c)


def expm(X: np.ndarray) -> np.ndarray:
    """The matrix exponential e^X, by scaling and squaring of its Taylor series (accurate to rounding)."""
    X = np.asarray(X, dtype=float)
    norm = np.abs(X).sum(axis=0).max()  # np.linalg.norm(X, 1), its own reductions without its checks
    s = max(0, int(np.ceil(np.log2(norm / 0.25)))) if norm > 0 else 0
    Y = X / 2.0**s
    term = np.eye(X.shape[0])
    E = term.copy()
    for k in range(1, 30):  # ||Y|| <= 1/4: 1/4^k / k! is below 1e-17 long before k = 30
        term = term @ Y / k
        E = E + term
        if np.abs(term).max() < 1e-18 * np.abs(E).max():
            break
    for _ in range(s):
        E = E @ E
    return E


# zoh's results per (A, B, h) in a process: the estimators of one log or batch (a run and its reference, an
# oracle's) step over the same irregular intervals, each computed once
_zohs: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
ZOH_CACHE = 4096  # entries (a few hundred bytes each for a chain); cleared when full


def zoh(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Phi = e^(A h) and Gamma = int_0^h e^(A s) ds B, from exp([[A, B], [0, 0]] h); new arrays each call."""
    A = np.atleast_2d(np.asarray(A, dtype=float))
    B = np.asarray(B, dtype=float).reshape(-1)
    key = (A.shape, A.tobytes(), B.tobytes(), float(h))
    got = _zohs.get(key)
    if got is None:
        n = A.shape[0]
        X = np.zeros((n + 1, n + 1))
        X[:n, :n], X[:n, n] = A, B
        E = expm(X * h)
        if len(_zohs) >= ZOH_CACHE:
            _zohs.clear()
        got = _zohs[key] = (E[:n, :n].copy(), E[:n, n].copy())
    return got[0].copy(), got[1].copy()


def observability_matrix(A: np.ndarray, C: np.ndarray) -> np.ndarray:
    """[C; C A; ...; C A^(n-1)], shape (n p, n)."""
    rows, R = [], np.atleast_2d(C)
    for _ in range(A.shape[0]):
        rows.append(R)
        R = R @ A
    return np.vstack(rows)


def controllability_matrix(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """[B, A B, ..., A^(n-1) B], shape (n, n)."""
    cols, c = [], np.asarray(B, dtype=float).reshape(-1)
    for _ in range(A.shape[0]):
        cols.append(c)
        c = A @ c
    return np.column_stack(cols)


def _describe(v: np.ndarray, names) -> str:
    v = v / v[np.argmax(np.abs(v))]
    parts = [f"{c:+.3g} {name}" for c, name in zip(v, names, strict=True) if abs(c) > 1e-9]
    return " ".join(parts).lstrip("+")


def _echelon(V: np.ndarray) -> np.ndarray:
    """The rows of V (an orthonormal basis of a subspace) brought to reduced row echelon form."""
    V = V.copy()
    row = 0
    for col in range(V.shape[1]):
        if row == V.shape[0]:
            break
        pivot = row + int(np.argmax(np.abs(V[row:, col])))
        if abs(V[pivot, col]) < 1e-9:
            continue
        V[[row, pivot]] = V[[pivot, row]]
        V[row] /= V[row, col]
        for r in range(V.shape[0]):
            if r != row:
                V[r] -= V[r, col] * V[row]
        row += 1
    return V


@dataclass(frozen=True)
class Observability:
    """rank and smallest relative singular value of the observability matrix; ``warning`` or None."""

    rank: int
    relative_sigma_min: float
    weakest_direction: str
    warning: str | None


def check_observability(sys: LinearSystem, nearly: float = NEARLY_UNOBSERVABLE) -> Observability:
    """Refuse an unobservable system with one line naming the unobservable direction.

    The observability matrix is computed on the time-scaled system (A / r, r the largest |eigenvalue|
    of A), so that its singular values compare like with like. Raises :class:`UnobservableError`
    when the rank is below n; returns a warning sentence when the smallest relative singular value
    is below ``nearly`` (the state is then recoverable, but noise is amplified by about 1/that).
    """
    r = float(np.max(np.abs(np.linalg.eigvals(sys.A)))) or 1.0
    obs = observability_matrix(sys.A / r, sys.C)
    _, sv, Vt = np.linalg.svd(obs)
    rel = sv / sv[0] if sv[0] > 0 else np.zeros_like(sv)
    rank = int(np.sum(rel > 1e-10))
    direction = _describe(Vt[-1], sys.state_names)
    if rank < sys.n:
        basis = _echelon(Vt[rank:])  # the unobservable subspace, in a readable basis
        named = " and ".join(f"[{_describe(v, sys.state_names)}]" for v in basis)
        raise UnobservableError(
            f"the state is unobservable from the accelerometers ({', '.join(sys.output_names)}): "
            f"observability rank {rank} < n = {sys.n}; no measurement sees {named}"
        )
    warning = None
    if rel[-1] < nearly:
        warning = (
            f"the plant is nearly unobservable from the accelerometers: the weakest direction [{direction}] "
            f"is seen {1 / rel[-1]:.1e} times more faintly than the strongest; its estimate will be that noisy"
        )
    return Observability(rank, float(rel[-1]), direction, warning)
