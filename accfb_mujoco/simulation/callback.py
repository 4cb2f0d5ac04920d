"""The estimator and the controller in anyone's MuJoCo loop: :class:`ControlCallback`.

Install it as MuJoCo's control callback, and every ``mj_step`` of the model runs the closed loop::

    plant = load_plant("models/slider.xml")
    m, d = plant.model, plant.data
    plant.reset()                                 # the keyframe's initial state
    callback = ControlCallback(plant, Scenario())
    with callback.installed():                    # mujoco.set_mjcb_control, removed on exit
        while d.time < 2.0:
            mujoco.mj_step(m, d)
    print(callback.estimate.x)                    # the latest estimate of x in m

or, without the global callback, call it once per control period from your own loop (the offline
loop's order: the sample is read at the current state, then the force is held over the period)::

    for k in range(2001):
        callback.control(m, d)                    # read y_k, set d.ctrl to u_k
        mujoco.mj_step(m, d, nstep=callback.nstep)

MuJoCo's timing facts, and what the callback does about them (docs/live.md):

- MuJoCo calls the control callback before it computes the acceleration sensors, so the
  accelerometer in ``d.sensordata`` is stale there (the previous evaluation's). At a control
  instant the callback computes the sample itself: ``mj_forward`` on a scratch ``MjData`` holding
  the current state (``mj_getState`` / ``mj_setState``, ``mjSTATE_INTEGRATION``), with the force
  of the previous period still in ``ctrl``: what the offline loop reads.
- Under RK4 the callback runs four times per step, at the stage times t, t + h/2, t + h/2, t + h.
  It acts only at control instants (``d.time`` on the control grid) and only at a step's first
  stage: a call at t + h directly after one at t + h/2 is the fourth stage, whose state is an
  intermediate one, and is skipped. ``ctrl`` is left alone at the other stages, so the force is
  held over the whole control period.
- Euler, implicit and implicitfast call it once per step, at the step's start.

The run's clock is the controller's: its time 0 is ``d.time`` at the first control instant, and
the k-th sample is at k T (T the control period, a whole number of timesteps). Fed from a model at
the offline loop's initial state, its estimates and forces are the offline loop's
(tests/test_callback.py). The callback refuses in one line what it cannot honour: another
integrator (``mjINT_DISCRETE``), disabled actuation or sensors, a period that is not a whole
number of timesteps, a model with more than one run, time that goes back or skips a control
instant.

Run:  python scripts/live_viewer.py          # the slider in MuJoCo's viewer, the callback installed
"""

from __future__ import annotations

import contextlib
import math

import mujoco
import numpy as np

from ..numerics.live import LiveController
from .live import live_controller
from .plant import Plant
from .scenario import Scenario, control_steps

# the integrators whose callback calls the rule above was checked on (mujoco 4.0)
INTEGRATORS = {
    mujoco.mjtIntegrator.mjINT_EULER: 1,
    mujoco.mjtIntegrator.mjINT_IMPLICIT: 1,
    mujoco.mjtIntegrator.mjINT_IMPLICITFAST: 1,
    mujoco.mjtIntegrator.mjINT_RK4: 4,
}
_STATE = mujoco.mjtState.mjSTATE_INTEGRATION  # everything mj_forward reads


class ControlCallback:
    """The estimator and the controller of one run, as a MuJoCo control callback.

    Parameters
    ----------
    plant : Plant
        The model (one run: ``load_plant(path)``); the callback drives ``plant.model`` (or a
        model compiled from the same file) through any ``MjData`` of it: it reads the plant's
        accelerometers along the rail and drives its motor.
    scenario : Scenario
        The run's settings: the estimator, the control law and reference, and the control period
        (``control_period``, default the model's timestep). Its noise, bias and drop settings are
        not applied: the callback reads the model's own sensor.
    live : LiveController, optional
        The estimator and controller to run instead of ``live_controller(plant, scenario)``'s.

    Attributes
    ----------
    period : float
        The control period T in s.
    nstep : int
        Physics steps per control period.
    live : LiveController
        The core: ``live.estimate``, ``live.force``, ``live.k``, ``live.t`` (the run's clock).
    sample : float or numpy.ndarray
        The latest accelerometer sample in m/s^2 (a float for one accelerometer).
    """

    def __init__(self, plant: Plant, scenario: Scenario, live: LiveController | None = None) -> None:
        m = plant.model
        if plant.n_runs != 1:
            raise ValueError(f"{plant.path}: the callback drives one run; this plant holds {plant.n_runs}")
        integrator = mujoco.mjtIntegrator(m.opt.integrator)
        if integrator not in INTEGRATORS:
            known, name = (", ".join(i.name.removeprefix("mjINT_") for i in INTEGRATORS), integrator.name[6:])
            raise ValueError(f"{plant.path}: the callback supports the integrators {known}, not {name}")
        disabled = {"actuation": mujoco.mjtDisableBit.mjDSBL_ACTUATION, "sensors": mujoco.mjtDisableBit.mjDSBL_SENSOR}
        for what, flag in disabled.items():
            if m.opt.disableflags & flag:
                raise ValueError(f"{plant.path}: the model disables {what}: the callback cannot run")
        self.nstep, _, self.period = control_steps(scenario, plant.params.timestep)
        self.live = live_controller(plant, scenario) if live is None else live
        self._h = plant.params.timestep
        self._rk4 = integrator == mujoco.mjtIntegrator.mjINT_RK4
        # the plant's addresses (Plant._bind): each accelerometer's three axes, the rail's direction
        # in its frame, the motor and its force per unit of ctrl
        self._acc = [[int(a) for a in axes] for axes in plant._bacc[0]]
        self._dirs = [[float(c) for c in row] for row in plant._acc_dir]
        self._act = int(plant._bact[0])
        self._per_ctrl = float(plant._force_per_ctrl)
        self._one = len(self._acc) == 1
        self._model = m
        self._scratch: mujoco.MjData | None = None
        self._state = np.empty(mujoco.mj_stateSize(m, _STATE))
        self._t0: float | None = None  # d.time at the first control instant
        self._next = 0.0  # d.time of the next control instant
        self._last_call: float | None = None  # d.time at the previous call (RK4's stage rule)
        self._busy = False  # the callback's own mj_forward is running
        self.sample = math.nan

    # -- the two ways in -------------------------------------------------------------------

    def __call__(self, m: mujoco.MjModel, d: mujoco.MjData) -> None:
        """The control callback (``mujoco.set_mjcb_control(callback)``): acts at control instants."""
        if self._busy:  # the scratch's mj_forward calls the callback too
            return
        t, before = d.time, self._last_call
        self._last_call = t
        if not self._due(t):
            return
        if self._rk4 and before is not None and abs(t - 0.5 * self._h - before) < 0.25 * self._h:
            return  # RK4's fourth stage (at t + h, right after the stages at t + h/2): an intermediate state
        self._act_now(m, d, self._read_scratch(m, d))

    def control(self, m: mujoco.MjModel, d: mujoco.MjData) -> float:
        """Act from the user's own loop, once per control period, before stepping: ``mj_forward`` at
        the current state (the previous force still acting), the sample, ``d.ctrl`` set to the
        force to hold. Returns it in N. At a time that is no control instant (or one already acted
        at) it changes nothing and returns the held force."""
        if self._due(d.time):
            self._busy = True  # an installed callback stays out of this mj_forward
            try:
                mujoco.mj_forward(m, d)
            finally:
                self._busy = False
            self._act_now(m, d, self._read(d.sensordata))
        return self.live.force

    def install(self) -> None:
        """Install as MuJoCo's control callback (process-global). Refused if another is installed."""
        current = mujoco.get_mjcb_control()
        if current is not None and current is not self:
            raise ValueError("another MuJoCo control callback is installed: remove it first")
        mujoco.set_mjcb_control(self)

    def uninstall(self) -> None:
        """Remove the control callback, if it is this one."""
        if mujoco.get_mjcb_control() is self:
            mujoco.set_mjcb_control(None)

    @contextlib.contextmanager
    def installed(self):
        """``with callback.installed(): ...``: installed inside the block, removed however it ends."""
        self.install()
        try:
            yield self
        finally:
            self.uninstall()

    # -- what the live core holds ---------------------------------------------------------

    @property
    def estimate(self):
        """The latest estimate (None before eps): see :attr:`LiveController.estimate`."""
        return self.live.estimate

    @property
    def std(self):
        """The standard deviation of the latest estimate, with ``Scenario(noise_std=sigma)`` (the
        accelerometer's noise in m/s^2); None without it: see :attr:`LiveController.std`."""
        return self.live.std

    @property
    def force(self) -> float:
        """The force in N held until the next control instant."""
        return self.live.force

    # -- inside ----------------------------------------------------------------------------

    def _due(self, t: float) -> bool:
        """Whether d.time ``t`` is the next control instant; a missed one, or a time before the
        latest, is refused."""
        if self._t0 is None:
            return True
        tol = 0.25 * self._h  # the stages are h/2 apart: a quarter step tells them apart
        if t > self._next + tol:
            raise ValueError(
                f"data.time {t:g} s is past the control instant at {self._next:g} s, which was missed "
                f"(the callback acts every {self.period:g} s, on the model's timestep {self._h:g} s)"
            )
        if t < self._next - self.period - tol:
            raise ValueError(
                f"data.time went back to {t:g} s, before the latest control instant at "
                f"{self._next - self.period:g} s: a new run needs a new ControlCallback"
            )
        return t >= self._next - tol

    def _act_now(self, m: mujoco.MjModel, d: mujoco.MjData, y) -> None:
        if self._t0 is None:
            self._t0 = d.time
        k = self.live.k
        self.sample = y
        u = self.live.step(k * self.period, y)  # the run's clock: k T, the offline loop's grid
        d.ctrl[self._act] = u / self._per_ctrl
        self._next = self._t0 + (k + 1) * self.period

    def _read_scratch(self, m: mujoco.MjModel, d: mujoco.MjData):
        """The accelerometer(s) at d's current state with its ctrl (the previous force): mj_forward
        on a scratch copy of the state, since d's own acceleration sensors are not computed yet."""
        if self._scratch is None:
            self._scratch = mujoco.MjData(m)
        s = self._scratch
        mujoco.mj_getState(m, d, self._state, _STATE)
        mujoco.mj_setState(m, s, self._state, _STATE)
        self._busy = True
        try:
            mujoco.mj_forward(m, s)
        finally:
            self._busy = False
        return self._read(s.sensordata)

    def _read(self, sensordata: np.ndarray):
        """Each accelerometer along the rail, (a_0 d_0 + a_1 d_1) + a_2 d_2 (the plant's reading, in its order)."""
        out = []
        for (i0, i1, i2), (d0, d1, d2) in zip(self._acc, self._dirs, strict=True):
            out.append((float(sensordata[i0]) * d0 + float(sensordata[i1]) * d1) + float(sensordata[i2]) * d2)
        return out[0] if self._one else np.array(out)
