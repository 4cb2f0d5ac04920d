r"""One run's estimator and controller, fed one accelerometer sample at a time: :class:`LiveController`.

The offline loops (:mod:`accfb_mujoco.simulation.loop`) step a MuJoCo model and call the estimator
and the controller in between. A live loop has the samples come from elsewhere (a MuJoCo control
callback, a rig over a socket) at times it does not choose. :class:`LiveController` is the part
of the loop that does not depend on where the samples come from; at every call of
``step(t, y)``:

    estimate = estimator(t_k, y_k, u_(k-1))      y_k read while u_(k-1) acted (docs/equations.md, section 6)
    u_k = controller(x*(t_k), estimate)          the feed-forward alone before eps
    return u_k                                   to hold from t_k until the next sample

with u_(-1) = 0 (no force before the first command). The reference x*(t_k) is evaluated at t_k in
closed form (:mod:`.reference`, :mod:`.flatness`), not read from a grid, so the samples may come
at any strictly increasing times (as far as the estimator takes them: the algebraic estimator
takes irregular times, the general estimator a uniform grid). A NaN sample is a dropped one.

It runs the estimator and the controller through the offline loop's own protocols (the loop's
``make_estimator`` and ``make_controller`` in :mod:`accfb_mujoco.simulation` build them; this
module only calls them): ``estimator.step(t, y, u)`` with u the force in N held over the
interval that ends at t, returning the estimate's row values, and ``controller.at(t)`` (or
``controller.plan(t, 1)`` where it has no ``at``) / ``controller.force(ref, estimate)``. Fed
the offline loop's own samples, it gives the loop's estimates and forces: the same calls in the
same order on the same values (tests/test_live.py).

A force that is not below :data:`MAX_FORCE` in magnitude (or NaN) marks the run as diverged, as the
offline loop does: from then on the force to hold is 0 and :attr:`LiveController.command` reads NaN.

Run:  python -c "from accfb_mujoco.simulation.live import live_controller as lc
      from accfb_mujoco.simulation import plant, scenario
      c = lc(plant.load_plant(), scenario.Scenario()); print([c.step(k * 1e-3, 0.0) for k in range(3)])"
"""

from __future__ import annotations

import math

import numpy as np

from .config import Estimate
from .general_estimator import GeneralEstimate
from .table_growth import GrowingTable

_ESTIMATE_VALUES = 9  # the estimate's values at the head of the loop's row (ESTIMATE_ROW); the std follow
MAX_FORCE = 1e10  # N: a force beyond this marks the run as diverged (MuJoCo's mjMAXVAL, its bound on a sane value)


class LiveController:
    """The estimator and the controller of one run, one sample per :meth:`step`.

    Parameters
    ----------
    estimator
        The loop's estimator of one run: ``step(t, y, u) -> row values or None``, y the loop's
        sample (a float for one accelerometer on one cart, else (1, p)), u the held force in N (a
        float, or (1,) on a chain); ``tuner`` the self-tuning estimator behind it, or None.
    controller
        The loop's controller: ``at(t)`` (the reference at the one time t; without it, ``plan(t, 1)``,
        the reference at the times t) and ``force(ref_k, estimate)``.
    sensors : int
        p, the accelerometers (samples per step).
    scalar : bool
        One cart with one accelerometer (the slider): per-run values are floats.

    ``accfb_mujoco.simulation.live.live_controller(plant, scenario)`` makes one from a model and a
    scenario.

    Attributes
    ----------
    t : float or None
        The time of the latest sample in s (None before the first).
    k : int
        Samples taken so far.
    force : float
        The force in N to hold from :attr:`t` until the next sample (0 before the first sample,
        and once the run diverged). The next step pairs its sample with this force: a caller
        whose force did not reach the plant may set it to the one that acted.
    command : float
        The force the controller commanded at :attr:`t`, in N: :attr:`force`, or NaN once diverged.
    diverged : bool
        A commanded force was not below :data:`MAX_FORCE` in magnitude.
    """

    def __init__(self, estimator, controller, sensors: int, scalar: bool) -> None:
        self._estimator, self._controller = estimator, controller
        self.sensors, self.scalar = int(sensors), bool(scalar)
        self._c: int | None = None
        self.t: float | None = None
        self.k = 0
        self.force = 0.0
        self.command = 0.0
        self.diverged = False
        self._raw = None
        self._public = None
        self.prefetch_in_step = True  # the std tables' prefetch runs at the end of each step
        self._tables_since = GrowingTable.uses  # the tables this run uses are those used from now on
        at = getattr(controller, "at", None)
        self._at = at if at is not None else (lambda t: controller.plan(np.array([t]), 1)[1][0])

    def _take(self, y):
        """The sample(s) as the loop carries them: a float for the slider, (1, p) for a chain."""
        if self.scalar and type(y) is float:
            return y
        y = np.array(y, dtype=float).reshape(-1)
        if y.size != self.sensors:
            raise ValueError(f"expected {self.sensors} accelerometer sample(s), one per sensor, got {y.size}")
        return float(y[0]) if self.scalar else y.reshape(1, self.sensors)

    def step(self, t: float, y) -> float:
        """Take the sample(s) y in m/s^2 read at t in s (NaN: dropped) and return the force in N to
        hold from t until the next sample.

        y was read while :attr:`force` acted (the force this returned at the previous call, 0
        before the first). t must be finite and later than the previous sample's.
        """
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"the sample time must be finite, got {t} s")
        if self.t is not None and not t > self.t:
            raise ValueError(f"sample times must increase: got t = {t!r} s after {self.t!r} s")
        y = self._take(y)
        est = self._estimator.step(t, y, self.force if self.scalar else np.array([self.force]))
        # the reference at t, in closed form: the controller's at(t) (the slider's reference on plain
        # floats), or plan() on an array of one time; either is its value on the loop's grid, bit for bit
        ref_k = self._at(t)  # first: a plan made there gives the force its runs
        u = self._controller.force(ref_k, est)
        u = float(u) if self.scalar else float(np.asarray(u, dtype=float).reshape(-1)[0])
        if self.diverged or not abs(u) < MAX_FORCE:  # NaN too
            self.diverged = True
            self.command, self.force = math.nan, 0.0
        else:
            self.command = self.force = u
        self.t, self._raw, self._public = t, est, None
        self.k += 1
        if self.prefetch_in_step:
            self.prefetch()
        return self.force

    def prefetch(self) -> None:
        """Keep the shared standard-deviation tables a block ahead of this run, a row or two per call
        (:meth:`~.table_growth.GrowingTable.prefetch`), so that no sample waits for a block of them
        (about 40 ms per 1024 rows on the slider). :meth:`step` calls it after each sample unless
        :attr:`prefetch_in_step` is False (a caller that runs it once the force has been sent)."""
        GrowingTable.prefetch_shared(self.k, self._tables_since)

    @property
    def estimate(self) -> Estimate | GeneralEstimate | None:
        """The estimate at the latest sample (None before eps): an :class:`~.config.Estimate` for the
        slider, a :class:`~.general_estimator.GeneralEstimate` for a chain; arrays with a run axis of 1."""
        if self._raw is None:
            return None
        if self._public is None:
            self._public = _slider_estimate(self._raw) if self.scalar else _chain_estimate(self._raw)
        return self._public

    @property
    def std(self):
        """The standard deviation of every field of :attr:`estimate` (an ``EstimateStd``, or a chain's
        ``GeneralEstimateStd``), when the estimator was built with the sensor's noise sigma
        (``Scenario.noise_std``); None without it, and before eps (NaN fields)."""
        inner = getattr(self._estimator, "estimator", None)
        return None if self._raw is None else getattr(inner, "std", None)

    @property
    def error_bars(self) -> bool:
        """Whether each step's estimate carries its predicted standard deviations (:attr:`std_row`)."""
        return bool(getattr(self._estimator, "error_bars", False))

    @property
    def std_row(self) -> tuple | None:
        """The predicted standard deviations at the latest sample as the offline loop records them (its
        ``STD_ROW``: x_int, x, xdot, x0, xdot0, bias, and the covariance of x and xdot, per run: floats
        for the slider, arrays (1, c) or (1, p) for a chain), when the estimator carries them
        (:attr:`error_bars`); None without them, and before eps."""
        if self._raw is None or not self.error_bars:
            return None
        return self._raw[_ESTIMATE_VALUES:]

    def std_row_for(self, sigma) -> tuple | None:
        """:attr:`std_row` for the accelerometers' noise sigma ``sigma`` (p,) in m/s^2 instead of the one
        the core was made with, on a chain (its general estimator reads sigma only where it reads the
        covariance): for a rig whose several sensors' sigma is estimated from the samples as they come.
        None where :attr:`std_row` is."""
        if self._raw is None or not self.error_bars:
            return None
        return self._estimator.std_row_for(sigma)

    @property
    def identification_row(self) -> tuple | None:
        """The identification at the latest sample as the offline loop records it (its ``ID_FIELDS``:
        mass, damping, stiffness, bias, excited, then the standard errors of mass, damping, stiffness
        and bias, floats), or None (without the self-tuning estimator, and before its first)."""
        if self.identification is None:
            return None
        with np.errstate(invalid="ignore"):  # an unidentified direction's error is NaN, as the offline loop keeps it
            return self._estimator.identification()

    @property
    def identification(self):
        """The self-tuning estimator's latest :class:`~.identification.Identification` of m, c, k
        (slider with identification only; None before the first, and without)."""
        tuner = getattr(self._estimator, "tuner", None)
        return None if tuner is None else tuner.identification


def _slider_estimate(row: tuple) -> Estimate:
    """The loop's row values of one run of one cart (floats) as an :class:`Estimate` of arrays (1,)."""
    x_int, x, xdot, x0, xdot0, wx0, wv0, start, bias = row[:9]  # (the std fields follow, with error bars)
    one = [np.array([float(v)]) for v in (x_int, x, xdot, x0, xdot0, wx0, wv0)]
    bias = None if not math.isfinite(float(bias)) else np.array([float(bias)])
    return Estimate(*one, window_start=float(start), bias=bias)


def _chain_estimate(row: tuple) -> GeneralEstimate:
    """The loop's row values of one run of a chain (arrays (1, c), (1, p)) as a :class:`GeneralEstimate`."""
    q_int, q, qdot, q0, qdot0, wq0, wqdot0, start, bias = row[:9]  # (the std fields follow, with error bars)
    bias = None if np.ndim(bias) == 0 else np.array(bias, dtype=float)
    return GeneralEstimate(
        state=np.hstack([q, qdot]),
        x_int=np.array(q_int, dtype=float),
        state0=np.hstack([q0, qdot0]),
        window_state0=np.hstack([wq0, wqdot0]),
        window_start=float(start),
        bias=bias,
    )
