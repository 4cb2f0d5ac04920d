r"""The algebraic state estimator: running moments of the measured acceleration, then P^-1 q.

Delpoux et al. (CDC 2013), eqs. (1)-(11). The estimator is fed one accelerometer sample at a
time, paired with the normalised force v = u/m that was acting when the sample was taken
(SPEC.md section 6):

* a digital controller holds u constant over each sample interval (zero-order hold);
* the accelerometer feeds the force straight through, y = b x + a xdot + v, so y jumps by
  Delta v each time the command changes;
* the sample y_k read at t_k was taken with the old command v_{k-1}, and the interval
  [t_{k-1}, t_k] ran with that same command.

So z = y - v = b x + a xdot is continuous, and on every interval y = z + v with v constant.
The moments are advanced interval by interval, O(1) work per sample, never re-integrating the
history:

.. math::
    \int_{t_{k-1}}^{t_k} \tau^n y\,d\tau \approx
        \tfrac{h}{2}\left(t_{k-1}^n z_{k-1} + t_k^n z_k\right)
        + v_{k-1}\,\frac{t_k^{n+1} - t_{k-1}^{n+1}}{n + 1}

(trapezoidal on the continuous part, exact on the held force), which is O(h^2) overall.
Ignoring the jump instead costs a whole order, O(h).

Everything is vectorised over independent runs: y, v and every estimate have shape (n_runs,).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .equations import PAPER, EquationSet, Moments


@dataclass(frozen=True)
class Estimate:
    """The estimator's output at one sample time; each array has shape (n_runs,).

    Attributes
    ----------
    x_int : integral of x since t = 0 of the run, in m*s (continued across window restarts).
    x : position in m.
    xdot : velocity in m/s.
    x0, xdot0 : the run's initial state x(0) in m and xdot(0) in m/s, as estimated by the first
        window (frozen once that window ends).
    window_x0, window_xdot0 : the current window's own initial state, at ``window_start``.
    window_start : time in s at which the current window began.
    """

    x_int: np.ndarray
    x: np.ndarray
    xdot: np.ndarray
    x0: np.ndarray
    xdot0: np.ndarray
    window_x0: np.ndarray
    window_xdot0: np.ndarray
    window_start: float


@dataclass(frozen=True)
class EstimatorConfig:
    """Tunables of the algebraic estimator.

    Parameters
    ----------
    eps : float
        epsilon in s: window time after which P(t) is inverted (P(0) is singular). > 0.
    t_max : float
        Window length in s: at window time t_max the window restarts (the paper's time reset).
        Must exceed ``eps``.
    equations : EquationSet
        Which set of equations to solve.
    """

    eps: float = 0.05
    t_max: float = 2.0
    equations: EquationSet = PAPER

    def __post_init__(self) -> None:
        if not (np.isfinite(self.eps) and self.eps > 0):
            raise ValueError(f"eps must be a finite time > 0 s, got {self.eps}")
        if not (np.isfinite(self.t_max) and self.t_max > self.eps):
            raise ValueError(f"t_max must be a finite time > eps = {self.eps} s, got {self.t_max}")


class _Window:
    """Running moments over one window, with time counted from the window's start."""

    def __init__(self, t_start: float, z: np.ndarray, n_y: int, n_v: int) -> None:
        self.t_start = t_start
        self.s = 0.0  # window time of the latest sample, s
        self.z = z.copy()  # y - v at the latest sample
        self.Y = np.zeros((z.size, n_y))
        self.V = np.zeros((z.size, n_v))
        self._n = np.arange(n_y)  # powers tau^n of the y moments
        self._n1 = np.arange(1, max(n_y, n_v) + 1)  # n + 1, for the exact moments of v

    def advance(self, s1: float, z1: np.ndarray, v: np.ndarray) -> None:
        """Close the interval [s, s1] on which the held force v acted and z went to z1."""
        s0, z0 = self.s, self.z
        h = s1 - s0
        # trapezoid on the continuous part z: h/2 (s0^n z0 + s1^n z1)
        self.Y += 0.5 * h * (z0[:, None] * s0**self._n + z1[:, None] * s1**self._n)
        # exact on the held force: v (s1^(n+1) - s0^(n+1)) / (n+1)
        held = (s1**self._n1 - s0**self._n1) / self._n1
        self.Y += v[:, None] * held[: self.Y.shape[1]]
        self.V += v[:, None] * held[: self.V.shape[1]]
        self.s, self.z = s1, z1

    def moments(self) -> Moments:
        return Moments(Y=self.Y, V=self.V, z=self.z)


class AlgebraicEstimator:
    r"""Estimates int x, x, xdot, x(0) and xdot(0) from acceleration samples and the known force.

    Parameters
    ----------
    a, b : float
        The plant's normalised coefficients, a = -c/m in 1/s and b = -k/m in 1/s^2. b must be
        nonzero: without a spring the position is unobservable from acceleration.
    config : EstimatorConfig
        epsilon, t_max and the equation set.
    n_runs : int
        Number of independent runs estimated at once.

    Notes
    -----
    Call :meth:`update` once per sample, in time order. It returns ``None`` while no estimate
    exists: before window time eps, including after each restart at t_max (the paper's reset).
    """

    def __init__(self, a: float, b: float, config: EstimatorConfig | None = None, n_runs: int = 1):
        if not (np.isfinite(a) and np.isfinite(b)):
            raise ValueError(f"plant coefficients must be finite, got a={a}, b={b}")
        if b == 0:
            raise ValueError("b = -k/m is 0: without a spring, position is unobservable from acceleration")
        if n_runs < 1:
            raise ValueError(f"n_runs must be >= 1, got {n_runs}")
        self.a, self.b = float(a), float(b)
        self.config = config or EstimatorConfig()
        self.n_runs = n_runs
        eq = self.config.equations
        self._i = {name: eq.index(name) for name in ("x_int", "x", "xdot", "x0", "xdot0")}
        self._window: _Window | None = None
        self._x_int_offset = np.zeros(n_runs)  # int x over the windows that have ended, m*s
        self._run_x0: np.ndarray | None = None  # first window's x(0), xdot(0), frozen when it ends
        self._first_window = True
        self._last: np.ndarray | None = None  # latest solution gamma, (n_runs, n)

    def update(self, t: float, y: np.ndarray, v: np.ndarray) -> Estimate | None:
        """Take the sample y (m/s^2) read at time t (s), while the normalised force v (m/s^2) acted.

        ``v`` is the command held over the interval that ends at t, which is also the command
        still acting when y was read.
        """
        y = np.broadcast_to(np.asarray(y, dtype=float), (self.n_runs,))
        v = np.broadcast_to(np.asarray(v, dtype=float), (self.n_runs,))
        z = y - v  # = b x + a xdot, continuous across command changes
        eq, cfg = self.config.equations, self.config
        w = self._window
        if w is None:
            self._start_window(t, z)
            return None
        s = t - w.t_start
        if not s > w.s:
            raise ValueError(f"samples must come in increasing time: got t = {t} s after {w.t_start + w.s} s")
        w.advance(s, z, v)
        tol = 1e-9 * s
        estimate = None
        if s >= cfg.eps - tol:
            P = eq.matrix(s, self.a, self.b)
            q = eq.rhs(s, self.a, self.b, w.moments())
            gamma = np.linalg.solve(P, q.T).T  # eq. (11): gamma = P^-1 q
            self._last = gamma
            estimate = self._estimate(gamma, w.t_start)
        if s >= cfg.t_max - tol:
            self._end_window(t, z)
        return estimate

    def _estimate(self, gamma: np.ndarray, t_start: float) -> Estimate:
        i = self._i
        wx0, wv0 = gamma[:, i["x0"]], gamma[:, i["xdot0"]]
        if self._first_window:
            x0, v0 = wx0, wv0
        else:
            x0, v0 = self._run_x0
        return Estimate(
            x_int=self._x_int_offset + gamma[:, i["x_int"]],
            x=gamma[:, i["x"]],
            xdot=gamma[:, i["xdot"]],
            x0=x0,
            xdot0=v0,
            window_x0=wx0,
            window_xdot0=wv0,
            window_start=t_start,
        )

    def _start_window(self, t: float, z: np.ndarray) -> None:
        eq = self.config.equations
        self._window = _Window(t, z, eq.n_y_moments, eq.n_v_moments)

    def _end_window(self, t: float, z: np.ndarray) -> None:
        """The paper's time reset: carry int x over, freeze the run's x(0), restart at t."""
        gamma = self._last
        self._x_int_offset = self._x_int_offset + gamma[:, self._i["x_int"]]
        if self._first_window:
            self._run_x0 = (gamma[:, self._i["x0"]].copy(), gamma[:, self._i["xdot0"]].copy())
            self._first_window = False
        self._start_window(t, z)
