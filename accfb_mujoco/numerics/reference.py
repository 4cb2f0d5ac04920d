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


def _cube_and_fourth(s: float) -> tuple[float, float]:
    """s**3 and s**4 as the array code computes them: numpy's power ufunc (its SIMD kernel, whose
    bits differ from the C library's pow that Python's ``**`` on floats calls, on about 5 % of s)."""
    powers = np.power(np.array([s, s]), np.array([3.0, 4.0]))
    return float(powers[0]), float(powers[1])


def _quintic_at(s: float) -> tuple[float, float, float, float]:
    """:func:`_quintic` at one s, on plain floats, bit for bit: the same operations in the same order
    (numpy's ``s**2`` on an array is ``s * s``)."""
    s = min(max(s, 0.0), 1.0)
    s2 = s * s
    s3, s4 = _cube_and_fourth(s)
    p = s3 * (10 - 15 * s + 6 * s2)
    dp = s2 * (30 - 60 * s + 30 * s2)
    ddp = s * (60 - 180 * s + 120 * s2)
    ip = s4 * (2.5 - 3 * s + s2)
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

    def at(self, t: float) -> tuple[float, float, float, float]:
        """(x*, xdot*, xddot*, int x*) at the one time t in s, as floats: :meth:`__call__`'s values bit
        for bit, without its arrays (a live loop's one sample)."""
        T, D = self.duration, self.distance
        p, dp, ddp, ip = _quintic_at(t / T)
        return self.start + D * p, D / T * dp, D / T**2 * ddp, self.start * t + T * D * ip + D * max(t - T, 0.0)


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

    def at(self, t: float) -> tuple[float, float, float, float]:
        """(x*, xdot*, xddot*, int x*) at the one time t in s, as floats: :meth:`__call__`'s values bit
        for bit (the branch it selects, computed alone)."""
        D, M, H = self.distance, self.move, self.hold
        cycles, tau = divmod(t, self.period)  # Python's float divmod is numpy's, bit for bit
        if tau < M + H:
            p, dp, ddp, ip = _quintic_at(tau / M)
            x, xdot, xddot = D * p, D / M * dp, D / M**2 * ddp
            in_cycle = M * D * ip + D * min(max(tau - M, 0.0), H)
        else:
            p, dp, ddp, ip = _quintic_at((tau - M - H) / M)
            x, xdot, xddot = D * (1 - p), -D / M * dp, -D / M**2 * ddp
            in_cycle = M * D / 2 + D * H + D * min(max(tau - M - H, 0.0), M) - M * D * ip
        return x, xdot, xddot, cycles * D * (M + H) + in_cycle


PROBE_FREQUENCIES = 8  # sinusoids in a probe: with Schroeder's phases their sines at t = 0 sum to 0


@dataclass(frozen=True)
class Multisine:
    r"""A probing signal for identification: sinusoids spread over a band, added to a reference.

    .. math::
        p(t) = a \sum_{i=1}^{n} \bigl(\sin(\omega_i t + \varphi_i) - \sin\varphi_i\bigr), \qquad
        \varphi_i = -\pi\,i\,(i - 1) / n, \qquad a = r \sqrt{2 / n}

    with n = ``PROBE_FREQUENCIES`` frequencies :math:`\omega_i / 2\pi` spaced geometrically from
    ``f_min`` to ``f_max``. Schroeder's phases :math:`\varphi_i` keep the peaks low (the
    sinusoids do not line up), and for n = 8 their sines sum to 0, so the constant
    :math:`-a \sum \sin\varphi_i` (there only to make p(0) = 0 exactly, not to rounding) is
    zero: p oscillates about 0 with RMS r over a long span (the frequencies are not commensurate:
    it does not repeat). It starts at p(0) = 0 with the velocity :math:`a \sum \omega_i
    \cos\varphi_i`, which the loop takes up as an initial tracking error. Every quantity is in
    closed form.

    A reference that the loop tracks well excites the plant in one frequency band only: the
    identification of m, c, k then has little information, and every error in the identified
    model goes into the state estimate. The probe adds excitation across the band; choose it
    around the plant's natural frequency :math:`\sqrt{k/m}/2\pi`, from about half of it to ten
    times it (README, "When you don't know m, c, k").

    Parameters
    ----------
    rms : float
        r, the probe's RMS in m (>= 0; 0 is no probe).
    f_min, f_max : float
        The band in Hz, 0 < f_min < f_max.
    """

    rms: float
    f_min: float
    f_max: float

    def __post_init__(self) -> None:
        _check(rms=self.rms, f_min=self.f_min, f_max=self.f_max)
        if not self.rms >= 0:
            raise ValueError(f"the probe RMS must be a length >= 0 m, got {self.rms}")
        if not 0 < self.f_min < self.f_max:
            raise ValueError(f"the probe band needs 0 < f_min < f_max in Hz, got {self.f_min} to {self.f_max}")

    def __call__(self, t: float | np.ndarray) -> ReferenceSample:
        t = np.asarray(t, dtype=float)[..., None]
        n = PROBE_FREQUENCIES
        i = np.arange(1, n + 1)
        w = 2 * np.pi * np.geomspace(self.f_min, self.f_max, n)
        phase = -np.pi * i * (i - 1) / n
        a = self.rms * np.sqrt(2 / n)
        sin, cos = np.sin(w * t + phase), np.cos(w * t + phase)
        return ReferenceSample(
            x=a * np.sum(sin - np.sin(phase), axis=-1),
            xdot=a * np.sum(w * cos, axis=-1),
            xddot=-a * np.sum(w**2 * sin, axis=-1),
            x_int=a * np.sum((np.cos(phase) - cos) / w - np.sin(phase) * t, axis=-1),
        )


@dataclass(frozen=True)
class Probed:
    """A reference with a probe added: x*, its derivatives and its integral are the sums."""

    base: RestToRest | PeriodicRestToRest
    probe: Multisine

    def __call__(self, t: float | np.ndarray) -> ReferenceSample:
        r, p = self.base(t), self.probe(t)
        return ReferenceSample(x=r.x + p.x, xdot=r.xdot + p.xdot, xddot=r.xddot + p.xddot, x_int=r.x_int + p.x_int)


REFERENCES = ("step", "periodic")


def make_reference(kind: str, probe: Multisine | None = None):
    """The reference named ``kind``: "step" (one 0 -> 1 m move over 1 s) or "periodic", plus ``probe`` if given."""
    if kind == "step":
        base = RestToRest()
    elif kind == "periodic":
        base = PeriodicRestToRest()
    else:
        raise ValueError(f"reference must be one of {REFERENCES}, got {kind!r}")
    return base if probe is None or probe.rms == 0 else Probed(base, probe)
