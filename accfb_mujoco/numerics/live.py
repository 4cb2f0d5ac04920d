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

Fed the offline loop's own samples, it gives the loop's estimates and forces: the same calls in
the same order on the same values (tests/test_live.py).

A force that is not below :data:`MAX_FORCE` in magnitude (or NaN) marks the run as diverged, as the
offline loop does: from then on the force to hold is 0 and :attr:`LiveController.command` reads NaN.

Run:  python -c "from accfb_mujoco.simulation.live import live_controller as lc
      from accfb_mujoco.simulation import plant, scenario
      c = lc(plant.load_plant(), scenario.Scenario()); print([c.step(k * 1e-3, 0.0) for k in range(3)])"
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from .config import ESTIMATE_FIELDS, Estimate
from .controller import PidController
from .flatness import FlatTracking
from .general_estimator import GeneralEstimate
from .reference import ReferenceSample

MAX_FORCE = 1e10  # N: a force beyond this marks the run as diverged (MuJoCo's mjMAXVAL, its bound on a sane value)


class LiveController:
    """The estimator and the controller of one run, one sample per :meth:`step`.

    Made by :meth:`slider` (one cart, one accelerometer, the PID of eq. (13)) or :meth:`chain`
    (any linear plant, flat-output tracking); ``accfb_mujoco.simulation.live.live_controller``
    makes either from a model and a scenario.

    Attributes
    ----------
    t : float or None
        The time of the latest sample in s (None before the first).
    k : int
        Samples taken so far.
    force : float
        The force in N to hold from :attr:`t` until the next sample (0 before the first sample,
        and once the run diverged).
    command : float
        The force the controller commanded at :attr:`t`, in N: :attr:`force`, or NaN once diverged.
    diverged : bool
        A commanded force was not below :data:`MAX_FORCE` in magnitude.
    """

    def __init__(self, take: Callable, update: Callable, law: Callable, as_estimate: Callable) -> None:
        # take(y) -> the estimator's sample; update(t, y, u_prev) -> its estimate (raw) or None;
        # law(t, raw) -> the force; as_estimate(raw) -> the public estimate. (Use slider() or chain().)
        self._take, self._update, self._law, self._as_estimate = take, update, law, as_estimate
        self.t: float | None = None
        self.k = 0
        self.force = 0.0
        self.command = 0.0
        self.diverged = False
        self._raw = None
        self._public = None
        self._identifier = None

    @classmethod
    def slider(
        cls, estimator, controller: PidController, reference: Callable, mass: float, identifier=None
    ) -> LiveController:
        """The slider's: ``estimator`` takes v = u/m with this ``mass`` in kg (the offline loop's form:
        ``update_values(t, y, v)`` or ``update(t, y, v)``); ``controller`` the PID; ``reference``
        x*(t), a callable returning a :class:`~.reference.ReferenceSample`.

        :attr:`estimate` is an :class:`~.config.Estimate` of arrays (1,) (the self-tuning
        estimator's own, with its identification, when it runs).
        """
        fast = getattr(estimator, "update_values", None)
        mass = float(mass)
        force, feedforward = controller.force, controller.feedforward
        latest = {}

        def update(t: float, y: float, u_prev: float):
            v = u_prev / mass
            if fast is not None:
                return fast(t, y, v)  # per-run floats in the order of ESTIMATE_FIELDS, or None
            e = estimator.update(t, np.array([y]), np.array([v]))
            latest["object"] = e
            return None if e is None else _values(e)

        def law(t: float, est) -> float:
            # x*(t) on an array of one time: numpy's array arithmetic, as the offline loop's on its
            # grid (on a numpy scalar, s**3 takes another pow, which may differ in the last bit)
            ref: ReferenceSample = reference(np.array([t]))
            u_ff = float(feedforward(ref)[0])
            if est is None:
                return u_ff
            return force(u_ff, float(ref.x[0]), float(ref.xdot[0]), float(ref.x_int[0]), est[1], est[2], est[0])

        def as_estimate(est) -> Estimate:
            if fast is None:
                return latest["object"]
            return estimator.as_estimate(est)

        def take(y) -> float:
            if type(y) is float:
                return y
            y = np.asarray(y, dtype=float).reshape(-1)
            if y.size != 1:
                raise ValueError(f"the slider has one accelerometer: expected one sample, got {y.size}")
            return float(y[0])

        live = cls(take, update, law, as_estimate)
        live._identifier = identifier
        return live

    @classmethod
    def chain(cls, estimator, tracking: FlatTracking, sensors: int) -> LiveController:
        """A chain's: ``estimator`` the general estimator of one run (``update(t, y, u)``, y (1, p),
        u in N), ``tracking`` its reference and law, ``sensors`` p, the accelerometers.

        :attr:`estimate` is a :class:`~.general_estimator.GeneralEstimate` of arrays (1, ...).
        """
        ci = tracking.controlled_index
        p = int(sensors)

        def update(t: float, y: np.ndarray, u_prev: float):
            return estimator.update(t, y, np.array([u_prev]))

        def law(t: float, e: GeneralEstimate | None) -> float:
            ref = tracking(t)
            u = tracking.control(
                ref.x[0], ref.u[0], ref.q_int[0], None if e is None else e.x, None if e is None else e.q_int[:, ci]
            )
            return float(np.asarray(u, dtype=float).reshape(-1)[0])

        def take(y) -> np.ndarray:
            y = np.array(y, dtype=float).reshape(-1)
            if y.size != p:
                raise ValueError(f"expected {p} accelerometer samples (one per sensor), got {y.size}")
            return y.reshape(1, p)

        return cls(take, update, law, lambda e: e)

    def step(self, t: float, y) -> float:
        """Take the sample(s) y in m/s^2 read at t in s (NaN: dropped) and return the force in N to
        hold from t until the next sample.

        y was read while the force this returned at the previous call acted (0 before the first
        call). t must be finite and later than the previous sample's.
        """
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"the sample time must be finite, got {t} s")
        if self.t is not None and not t > self.t:
            raise ValueError(f"sample times must increase: got t = {t!r} s after {self.t!r} s")
        raw = self._update(t, self._take(y), self.force)
        u = self._law(t, raw)
        if self.diverged or not abs(u) < MAX_FORCE:  # NaN too
            self.diverged = True
            self.command, self.force = math.nan, 0.0
        else:
            self.command = self.force = u
        self.t, self._raw, self._public = t, raw, None
        self.k += 1
        return self.force

    @property
    def estimate(self):
        """The estimate at the latest sample (None before eps): an :class:`~.config.Estimate` for the
        slider, a :class:`~.general_estimator.GeneralEstimate` for a chain; arrays with a run axis of 1."""
        if self._raw is None:
            return None
        if self._public is None:
            self._public = self._as_estimate(self._raw)
        return self._public

    @property
    def identification(self):
        """The self-tuning estimator's latest :class:`~.identification.Identification` of m, c, k
        (slider with identification only; None before the first, and without)."""
        return None if self._identifier is None else self._identifier.identification


def _values(e: Estimate) -> tuple:
    """An :class:`~.config.Estimate` of one run as floats, in the order of ESTIMATE_FIELDS (bias NaN if none)."""
    out = tuple(float(getattr(e, name)[0]) for name in ESTIMATE_FIELDS[:7])
    return out + (float(e.window_start), math.nan if e.bias is None else float(e.bias[0]))
