r"""Algebraic identification of m, c, k (and an accelerometer bias) from the estimator's own samples.

Fliess & Sira-Ramirez, "An algebraic framework for linear identification", ESAIM COCV 9 (2003);
for a mass-spring-damper, Becedas, Mamani, Feliu & Sira-Ramirez (WCECS 2007).

**The equation.** Integrate m xddot + c xdot + k x = u once over a window that starts at t0, with
time s counted from t0, and write xdot, x, int x through the measured y = xddot (I1 = int y,
I2 = int int y, I3 = int int int y, U1 = int u, all from the window's start):

.. math::
    m I_1 + c I_2 + k I_3 + \alpha s + \beta s^2/2 = U_1,
    \qquad \alpha = c \dot x(t_0) + k x(t_0), \quad \beta = k \dot x(t_0).                 (ID-1)

One linear equation per sample in theta = [m, c, k, alpha, beta]; y appears only inside
integrals and the known force fixes the scale. With a constant accelerometer bias b_a
(y = xddot + b_a) the same equation holds with alpha' = alpha - m b_a, beta' = beta - c b_a and
one more regressor s^3/6 with coefficient gamma' = -k b_a.                                  (ID-2)

**Exact regressors under a zero-order hold.** The force u_(k-1) is held over [t_(k-1), t_k] and
the sample y_k read at t_k was taken under it (the pairing of docs/equations.md, section 6).
y jumps by Delta u / m at every switch, and m is unknown, so y itself cannot be interpolated
across an interval. z = y - u/m can: it equals -(c xdot + k x)/m, continuous. Its sampled values
are z_(k-1) = y_(k-1) - u_(k-2)/m and z_k = y_k - u_(k-1)/m, and on the interval y = z + u_(k-1)/m.
With the local kernels K_n(sigma) = (h - sigma)^n / n! (n = 0, 1, 2) and the linear interpolant
of z (weights w_n0, w_n1 on z_(k-1), z_k), every increment of I_(n+1) splits into a part from the
samples and a part from the forces divided by m:

.. math::
    \int_0^h K_n y = w_{n0} y_{k-1} + w_{n1} y_k
        + \frac{1}{m}\Big(u_{k-1}\int_0^h K_n - w_{n0} u_{k-2} - w_{n1} u_{k-1}\Big).   (ID-3)

So I_n = S_n + J_n / m, where S_n (samples) and J_n (forces) follow the same exact recursion
I(s + h) = E(h) I(s) + increment. Substituted into (ID-1):

.. math::
    m S_1 + c S_2 + k S_3 + \alpha s + \beta s^2/2
        = (U_1 - J_1) - \rho_c J_2 - \rho_k J_3, \qquad \rho_c = c/m, \ \rho_k = k/m.    (ID-4)

The J terms are O(h) corrections. With rho fixed, (ID-4) is linear in theta, and its normal
equations are linear in [1, -rho_c, -rho_k]: the code accumulates Sum phi phi^T, Sum phi R^T and
Sum R R^T with R = [U_1 - J_1, J_2, J_3], O(1) per sample, and solves with rho from the previous
solution (3 fixed-point steps; each gains a factor of order h max|Delta u| / |signal|, about 1e-3
at 1 kHz). Noise-free, the only error left is the trapezoid's on the smooth z, O(h^2).
A higher-order rule through samples on both sides of t_(k-1) does worse: z is continuous but its
slope jumps by -(c/m) Delta u/m at every sample, so a quadratic through three samples straddles a
kink (measured: errors up to 4e-4 instead of 4e-6 on the plants of the tests).

**Windows.** Each window restarts every ``IdentifierConfig.window`` seconds of its own time. The
nuisance unknowns (alpha, beta[, gamma']) belong to one window; m, c, k are shared. A window that
ends is reduced to the information on m, c, k alone (the Schur complement that eliminates its
nuisance unknowns) and added to a running total, discounted by ``memory`` at each later window
end (1: keep all; < 1: forget, to track a slowly changing plant). The estimate at any sample
combines that total with the current window (from ``min_age`` on), so it never restarts from
nothing. Per window, O(1) amortised.

**Trust.** Two figures come with every estimate:

* ``condition``: the condition number of the reduced information matrix on (m, c, k), after
  scaling it to unit diagonal. Infinite when the data say nothing about one direction (a plant
  at rest under a constant force).
* ``rel_std``: the largest standard error, from the residual (Sum of squared equation errors over
  their degrees of freedom, times the inverse information), relative to the parameter: m and k
  relative to themselves, c relative to the critical damping 2 sqrt(m k) (so that a lightly
  damped plant is not refused for its small c). Noise, or too little excitation for the noise
  present, makes it large. The residuals of integrated equations are correlated, so this is an
  indicator, not a calibrated confidence.

``excited`` is True where every estimate is finite, m > 0 and k > 0, ``condition`` is below
``max_condition`` and ``rel_std`` below ``max_rel_std``.

Everything is vectorised over independent runs: y, u and every output have shape (n_runs,).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .estimator import per_run

_N_THETA = 3  # m, c, k


@dataclass(frozen=True)
class IdentifierConfig:
    """Tunables of :class:`Identifier`.

    Parameters
    ----------
    window : float
        Length in s of each identification window (it restarts at this age). At 25 dB on the
        10 s periodic run, the state error with the identified model was 5.6, 2.3, 1.8, 1.9 and 6.2
        times that with the true model for windows of 1, 2, 3, 4 and 10 s: short windows spend
        their information on their own alpha, beta; long ones let the integrated noise grow.
    memory : float
        Weight in (0, 1] kept by the information of an ended window at each later window end.
    min_age : float
        A window younger than this (s) adds nothing to the estimate. The default, 0.04 s, lets a
        noise-free identification be trusted before the state estimator's first estimate at
        eps = 0.05 s (with 0.1 s, the integral-bias set fed a 10-20 % wrong prior for 0.05-0.1 s
        threw the closed loop to 3e5 m).
    bias : bool
        Identify a constant accelerometer bias as well (ID-2).
    max_condition : float
        ``excited`` needs the scaled reduced information's condition number below this.
    max_rel_std : float
        ``excited`` needs the relative standard error below this.
    iterations : int
        Fixed-point steps on rho = (c/m, k/m) in (ID-4) per solve.
    """

    window: float = 3.0
    memory: float = 1.0
    min_age: float = 0.04
    bias: bool = False
    max_condition: float = 1e8
    max_rel_std: float = 2e-3
    iterations: int = 3

    def __post_init__(self) -> None:
        if not (np.isfinite(self.window) and self.window > 0):
            raise ValueError(f"the identification window must be a finite time > 0 s, got {self.window}")
        if not (np.isfinite(self.memory) and 0 < self.memory <= 1):
            raise ValueError(f"memory must be in (0, 1], got {self.memory}")
        if not (np.isfinite(self.min_age) and 0 < self.min_age < self.window):
            raise ValueError(f"min_age must be a time in (0, window = {self.window} s), got {self.min_age}")
        if not (self.max_condition > 1 and self.max_rel_std > 0):
            raise ValueError("max_condition must exceed 1 and max_rel_std must be > 0")
        if not (isinstance(self.iterations, int) and self.iterations >= 1):
            raise ValueError(f"iterations must be a whole number >= 1, got {self.iterations}")

    @property
    def n_nuisance(self) -> int:
        return 3 if self.bias else 2


@dataclass(frozen=True)
class Identification:
    """The identifier's output at one sample; arrays of shape (n_runs,).

    Attributes
    ----------
    mass, damping, stiffness : m in kg, c in N*s/m, k in N/m (NaN before any estimate).
    x0, xdot0 : the current window's state at ``window_start``, in m and m/s (NaN while the
        window is younger than ``min_age``).
    bias : accelerometer bias in m/s^2 for the bias variant, else None.
    window_start : time in s at which the current window began.
    condition : condition number of the scaled reduced information on (m, c, k).
    rel_std : largest relative standard error (see the module docstring).
    excited : bool, the estimate is trusted.
    """

    mass: np.ndarray
    damping: np.ndarray
    stiffness: np.ndarray
    x0: np.ndarray
    xdot0: np.ndarray
    bias: np.ndarray | None
    window_start: float
    condition: np.ndarray
    rel_std: np.ndarray
    excited: np.ndarray


def _kernel_weights(h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(w0, w1, total) of int_0^h (h - sigma)^n / n! f(sigma) for n = 0, 1, 2, f linear from f(0), f(h)."""
    w0 = np.array([h / 2, h * h / 3, h**3 / 8])
    w1 = np.array([h / 2, h * h / 6, h**3 / 24])
    return w0, w1, w0 + w1


def _propagator(h: float) -> np.ndarray:
    """E(h): [I1, I2, I3](s + h) = E(h) [I1, I2, I3](s) + the interval's own share."""
    return np.array([[1.0, 0.0, 0.0], [h, 1.0, 0.0], [h * h / 2, h, 1.0]])


class _Window:
    def __init__(self, t_start: float, n_runs: int, p: int) -> None:
        self.t_start = t_start
        self.s = 0.0
        self.S = np.zeros((n_runs, 3))  # sample parts of I1, I2, I3
        self.J = np.zeros((n_runs, 3))  # force parts (divided by m in the true I)
        self.U1 = np.zeros(n_runs)  # int u, exact under the hold
        self.N = np.zeros((n_runs, p, p))  # Sum phi phi^T
        self.G = np.zeros((n_runs, p, 3))  # Sum phi R^T
        self.Q = np.zeros((n_runs, 3, 3))  # Sum R R^T
        self.count = 0


class _SpdInverse:
    """The inverse of symmetric matrices M (n_runs, p, p), computed after scaling M to unit diagonal.

    ``condition`` is the condition number of the scaled matrix; directions whose eigenvalue is not
    positive give NaN rather than an exception.
    """

    def __init__(self, M: np.ndarray) -> None:
        d = np.sqrt(np.clip(np.einsum("rii->ri", M), 0.0, None))
        self.d = d = np.where(d > 0, d, 1.0)
        lam, V = np.linalg.eigh(M / (d[:, :, None] * d[:, None, :]))
        with np.errstate(divide="ignore", invalid="ignore"):
            self.condition = np.where(lam[:, 0] > 0, lam[:, -1] / lam[:, 0], np.inf)
            inv_lam = np.where(lam > lam[:, -1:] * 1e-15, 1.0 / lam, np.nan)
        scaled = np.einsum("rij,rj,rkj->rik", V, inv_lam, V)
        self.inverse = scaled / (d[:, :, None] * d[:, None, :])

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        return np.einsum("rij,rj->ri", self.inverse, rhs)


class Identifier:
    """Identifies m, c, k (and b_a) from acceleration samples and the known force; see the module docstring.

    Parameters
    ----------
    config : IdentifierConfig, optional
    n_runs : int
        Number of independent runs identified at once.

    Notes
    -----
    Call :meth:`update` once per sample, in time order, with the force u in N held over the
    interval that ends at t (the force under which y was read). The first sample's force is the
    one acting before the first sample (zero in the closed loop).
    """

    def __init__(self, config: IdentifierConfig | None = None, n_runs: int = 1) -> None:
        if not (isinstance(n_runs, (int, np.integer)) and n_runs >= 1):
            raise ValueError(f"n_runs must be a whole number >= 1, got {n_runs}")
        self.config = config or IdentifierConfig()
        self.n_runs = int(n_runs)
        self._p = _N_THETA + self.config.n_nuisance
        self._window: _Window | None = None
        # information on (m, c, k) of the ended windows: reduced N, G, Q, and their sample count
        self._N = np.zeros((n_runs, 3, 3))
        self._G = np.zeros((n_runs, 3, 3))
        self._Q = np.zeros((n_runs, 3, 3))
        self._count = 0.0
        self._windows_done = 0.0  # discounted number of ended windows (their nuisance unknowns)
        self._t_prev: float | None = None
        self._y_prev: np.ndarray | None = None
        self._u_prev: np.ndarray | None = None  # the force under which y_prev was read
        self._rho = np.zeros((n_runs, 2))  # c/m, k/m for the O(h) force terms
        self.last: Identification | None = None

    def update(self, t: float, y, u, solve: bool = True) -> Identification | None:
        """Take the sample y (m/s^2) read at t (s) under the force u (N) held over the interval ending at t.

        Returns the estimate with every sample in the data so far; with ``solve=False`` only
        accumulates (O(1), cheaper) and returns None.
        """
        t = float(t)
        y, u = per_run(y, self.n_runs), per_run(u, self.n_runs)
        if not (np.all(np.isfinite(y)) and np.all(np.isfinite(u))):
            raise ValueError("the identifier needs finite samples and forces (dropped samples are not supported)")
        if self._t_prev is not None and not t > self._t_prev:
            raise ValueError(f"samples must come in increasing time: got t = {t} s after {self._t_prev} s")
        cfg = self.config
        if self._window is None:
            self._window = _Window(t, self.n_runs, self._p)
        else:
            self._advance(t - self._t_prev, y, u)
        self._t_prev, self._y_prev, self._u_prev = t, y, u
        result = None
        if solve:
            result = self.last = self._solve()
        if self._window.s >= cfg.window - 1e-9 * cfg.window:
            self._close_window()
            self._window = _Window(t, self.n_runs, self._p)
        return result

    def _advance(self, h: float, y: np.ndarray, u: np.ndarray) -> None:
        w = self._window
        w0, w1, total = _kernel_weights(h)
        E = _propagator(h)
        # (ID-3): samples y_(k-1), y_k; forces u_(k-2) (self._u_prev) and u_(k-1) (u). einsum, not
        # matmul: BLAS picks kernels by batch size, and a run alone must be the batch of one, bit for bit
        w.S = np.einsum("rj,ij->ri", w.S, E) + self._y_prev[:, None] * w0 + y[:, None] * w1
        w.J = np.einsum("rj,ij->ri", w.J, E) + u[:, None] * (total - w1) - self._u_prev[:, None] * w0
        w.U1 = w.U1 + u * h
        w.s += h
        s = w.s
        cols = [w.S[:, 0], w.S[:, 1], w.S[:, 2], np.full(self.n_runs, s), np.full(self.n_runs, s * s / 2)]
        if self.config.bias:
            cols.append(np.full(self.n_runs, s**3 / 6))
        phi = np.stack(cols, axis=1)
        R = np.stack([w.U1 - w.J[:, 0], w.J[:, 1], w.J[:, 2]], axis=1)
        w.N += phi[:, :, None] * phi[:, None, :]
        w.G += phi[:, :, None] * R[:, None, :]
        w.Q += R[:, :, None] * R[:, None, :]
        w.count += 1

    def _reduce(self, w: _Window) -> tuple[np.ndarray, ...]:
        """The window's information on (m, c, k) alone, its nuisance unknowns eliminated (Schur complement)."""
        A, B, C = w.N[:, :3, :3], w.N[:, :3, 3:], w.N[:, 3:, 3:]
        G1, G2 = w.G[:, :3], w.G[:, 3:]
        Cinv_Bt = np.linalg.solve(C, np.swapaxes(B, 1, 2))
        Cinv_G2 = np.linalg.solve(C, G2)
        N = A - B @ Cinv_Bt
        G = G1 - B @ Cinv_G2
        Q = w.Q - np.swapaxes(G2, 1, 2) @ Cinv_G2
        return N, G, Q

    def _close_window(self) -> None:
        w = self._window
        if w.s < self.config.min_age:
            return
        N, G, Q = self._reduce(w)
        lam = self.config.memory
        self._N = lam * self._N + N
        self._G = lam * self._G + G
        self._Q = lam * self._Q + Q
        self._count = lam * self._count + w.count
        self._windows_done = lam * self._windows_done + 1

    def _solve(self) -> Identification:
        cfg, w, n = self.config, self._window, self.n_runs
        N, G, Q = self._N.copy(), self._G.copy(), self._Q.copy()
        count, nuisance_sets = self._count, self._windows_done
        current = w.s >= cfg.min_age
        if current:
            Nw, Gw, Qw = self._reduce(w)
            N, G, Q = N + Nw, G + Gw, Q + Qw
            count += w.count
            nuisance_sets += 1
        nan = np.full(n, np.nan)
        if nuisance_sets == 0:
            return Identification(nan, nan, nan, nan, nan, nan.copy() if cfg.bias else None, w.t_start,
                                  np.full(n, np.inf), np.full(n, np.inf), np.zeros(n, dtype=bool))  # fmt: skip
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = _SpdInverse(N)
            cond = inv.condition
            for _ in range(cfg.iterations):
                weights = np.concatenate([np.ones((n, 1)), -self._rho], axis=1)  # [1, -rho_c, -rho_k]
                g = np.einsum("rij,rj->ri", G, weights)
                theta = inv.solve(g)
                rho = theta[:, 1:] / theta[:, :1]
                ok = np.all(np.isfinite(rho), axis=1)
                self._rho = np.where(ok[:, None], rho, self._rho)
            m, c, k = theta[:, 0], theta[:, 1], theta[:, 2]
            # RSS = w^T Q w - theta^T g at the least-squares solution, over the degrees of freedom
            rss = np.clip(np.einsum("ri,rij,rj->r", weights, Q, weights) - np.einsum("ri,ri->r", theta, g), 0, None)
            dof = max(count - 3 - cfg.n_nuisance * nuisance_sets, 1.0)
            var = np.einsum("rii->ri", inv.inverse) * (rss / dof)[:, None]
            std = np.sqrt(np.clip(var, 0, None))
            scale = np.stack([np.abs(m), 2 * np.sqrt(np.abs(m * k)), np.abs(k)], axis=1)
            rel_std = np.max(std / scale, axis=1)
            rel_std = np.where(np.isfinite(rel_std), rel_std, np.inf)
            x0, xdot0 = nan, nan
            bias = nan.copy() if cfg.bias else None
            if current:
                Bt = np.swapaxes(w.N[:, :3, 3:], 1, 2)
                gw = np.einsum("rij,rj->ri", w.G[:, 3:], weights)
                eta = np.linalg.solve(w.N[:, 3:, 3:], (gw - np.einsum("rij,rj->ri", Bt, theta))[:, :, None])[:, :, 0]
                if cfg.bias:
                    bias = -eta[:, 2] / k
                    xdot0 = (eta[:, 1] + c * bias) / k
                    x0 = (eta[:, 0] + m * bias - c * xdot0) / k
                else:
                    xdot0 = eta[:, 1] / k
                    x0 = (eta[:, 0] - c * xdot0) / k
        finite = np.isfinite(m) & np.isfinite(c) & np.isfinite(k)
        excited = finite & (m > 0) & (k > 0) & (cond < cfg.max_condition) & (rel_std < cfg.max_rel_std)
        return Identification(m, c, k, x0, xdot0, bias, w.t_start, cond, rel_std, excited)
