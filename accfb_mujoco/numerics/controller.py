r"""PID tracking control with pre-compensation on the estimated state (the paper's eq. (13)).

Two laws, with e = x_hat - x*, e_dot = xdot_hat - xdot*, E = int x_hat - int x*:

``exact`` (default): exact pre-compensation, tracking error dynamics s^3 + k2 s^2 + k1 s + k0

.. math::
    u = m \ddot x^* + c \dot x^* + k x^* - m \left((k_2 - c/m) \dot e + (k_1 - k/m) e + k_0 E\right)

that is, eq. (13) plus the feed-forward c xdot* + k x* it lacks; equivalently
u = m xddot* + c xdot_hat + k x_hat - m (k2 e_dot + k1 e + k0 E). (An earlier reconstruction printed the
feedback part as m (k2 e_dot + k1 e + k0 E); with that, the plant's own c and k add to k2 and k1,
and the error dynamics are s^3 + (k2 + c/m) s^2 + (k1 + k/m) s + k0, not the stated polynomial.
tests/test_controller.py checks the poles of the law implemented here.)

``paper``: eq. (13) as printed

.. math::
    u/m = \ddot x^* - (k_2 - c/m) \dot e - (k_1 - k/m) e - k_0 E

which leaves the residual forcing -(c/m) xdot* - (k/m) x* in the error dynamics; the integral
action removes it only slowly (docs/equations.md, section 7).

Before epsilon no estimate exists, and both laws apply their feed-forward only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .estimator import Estimate
from .reference import ReferenceSample

LAWS = ("exact", "paper")


DEFAULT_POLE = -5.0  # 1/s: every closed-loop pole unless told (the PID's three, a chain's n + 1)
DEFAULT_POLES = (DEFAULT_POLE,) * 3  # 1/s: the PID's


@dataclass(frozen=True)
class PidGains:
    """Gains of the closed-loop polynomial s^3 + k2 s^2 + k1 s + k0 (k0 in 1/s^3, k1 in 1/s^2, k2 in 1/s).

    Examples
    --------
    >>> from accfb_mujoco import PidGains
    >>> PidGains.from_poles((-1.0, -2.0, -3.0))  # (s + 1)(s + 2)(s + 3) = s^3 + 6 s^2 + 11 s + 6
    PidGains(k0=6.0, k1=11.0, k2=6.0)
    """

    k0: float
    k1: float
    k2: float

    @classmethod
    def from_poles(cls, poles: tuple[float, ...] = DEFAULT_POLES) -> PidGains:
        """Gains that place the three closed-loop poles (in 1/s, real and negative)."""
        poles = tuple(float(p) for p in poles)
        if len(poles) != 3 or not all(np.isfinite(p) and p < 0 for p in poles):
            raise ValueError(f"need three finite negative real poles in 1/s, got {poles}")
        # (s - p1)(s - p2)(s - p3) = s^3 + k2 s^2 + k1 s + k0
        _, k2, k1, k0 = np.poly(poles)
        return cls(k0=float(k0), k1=float(k1), k2=float(k2))


@dataclass(frozen=True)
class PidController:
    """The tracking law of eq. (13), on the plant m xddot + c xdot + k x = u.

    Parameters
    ----------
    mass, damping, stiffness : float
        m in kg, c in N*s/m, k in N/m (read from the model by the caller).
    gains : PidGains
    law : {"exact", "paper"}

    Examples
    --------
    The force for two runs, each 1 cm short of a reference at rest at x* = 0.1 m:

    >>> import numpy as np
    >>> from accfb_mujoco import AlgebraicEstimator, PidController, PidGains
    >>> from accfb_mujoco.numerics.reference import ReferenceSample
    >>> pid = PidController(1.0, 2.0, 4.0, PidGains.from_poles((-1.0, -2.0, -3.0)))
    >>> ref = ReferenceSample(x=0.1, xdot=0.0, xddot=0.0, x_int=0.0)
    >>> pid(ref, None)  # no estimate yet: the feed-forward k x* alone
    array([0.4])
    >>> est = AlgebraicEstimator(1.0, 2.0, 4.0, n_runs=2)
    >>> for k in range(60):  # at rest at x = 0.09 m: y = (u - k x) / m with u = k x
    ...     e = est.update(k * 1e-3, np.zeros(2), 0.36)
    >>> np.round(pid(ref, e), 4)  # u_ff - m (c2 (xdot - xdot*) + c1 (x - x*) + c0 (int x - int x*))
    array([0.4381, 0.4381])
    """

    mass: float
    damping: float
    stiffness: float
    gains: PidGains
    law: str = "exact"

    def __post_init__(self) -> None:
        if self.law not in LAWS:
            raise ValueError(f"law must be one of {LAWS}, got {self.law!r}")
        m, g = self.mass, self.gains
        # the feedback gains of eq. (13): the plant's own c/m and k/m complete k2 and k1
        object.__setattr__(self, "_gains", (g.k2 - self.damping / m, g.k1 - self.stiffness / m, g.k0))

    def feedforward(self, ref: ReferenceSample) -> np.ndarray:
        """The force in N applied while no estimate exists (ref may hold whole arrays of samples)."""
        m, c, k = self.mass, self.damping, self.stiffness
        if self.law == "exact":
            return m * ref.xddot + c * ref.xdot + k * ref.x
        return m * ref.xddot  # the feed-forward term of eq. (13)

    def __call__(self, ref: ReferenceSample, est: Estimate | None) -> np.ndarray:
        """The force u in N for the reference sample and the estimate (None before epsilon)."""
        u_ff = self.feedforward(ref)
        if est is None:
            return np.array(u_ff, dtype=float, ndmin=1)
        if est.x.shape == (1,):  # one run: plain floats, the same bits (see force)
            u = self.force(
                float(u_ff),
                float(ref.x),
                float(ref.xdot),
                float(ref.x_int),
                float(est.x[0]),
                float(est.xdot[0]),
                float(est.x_int[0]),
            )
            return np.array([u])
        with np.errstate(over="ignore", invalid="ignore"):  # a diverging loop shows as inf, not a warning
            return self.force(u_ff, ref.x, ref.xdot, ref.x_int, est.x, est.xdot, est.x_int)

    def force(self, u_ff, x_ref, xdot_ref, x_int_ref, x, xdot, x_int):
        """The force u in N from the feed-forward u_ff (N, :meth:`feedforward`), the reference and
        the estimated x_int (m*s), x (m) and xdot (m/s).

        Per-run values (:mod:`.runs`): plain floats for one run, arrays for a batch. Both run
        the same operations in the same order, so they give the same bits (IEEE arithmetic either
        way), and one run skips numpy's per-call cost. A diverging loop shows as inf or NaN: floats
        overflow to inf silently; for arrays, the caller silences numpy's warning (np.errstate),
        as :meth:`__call__` and the loop do.
        """
        c2, c1, c0 = self._gains
        # the feedback of eq. (13) on the errors e_dot, e and E
        return u_ff - self.mass * (c2 * (xdot - xdot_ref) + c1 * (x - x_ref) + c0 * (x_int - x_int_ref))
