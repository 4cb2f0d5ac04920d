"""Reference trajectories x*(t) with closed-form derivatives and integral.

Run:  python -c "from accfb_mujoco.numerics.reference import RestToRest; print(RestToRest()(0.5))"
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


def _quintic(s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """p(s) = 10 s^3 - 15 s^4 + 6 s^5 on [0, 1], its first two derivatives and its integral from 0."""
    s = np.clip(s, 0.0, 1.0)
    p = s**3 * (10 - 15 * s + 6 * s**2)
    dp = s**2 * (30 - 60 * s + 30 * s**2)
    ddp = s * (60 - 180 * s + 120 * s**2)
    ip = s**4 * (2.5 - 3 * s + s**2)
    return p, dp, ddp, ip


def _check(**values: float) -> None:
    for name, value in values.items():
        if not np.isfinite(value):
            raise ValueError(f"reference {name} must be finite, got {value}")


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
        _check(distance=self.distance, start=self.start, duration=self.duration)
        if not self.duration > 0:
            raise ValueError(f"reference duration must be a finite time > 0 s, got {self.duration}")

    def __call__(self, t: float | np.ndarray) -> ReferenceSample:
        t = np.asarray(t, dtype=float)
        T, D = self.duration, self.distance
        p, dp, ddp, ip = _quintic(t / T)
        return ReferenceSample(
            x=self.start + D * p,
            xdot=D / T * dp,
            xddot=D / T**2 * ddp,
            # over the move T D ip(s), then the hold adds D (t - T)
            x_int=self.start * t + T * D * ip + D * np.maximum(t - T, 0.0),
        )


@dataclass(frozen=True)
class PeriodicRestToRest:
    """Repeated quintic moves 0 -> D -> 0, each followed by a hold: period 2 (move + hold).

    With the defaults: up over 0-1 s, hold at 1 m over 1-2 s, down over 2-3 s, hold at 0 over
    3-4 s, and again. Every quantity is in closed form, so long runs keep moving.

    Parameters
    ----------
    distance : float
        D in m.
    move : float
        Duration of each move in s (> 0).
    hold : float
        Duration of each hold in s (>= 0).
    """

    distance: float = 1.0
    move: float = 1.0
    hold: float = 1.0

    def __post_init__(self) -> None:
        _check(distance=self.distance, move=self.move, hold=self.hold)
        if not (self.move > 0 and self.hold >= 0):
            raise ValueError(f"need move > 0 s and hold >= 0 s, got move={self.move}, hold={self.hold}")

    @property
    def period(self) -> float:
        return 2 * (self.move + self.hold)

    def __call__(self, t: float | np.ndarray) -> ReferenceSample:
        t = np.asarray(t, dtype=float)
        D, M, H = self.distance, self.move, self.hold
        cycles, tau = np.divmod(t, self.period)
        up = _quintic(tau / M)
        down = _quintic((tau - M - H) / M)
        rising = tau < M + H
        x = np.where(rising, D * up[0], D * (1 - down[0]))
        xdot = np.where(rising, D / M * up[1], -D / M * down[1])
        xddot = np.where(rising, D / M**2 * up[2], -D / M**2 * down[2])
        # integral within the cycle, then D (M + H) per whole cycle
        in_rise = M * D * up[3] + D * np.clip(tau - M, 0.0, H)
        in_fall = M * D / 2 + D * H + D * np.clip(tau - M - H, 0.0, M) - M * D * down[3]
        x_int = cycles * D * (M + H) + np.where(rising, in_rise, in_fall)
        return ReferenceSample(x=x, xdot=xdot, xddot=xddot, x_int=x_int)


REFERENCES = ("step", "periodic")


def make_reference(kind: str):
    """The reference named ``kind``: "step" (one 0 -> 1 m move over 1 s) or "periodic"."""
    if kind == "step":
        return RestToRest()
    if kind == "periodic":
        return PeriodicRestToRest()
    raise ValueError(f"reference must be one of {REFERENCES}, got {kind!r}")
