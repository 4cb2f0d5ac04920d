"""The controller of a run, made from its scenario and plant: one protocol, outside the loop that runs it.

The closed loop (:func:`~accfb_mujoco.simulation.loop.run_batch`) drives the plant through
:class:`LoopController`: ``plan(t, n_runs)`` gives the reference at the control instants (the
columns the trace records, and per instant what ``force`` needs of it), and ``force(ref_k, est)``
the force in N of every run from the instant's reference and the estimate (the loop's row values
of :mod:`.estimators`, or None before the first estimate).

- :class:`PidTracking`: the PID of eq. (13) on one cart (:mod:`accfb_mujoco.numerics.controller`),
  plain floats for a single run;
- :class:`FlatControl`: flat-output tracking of any chain (:mod:`accfb_mujoco.numerics.flatness`);
  on one cart it is eq. (13)'s exact law.

:func:`make_controller` builds the scenario's: the PID on a one-cart plant, flat-output tracking
on a chain.
"""

from __future__ import annotations

import numpy as np

from ..numerics.controller import PidController, PidGains
from ..numerics.flatness import FlatTracking
from ..numerics.reference import ReferenceSample
from ..numerics.runs import values
from .plant import Plant
from .scenario import Scenario


class LoopController:
    """The loop's controller protocol (see the module docstring)."""

    def plan(self, t: np.ndarray, n_runs: int) -> tuple[dict[str, np.ndarray], list]:  # pragma: no cover
        """(the reference recorded: ``x``, ``xdot`` (K+1, c) of every cart, ``xddot``, ``x_int`` (K+1,)
        of the controlled cart; per instant, the reference ``force`` takes)."""
        raise NotImplementedError

    def force(self, ref_k, est):  # pragma: no cover
        """The force in N of every run (per-run values) at an instant of the plan."""
        raise NotImplementedError

    def at(self, t: float):
        """The plan's instant at the one time t in s (what :meth:`force` takes), for a live loop of one run."""
        return self.plan(np.array([t]), 1)[1][0]

    def config(self) -> dict:
        """What the run's configuration records of the controller."""
        return {}


class PidTracking(LoopController):
    """The PID of eq. (13) tracking ``reference`` (a callable of t giving a ReferenceSample) on one cart.

    ``gated``: the estimator may leave some runs of a batch without an estimate (eps "auto": NaN);
    those runs get the feed-forward alone, as every run does before eps. Otherwise a NaN estimate
    gives a NaN force, and the loop marks the run diverged.
    """

    def __init__(self, pid: PidController, reference, gated: bool = False) -> None:
        self.pid, self.reference, self.gated = pid, reference, gated
        self._runs: int | None = None  # the runs the force is planned for

    def at(self, t: float):
        """The plan's instant at t for one run, in closed form on floats where the reference has
        one (``reference.at``: its values bit for bit, without the arrays of a plan)."""
        at = getattr(self.reference, "at", None)
        if at is None or self._runs != 1:
            return super().at(t)  # (and the force planned for one run)
        x, xdot, xddot, x_int = at(t)
        return float(self.pid.feedforward(ReferenceSample(x, xdot, xddot, x_int))), x, xdot, x_int

    def plan(self, t: np.ndarray, n_runs: int) -> tuple[dict, list]:
        self._runs = n_runs
        ref = self.reference(t)
        pid_force, full = self.pid.force, np.full
        gated = self.gated and n_runs > 1

        def force(ref_k, est):  # a closure: a single run's step has few calls to spare
            u_ff, x_ref, xdot_ref, x_int_ref = ref_k
            if est is None:
                return u_ff if n_runs == 1 else full(n_runs, u_ff)
            u = pid_force(u_ff, x_ref, xdot_ref, x_int_ref, est[1], est[2], est[0])
            if gated:  # a run with no estimate yet (eps "auto": NaN) gets the feed-forward alone
                none = np.isnan(est[1])
                if none.any():
                    u = np.where(none, u_ff, u)
            return u

        self.force = force
        columns = {"x": ref.x[:, None], "xdot": ref.xdot[:, None], "xddot": ref.xddot, "x_int": ref.x_int}
        # the reference and its feed-forward as Python floats, read once per instant
        per_instant = zip(
            self.pid.feedforward(ref).tolist(), ref.x.tolist(), ref.xdot.tolist(), ref.x_int.tolist(), strict=True
        )
        return columns, list(per_instant)


class FlatControl(LoopController):
    """Flat-output tracking of a chain (``track``), on the estimated state.

    ``scalar``: on a one-cart plant, the loop's per-run values are the slider's (floats for a
    single run): the force is given as those too. ``gated`` (eps "auto"): a run whose estimate is
    not used (NaN) gets the reference's force u* alone, as every run does before eps; otherwise a
    NaN estimate gives a NaN force, and the loop marks the run diverged.
    """

    def __init__(self, track: FlatTracking, scalar: bool = False, gated: bool = False) -> None:
        self.track, self.scalar, self.gated = track, scalar, gated

    def plan(self, t: np.ndarray, n_runs: int) -> tuple[dict, list]:
        track = self.track
        ref = track(t)
        A, B = track.A, track.B
        c, ci = A.shape[0] // 2, track.controlled_index
        x = np.ascontiguousarray(ref.x)  # (K+1, n) [q*; qdot*], in rows
        # the controlled cart's reference acceleration: x*' = A x* + B u* (the flat reference obeys the model)
        xddot = x @ A[c + ci] + B[c + ci] * ref.u
        self._n, self._c, self._ci = n_runs, c, ci
        columns = {"x": x[:, :c], "xdot": x[:, c:], "xddot": xddot, "x_int": ref.q_int}
        return columns, list(zip(ref.x, ref.u, ref.q_int, strict=True))

    def force(self, ref_k, est):
        x_ref, u_ref, q_int_ref = ref_k
        if est is None:
            u = np.atleast_1d(np.asarray(u_ref, dtype=float))
        else:
            x_hat = np.column_stack([est[1], est[2]])  # [q; qdot], (n_runs, n)
            q_int = np.reshape(est[0], (self._n, -1))[:, self._ci]
            u = self.track.law(x_ref, u_ref, q_int_ref, x_hat, q_int)  # the loop silences overflow itself
            if self.gated:  # a run with no estimate used (eps "auto": NaN) gets the feed-forward alone
                none = np.isnan(x_hat).any(axis=1)
                if none.any():
                    u = np.where(none, u_ref, np.broadcast_to(u, none.shape))
        u = np.array(u, dtype=float).reshape(-1)
        u = u if u.size == self._n else np.full(self._n, u[0])
        return values(u) if self.scalar else u

    def config(self) -> dict:
        return {"K": self.track.K.tolist(), "k_I": self.track.k_I, "controlled": self._ci}


def pid_tracking(plant: Plant, sc: Scenario) -> PidTracking:
    """The scenario's PID on the one-cart ``plant`` (its m, c, k from the model)."""
    p = plant.params
    pid = PidController(p.mass, p.damping, p.stiffness, PidGains.from_poles(sc.poles), sc.law)
    return PidTracking(pid, sc.reference_trajectory(), gated=sc.estimator.max_std is not None)


def flat_tracking(plant: Plant, sc: Scenario) -> FlatControl:
    """The scenario's flat-output tracking of ``plant``'s linear model: its n + 1 poles at ``sc.poles[0]``."""
    system = plant.system
    poles = (sc.poles[0],) * (system.n + 1)
    track = FlatTracking(system.A, system.B, distance=sc.distance, duration=sc.move_duration, poles=poles)
    return FlatControl(track, plant.scalar, gated=sc.estimator.max_std is not None)


def make_controller(plant: Plant, sc: Scenario) -> LoopController:
    """The scenario's controller: the PID on a one-cart plant, flat-output tracking on a chain."""
    return pid_tracking(plant, sc) if plant.scalar else flat_tracking(plant, sc)
