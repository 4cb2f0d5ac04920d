r"""Baseline estimators, behind the algebraic estimator's interface ``update(t, y, u) -> Estimate``.

All three see exactly what the algebraic estimator sees: the accelerometer sample y read at t and
the force u in N acting when it was read, held over the interval that ends at t (the pairing of
:mod:`accfb_mujoco.numerics.api`). Their constructors take the plant's m, c, k (``normalised(a, b,
...)``: the closed loop's form, fed v = u/m). They use the zero-order-hold model of the plant

.. math::
    X_{k} = \Phi X_{k-1} + \Gamma v, \qquad y_k = C X_k + v, \qquad
    X = [x, \dot x]^T, \quad C = [b, a],

with (Phi, Gamma) exact for the interval (:func:`accfb_mujoco.quadrature.zoh_step`).

* :class:`DoubleIntegrator`: integrates y twice from a given initial state (and a third time for
  the integral of x), with the same quadrature as the algebraic estimator. It uses no model
  beyond that quadrature; it estimates neither x(0) nor xdot(0), which it must be given.
* :class:`LuenbergerObserver`: a constant-gain observer in predictor-corrector form, its error
  obeying e_k = (Phi - L C Phi) e_{k-1}, with the eigenvalues placed at exp(p h) for given
  continuous-time poles p. The integral of x is the integral of its own estimate (exact under
  the model between samples); x(0) is not estimated.
* :class:`KalmanFilter`: the time-varying discrete Kalman filter of the same model, from a stated
  P0, with R = sigma^2 and a stated process noise Q = q Gamma Gamma^T (an unmodelled force).
  Its steady-state gain is the Riccati solution (tested against scipy). Integral of x as for the
  observer; x(0) is not estimated.

Dropped (non-finite) samples are skipped: the model predicts over them.
"""

from __future__ import annotations

import numpy as np

from .estimator import Estimate, _physical, per_run
from .quadrature import expm, make_quadrature, zoh_step
from .samples import FIRST_SAMPLE


def _nan(n: int) -> np.ndarray:
    return np.full(n, np.nan)


class _ModelEstimator:
    """Shared bookkeeping: time, the interval model, and the integral of the estimate."""

    def __init__(self, mass: float, damping: float, stiffness: float, n_runs: int) -> None:
        m, c, k = _physical(mass, damping, stiffness)
        a, b = -c / m, -k / m
        self.mass, self.a, self.b, self.n_runs = m, a, b, n_runs
        self.C = np.array([b, a])
        self._t_prev: float | None = None
        self._model: tuple | None = None

    @classmethod
    def normalised(cls, a: float, b: float, *args, **kwargs):
        """The estimator of x'' = a x' + b x + v (a = -c/m in 1/s, b = -k/m in 1/s^2), mass 1: its
        :meth:`update` takes v = u/m in m/s^2. The other arguments are the constructor's."""
        return cls(1.0, -a, -b, *args, **kwargs)

    def _forces(self, y, u) -> tuple[np.ndarray, np.ndarray]:
        """y and the normalised force v = u/m, one value per run."""
        return per_run(y, self.n_runs), per_run(u, self.n_runs) / self.mass

    def _interval(self, h: float):
        """(Phi, Gamma, r) over h, where int x over the interval = r[:2] @ X + r[2] v."""
        if self._model is None or abs(self._model[0] - h) > 1e-9 * h:
            M = np.zeros((4, 4))  # [x, xdot, v, int x]: d(int x)/dt = x
            M[0, 1], M[1, 0], M[1, 1], M[1, 2], M[3, 0] = 1.0, self.b, self.a, 1.0, 1.0
            E = expm(M * h)
            self._model = (h, E[:2, :2], E[:2, 2], E[3, :3])
        return self._model[1:]


class DoubleIntegrator(_ModelEstimator):
    """x and xdot by integrating y from a known initial state (m, m/s); int x by integrating x."""

    name = "double integration"

    def __init__(self, mass, damping, stiffness, x0, xdot0, n_runs: int = 1, quadrature: str = "exact-zoh") -> None:
        super().__init__(mass, damping, stiffness, n_runs)
        self.x = per_run(x0, n_runs).copy()
        self.xdot = per_run(xdot0, n_runs).copy()
        self.x_int = np.zeros(n_runs)
        self._quad = make_quadrature(quadrature, self.a, self.b)
        self._z: np.ndarray | None = None

    def update(self, t: float, y, u) -> Estimate:
        """y (m/s^2, NaN: dropped) read at t (s), u (N) held over the interval that ends at t."""
        y, v = self._forces(y, u)
        z = y - v
        if self._t_prev is not None:
            h = t - self._t_prev
            z = np.where(np.isfinite(z), z, self._z)  # a dropped sample: hold z
            alpha, beta, gamma = self._quad.weights(h, 3)
            mu = self._z[:, None] * alpha + z[:, None] * beta + v[:, None] * gamma  # int sigma^j z
            # int (h - s) z, int (h - s)^2 / 2 z over the interval, plus the held force exactly
            once = mu[:, 0] + v * h
            twice = h * mu[:, 0] - mu[:, 1] + v * h * h / 2
            thrice = (h * h * mu[:, 0] - 2 * h * mu[:, 1] + mu[:, 2]) / 2 + v * h**3 / 6
            self.x_int = self.x_int + h * self.x + h * h / 2 * self.xdot + thrice
            self.x = self.x + h * self.xdot + twice
            self.xdot = self.xdot + once
        elif not np.all(np.isfinite(z)):
            raise ValueError(FIRST_SAMPLE)
        self._t_prev, self._z = t, z
        n = _nan(self.n_runs)
        return Estimate(self.x_int.copy(), self.x.copy(), self.xdot.copy(), n, n, n, n, 0.0)


def observer_gain(Phi: np.ndarray, CPhi: np.ndarray, z_poles) -> np.ndarray:
    """L placing the eigenvalues of Phi - L C Phi at ``z_poles`` (Ackermann's formula)."""
    coeffs = np.real(np.poly(z_poles))  # z^2 + c1 z + c0
    alpha = Phi @ Phi + coeffs[1] * Phi + coeffs[2] * np.eye(2)
    O = np.stack([CPhi, CPhi @ Phi])  # noqa: E741 - the observability matrix
    return alpha @ np.linalg.solve(O, np.array([0.0, 1.0]))


class _Filter(_ModelEstimator):
    """Predictor-corrector on [x, xdot] with a gain from :meth:`_gain`; int x of the estimate."""

    def __init__(self, mass, damping, stiffness, n_runs: int, x0_guess=0.0, xdot0_guess=0.0) -> None:
        super().__init__(mass, damping, stiffness, n_runs)
        self.X = np.stack([per_run(x0_guess, n_runs), per_run(xdot0_guess, n_runs)])  # (2, N)
        self.x_int = np.zeros(n_runs)

    def update(self, t: float, y, u) -> Estimate:
        """y (m/s^2, NaN: dropped) read at t (s), u (N) held over the interval that ends at t."""
        y, v = self._forces(y, u)
        if self._t_prev is not None:
            h = t - self._t_prev
            Phi, Gamma, iPhi = self._interval(h)
            self.x_int = self.x_int + iPhi[:2] @ self.X + iPhi[2] * v  # the estimate's own integral
            self.X = Phi @ self.X + Gamma[:, None] * v  # X_k^- = Phi X_{k-1} + Gamma v
            self._predicted(Phi)
        innovation = y - (self.C @ self.X + v)  # y_k - (C X_k^- + v)
        ok = np.isfinite(innovation)
        if ok.any():  # a dropped sample skips the correction (the covariance is shared by the runs)
            K = self._gain()
            self.X = self.X + K[:, None] * np.where(ok, innovation, 0.0)  # X_k = X_k^- + K (y - y^)
        self._t_prev = t
        n = _nan(self.n_runs)
        return Estimate(self.x_int.copy(), self.X[0].copy(), self.X[1].copy(), n, n, n, n, 0.0)

    def _predicted(self, Phi: np.ndarray) -> None:
        pass


class LuenbergerObserver(_Filter):
    """Constant-gain observer with its continuous-time poles (1/s) mapped to exp(p h).

    Parameters
    ----------
    poles : two negative reals in 1/s. The default (-20, -24) is 4 and 4.8 times the controller's
        triple pole at -5, distinct so that the error's decay rate is a clean exp(-20 t).
    """

    name = "Luenberger observer"

    def __init__(
        self, mass, damping, stiffness, h: float, poles=(-20.0, -24.0), n_runs: int = 1, x0_guess=0.0, xdot0_guess=0.0
    ):
        super().__init__(mass, damping, stiffness, n_runs, x0_guess, xdot0_guess)
        Phi, _ = zoh_step(self.a, self.b, h)
        self.poles = tuple(poles)
        self.L = observer_gain(Phi, self.C @ Phi, np.exp(np.array(poles) * h))

    def _gain(self) -> np.ndarray:
        return self.L


class KalmanFilter(_Filter):
    """Time-varying discrete Kalman filter of the ZOH model.

    Parameters
    ----------
    sigma : measurement noise standard deviation in m/s^2 (R = sigma^2; a floor of 1e-6 keeps
        R > 0 for noise-free data).
    q : process noise intensity in (m/s^2)^2: Q = q Gamma Gamma^T, an unmodelled force.
    P0 : initial covariance of [x, xdot] (m^2, (m/s)^2), diagonal.
    """

    name = "Kalman filter"

    def __init__(
        self,
        mass,
        damping,
        stiffness,
        h: float,
        sigma: float,
        q: float = 0.01,
        P0=(0.25, 1.0),
        n_runs: int = 1,
        x0_guess=0.0,
        xdot0_guess=0.0,
    ):
        super().__init__(mass, damping, stiffness, n_runs, x0_guess, xdot0_guess)
        _, Gamma = zoh_step(self.a, self.b, h)
        self.R = max(float(sigma), 1e-6) ** 2
        self.Q = q * np.outer(Gamma, Gamma)
        self.P = np.diag(np.asarray(P0, dtype=float))
        self.K = np.zeros(2)

    def _predicted(self, Phi: np.ndarray) -> None:
        self.P = Phi @ self.P @ Phi.T + self.Q  # P^- = Phi P Phi^T + Q

    def _gain(self) -> np.ndarray:
        C = self.C
        S = C @ self.P @ C + self.R  # innovation variance
        self.K = self.P @ C / S  # K = P^- C^T / (C P^- C^T + R)
        self.P = self.P - np.outer(self.K, C @ self.P)  # P = (I - K C) P^-
        return self.K
