"""Reference trajectories x*(t) with closed-form derivatives and integral.

Run:  python -c "from accfb_mujoco.reference import RestToRest; print(RestToRest()(0.5))"
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ReferenceSample:
    """x* in m, xdot* in m/s, xddot* in m/s^2 and the integral of x* since t = 0 in m*s."""

    x: np.ndarray
    xdot: np.ndarray
    xddot: np.ndarray
    x_int: np.ndarray


@dataclass(frozen=True)
class RestToRest:
    r"""A quintic rest-to-rest move from ``start`` to ``start + distance`` over ``[0, duration]``.

    .. math::
        x^*(t) = x_0 + D\,(10 s^3 - 15 s^4 + 6 s^5), \qquad s = \mathrm{clip}(t / T, 0, 1)

    then a hold. Velocity and acceleration are zero at both ends; the integral is exact.

    Parameters
    ----------
    distance : float
        D, the length of the move in m.
    duration : float
        T, the time the move takes in s (> 0).
    start : float
        x_0, the position at rest before the move in m.
    """

    distance: float = 1.0
    duration: float = 1.0
    start: float = 0.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.duration) and self.duration > 0):
            raise ValueError(f"reference duration must be a finite time > 0 s, got {self.duration}")
        if not (np.isfinite(self.distance) and np.isfinite(self.start)):
            raise ValueError("reference distance and start must be finite")

    def __call__(self, t: float | np.ndarray) -> ReferenceSample:
        t = np.asarray(t, dtype=float)
        T, D = self.duration, self.distance
        s = np.clip(t / T, 0.0, 1.0)
        x = self.start + D * s**3 * (10 - 15 * s + 6 * s**2)
        xdot = D / T * s**2 * (30 - 60 * s + 30 * s**2)
        xddot = D / T**2 * s * (60 - 180 * s + 120 * s**2)
        # integral over the move, T * D * (2.5 s^4 - 3 s^5 + s^6), then the hold adds D * (t - T)
        x_int = self.start * t + T * D * s**4 * (2.5 - 3 * s + s**2) + D * np.maximum(t - T, 0.0)
        return ReferenceSample(x=x, xdot=xdot, xddot=xddot, x_int=x_int)
