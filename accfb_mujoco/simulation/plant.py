"""The MuJoCo plant: a slider on a spring and damper, read from an MJCF file.

The MJCF file is the single source of the plant's parameters. :func:`load_plant` compiles it,
checks that it is the linear plant the estimator assumes, and reads m, c, k, the timestep and
the initial state (keyframe ``initial``) from the compiled model.

Run:  python -c "from accfb_mujoco.simulation.plant import load_plant; print(load_plant().params)"
"""

from __future__ import annotations

import functools
import os
import stat
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from ..model_files import default_model_file
from . import messages

KEYFRAME = "initial"
MAX_VALUE = mujoco.mjMAXVAL  # MuJoCo's bound on a sane value (1e10): beyond it, it resets the state
MIN_TIMESTEP = mujoco.mjMINVAL  # s: MuJoCo's smallest meaningful value (1e-15)
TIMESTEP_RESOLUTION = 0.1  # the timestep times the plant's fastest rate |s| may be at most this
CONDITION_RATIO_WARN = 100.0  # warn when cond P(t*) exceeds the shipped plant's by this factor
_VEL = int(mujoco.mjtStage.mjSTAGE_VEL)  # an int: MuJoCo's binding converts an enum at every call


class ModelError(ValueError):
    """The model file is missing, does not parse, or is not the plant the estimator assumes."""


def default_model_path() -> Path:
    """The shipped ``slider.xml`` (see :mod:`accfb_mujoco.model_files`)."""
    return default_model_file()


@dataclass(frozen=True)
class SceneGeometry:
    """What a 3D view of the slider draws, read from the compiled model (m, world frame).

    ``cart_half_size`` are the half extents of the sliding body's first geom (its bounding box),
    ``cart_offset`` that geom's centre at x = 0. ``rail_start`` and ``rail_end`` are the ends of
    the rail, the world's capsule or cylinder geom along the slide axis (None if the model has
    none); the spring is drawn from the rail's start, the wall.
    """

    cart_half_size: tuple[float, float, float]
    cart_offset: tuple[float, float, float]
    rail_start: tuple[float, float, float] | None
    rail_end: tuple[float, float, float] | None
    rail_radius: float | None


_LINE_GEOMS = (int(mujoco.mjtGeom.mjGEOM_CAPSULE), int(mujoco.mjtGeom.mjGEOM_CYLINDER))


def scene_geometry(m: mujoco.MjModel, d: mujoco.MjData, joint: int, x: float) -> SceneGeometry | None:
    """The :class:`SceneGeometry` of the slider on ``joint``, with ``d`` at position ``x`` after mj_forward."""
    body = int(m.jnt_bodyid[joint])
    axis = d.xaxis[joint].copy()
    geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == body]
    if not geoms:
        return None
    g = geoms[0]
    offset = d.geom_xpos[g] - x * axis
    rails = []
    for r in range(m.ngeom):
        if m.geom_bodyid[r] != 0 or int(m.geom_type[r]) not in _LINE_GEOMS:
            continue
        direction = d.geom_xmat[r].reshape(3, 3)[:, 2]
        if abs(float(np.dot(direction, axis))) > 1 - 1e-9:
            rails.append((r, direction))
    start = end = radius = None
    if rails:
        r, direction = rails[0]
        ends = [d.geom_xpos[r] - direction * m.geom_size[r, 1], d.geom_xpos[r] + direction * m.geom_size[r, 1]]
        ends.sort(key=lambda e: float(np.dot(e, axis)))
        start, end = (tuple(float(v) for v in e) for e in ends)
        radius = float(m.geom_size[r, 0])
    return SceneGeometry(
        cart_half_size=tuple(float(v) for v in m.geom_aabb[g, 3:]),
        cart_offset=tuple(float(v) for v in offset),
        rail_start=start,
        rail_end=end,
        rail_radius=radius,
    )


@dataclass(frozen=True)
class PlantParams:
    """Parameters read from the compiled model (SI units).

    mass in kg (with armature), damping c in N*s/m, stiffness k in N/m, timestep in s,
    x0 in m and xdot0 in m/s from the keyframe, integrator as MuJoCo names it, and what a 3D
    view draws (:class:`SceneGeometry`, of the first slider).
    """

    model_path: str
    mass: float
    damping: float
    stiffness: float
    timestep: float
    x0: float
    xdot0: float
    integrator: str
    geometry: SceneGeometry | None = None

    @property
    def a(self) -> float:
        """a = -c/m in 1/s."""
        return -self.damping / self.mass

    @property
    def b(self) -> float:
        """b = -k/m in 1/s^2."""
        return -self.stiffness / self.mass


def _one(ids: list[int], what: str, path: str) -> int:
    if len(ids) != 1:
        found = "none" if not ids else f"{len(ids)}"
        raise ModelError(f"{path}: the model needs exactly one {what}, found {found}")
    return ids[0]


class SliderPlant:
    """A compiled model of one or more identical sliders and its data, addresses resolved once.

    Use :meth:`reset`, then per control step :meth:`sense` (which runs ``mj_forward``) and
    :meth:`step`. The force command is held over the ``nstep`` physics steps of :meth:`step`:
    a zero-order hold. With N sliders (see :func:`load_plant`), every array has shape (N,),
    slider k in the order of its slide joint.
    """

    def __init__(self, model: mujoco.MjModel, path: str) -> None:
        m = self.model = model
        self.data = mujoco.MjData(m)
        S, J = mujoco.mjtSensor, mujoco.mjtJoint

        joints = [j for j in range(m.njnt) if m.jnt_type[j] == J.mjJNT_SLIDE]
        if not joints:
            raise ModelError(f"{path}: the model needs a slide joint, found none")
        if m.nv != len(joints) or m.njnt != len(joints):
            raise ModelError(f"{path}: every degree of freedom must be a slider's slide joint")
        self.n_sliders = len(joints)
        _check_forces(m, joints, path)
        # Pair each slide joint with its motor, accelerometer and truth sensors, once.
        motors_of: dict[int, list[int]] = {}
        for i in range(m.nu):
            if (
                m.actuator_trntype[i] == mujoco.mjtTrn.mjTRN_JOINT
                and m.actuator_dyntype[i] == mujoco.mjtDyn.mjDYN_NONE
                and m.actuator_gaintype[i] == mujoco.mjtGain.mjGAIN_FIXED
                and m.actuator_biastype[i] == mujoco.mjtBias.mjBIAS_NONE
            ):
                motors_of.setdefault(int(m.actuator_trnid[i, 0]), []).append(i)
        accels_of: dict[int, list[int]] = {}
        truth_of: dict[tuple[int, int], int] = {}
        for i in range(m.nsensor):
            kind, obj = int(m.sensor_type[i]), int(m.sensor_objid[i])
            if kind == S.mjSENS_ACCELEROMETER:
                accels_of.setdefault(int(m.site_bodyid[obj]), []).append(i)
            elif kind in (S.mjSENS_JOINTPOS, S.mjSENS_JOINTVEL):
                truth_of.setdefault((kind, obj), int(m.sensor_adr[i]))
        qadr, vadr, acts, accs, xs, xdots, dirs = [], [], [], [], [], [], []
        for jnt in joints:
            q, v = int(m.jnt_qposadr[jnt]), int(m.jnt_dofadr[jnt])
            if m.jnt_limited[jnt] or m.dof_frictionloss[v] > 0:
                raise ModelError(f"{path}: the slide joint must have no limits and no friction loss")
            if m.qpos_spring[q] != 0:
                raise ModelError(f"{path}: the slide joint's springref must be 0 m")
            act = _one(motors_of.get(jnt, []), "motor actuator on the slide joint", path)
            if m.actuator_ctrllimited[act] or m.actuator_forcelimited[act]:
                raise ModelError(f"{path}: the motor must have no control or force limit")
            accels = accels_of.get(int(m.jnt_bodyid[jnt]), [])
            if not accels and accels_of:
                raise ModelError(f"{path}: the accelerometer's site must be on the sliding body")
            acc = _one(accels, "accelerometer sensor", path)
            qadr.append(q)
            vadr.append(v)
            acts.append(act)
            accs.append(int(m.sensor_adr[acc]))
            xs.append(truth_of.get((S.mjSENS_JOINTPOS, jnt)))
            xdots.append(truth_of.get((S.mjSENS_JOINTVEL, jnt)))
            dirs.append((jnt, int(m.sensor_objid[acc])))
        self._qadr, self._vadr, self._act = np.array(qadr), np.array(vadr), np.array(acts)
        self._acc_adr = np.array(accs)[:, None] + np.arange(3)  # (N, 3)
        # truth from the position and velocity sensors where the model has them
        self._x_adr = np.array(xs) if None not in xs else None
        self._xdot_adr = np.array(xdots) if None not in xdots else None

        gear = m.actuator_gear[self._act, 0] * m.actuator_gainprm[self._act, 0]  # joint force per ctrl
        if np.any(gear == 0):
            raise ModelError(f"{path}: the motor's gear times gain is 0: it applies no force")
        self._force_per_ctrl = gear

        key = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, KEYFRAME)
        if key < 0:
            raise ModelError(f"{path}: the model has no keyframe named '{KEYFRAME}' for the initial state")
        x0, xdot0 = float(m.key_qpos[key, qadr[0]]), float(m.key_qvel[key, vadr[0]])
        if not (np.isfinite(m.opt.timestep) and m.opt.timestep >= MIN_TIMESTEP):
            raise ModelError(
                f"{path}: the timestep must be a finite time >= {MIN_TIMESTEP:g} s, got {m.opt.timestep:g} s"
            )
        mujoco.mj_resetData(m, self.data)  # at qpos0: a slide joint's mass and axes do not depend on x
        mujoco.mj_forward(m, self.data)
        d = self.data
        # The accelerometer reads in its site's frame; project onto the rail's direction there.
        self._acc_dir = np.zeros((self.n_sliders, 3))
        for k, (jnt, site) in enumerate(dirs):
            axis = d.xaxis[jnt].copy()
            if abs(float(np.dot(m.opt.gravity, axis))) > 1e-12:
                raise ModelError(f"{path}: the rail must be horizontal (gravity has a component along it)")
            self._acc_dir[k] = d.site_xmat[site].reshape(3, 3).T @ axis
        self._bind_arrays()
        mass = d.M[m.dof_Madr[self._vadr]]  # the mass matrix is diagonal: independent sliders
        damping, stiffness = m.dof_damping[self._vadr], m.jnt_stiffness[np.array(joints)]
        for name, values in (("mass", mass), ("damping", damping), ("stiffness", stiffness)):
            if np.ptp(values) != 0:
                raise ModelError(f"{path}: the sliders differ in {name}")
        self.params = PlantParams(
            model_path=path,
            mass=float(mass[0]),
            damping=float(damping[0]),
            stiffness=float(stiffness[0]),
            timestep=float(m.opt.timestep),
            x0=x0,
            xdot0=xdot0,
            integrator=mujoco.mjtIntegrator(m.opt.integrator).name.removeprefix("mjINT_"),
            geometry=scene_geometry(m, d, joints[0], float(d.qpos[qadr[0]])),  # d is at qpos0 here
        )
        if not self.params.mass > 0:
            raise ModelError(f"{path}: the sliding body has no mass")
        p = self.params
        rate = fastest_rate(p.a, p.b)
        if rate * p.timestep > TIMESTEP_RESOLUTION:
            raise ModelError(
                f"{path}: the timestep {p.timestep:g} s is too large for the plant: its fastest mode "
                f"(|s| = {rate:.3g} 1/s) needs a timestep of at most {TIMESTEP_RESOLUTION / rate:.3g} s"
            )
        problem = initial_state_problem(p, x0, xdot0)
        if problem:
            raise ModelError(f"{path}: keyframe '{KEYFRAME}': {problem}")

    def _bind_arrays(self) -> None:
        """Views of MjData's arrays and the addresses of each slider's values, made once.

        MjData's arrays never move, so the views stay valid; each binding attribute access from
        Python would otherwise build a new array object per step.
        """
        d = self.data
        self._sensordata, self._qpos, self._qvel, self._ctrl = d.sensordata, d.qpos, d.qvel, d.ctrl
        self._sensed = False  # sense() has just run mj_forward at the current state
        # the step without the stages sense() computed (see step()); plain mj_step for anything else
        m = self.model
        plain = m.opt.integrator != mujoco.mjtIntegrator.mjINT_RK4 or m.opt.enableflags != 0
        self._rk4_after_sense = not plain
        # The rail's direction in the accelerometer's frame, when it is one of the frame's axes
        # (the usual model): y is that axis' reading, the projection's other terms being zeros.
        unit = np.abs(self._acc_dir) == 1.0
        self._acc_axis = None
        if (unit.sum(axis=1) == 1).all() and ((self._acc_dir == 0.0) | unit).all():
            self._acc_axis = self._acc_adr[unit]  # the address of that axis, per slider
            self._acc_sign = self._acc_dir[unit]
        if self.n_sliders == 1:  # plain floats for one slider: addresses as ints, values through memoryviews
            self._views = tuple(memoryview(a) for a in (d.sensordata, d.qpos, d.qvel, d.ctrl, d.qacc))
            axis = None if self._acc_axis is None else (int(self._acc_axis[0]), float(self._acc_sign[0]))
            self._one = (
                [int(i) for i in self._acc_adr[0]] if axis is None else axis,
                [float(c) for c in self._acc_dir[0]],
                None if self._x_adr is None else int(self._x_adr[0]),
                None if self._xdot_adr is None else int(self._xdot_adr[0]),
                int(self._qadr[0]),
                int(self._vadr[0]),
                int(self._act[0]),
                float(self._force_per_ctrl[0]),
            )
            # read() and step() of one slider: closures over the addresses and views, which a
            # closed-loop step calls once each (attribute lookups would be a tenth of their cost)
            self.read, self.step = self._one_slider_calls()

    def _one_slider_calls(self):
        """:meth:`read` and :meth:`step` of one slider, on plain floats (the same operations)."""
        m, d = self.model, self.data
        forward, forward_skip, check_acc = mujoco.mj_forward, mujoco.mj_forwardSkip, mujoco.mj_checkAcc
        runge_kutta, mj_step = mujoco.mj_RungeKutta, mujoco.mj_step
        acc, (d0, d1, d2), ix, iv, iq, idof, act, per_ctrl = self._one
        s, qpos, qvel, ctrl, qacc = self._views
        x_from, ix = (s, ix) if ix is not None else (qpos, iq)
        xdot_from, iv = (s, iv) if iv is not None else (qvel, idof)
        rk4_after_sense = self._rk4_after_sense
        on_axis = len(acc) == 2  # the rail along one of the accelerometer's axes: (address, sign)
        a0, a1, a2 = (acc[0], acc[1], None) if on_axis else acc
        generic_step = functools.partial(SliderPlant.step, self)  # forces as an array
        ndarray, vel, top = np.ndarray, _VEL, MAX_VALUE

        def read():
            forward(m, d)
            # mj_step's checks of qpos and qvel (NaN or beyond MuJoCo's bound), tested here rather
            # than by two more calls per step: when they would reset the state, let them
            if not (-top < qpos[iq] < top and -top < qvel[idof] < top):  # |q| < top: False for NaN too
                self._reset_bad_state()
            self._sensed = True
            y = s[a0] * a1 if on_axis else (s[a0] * d0 + s[a1] * d1) + s[a2] * d2
            return y, x_from[ix], xdot_from[iv]

        def step(u, nstep):
            if isinstance(u, ndarray):
                return generic_step(u, nstep)
            ctrl[act] = u / per_ctrl
            if self._sensed and rk4_after_sense:
                forward_skip(m, d, vel, 1)  # skip the sensors
                if not -top < qacc[0] < top:  # qacc is sane, as mj_checkAcc tests (False for NaN too)
                    check_acc(m, d)
                runge_kutta(m, d, 4)
                nstep -= 1
            self._sensed = False
            if nstep > 0:
                mj_step(m, d, nstep=nstep)

        read.__doc__, step.__doc__ = self.read.__doc__, self.step.__doc__
        return read, step

    def reset(self, x0: float, xdot0: float) -> None:
        """Reset every slider to x(0) in m and xdot(0) in m/s, with no force."""
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self._qadr] = x0
        self.data.qvel[self._vadr] = xdot0
        self._sensed = False

    def sense(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Run ``mj_forward`` at the current state with the force still held; return
        (accelerometer along the rail in m/s^2, true x in m, true xdot in m/s), each (N,).

        A state that ``mj_step`` would refuse (``mj_checkPos``, ``mj_checkVel``: NaN or beyond
        MuJoCo's bound, reset with a warning) is reset here, so that the reading is taken at the
        state the next step integrates from.
        """
        y, x, xdot = self.read()
        return np.atleast_1d(y), np.atleast_1d(x), np.atleast_1d(xdot)

    def read(self):
        """:meth:`sense` with per-run values: arrays (N,), the path of N > 1 sliders.

        A plant of one slider replaces this method on its instance by a closure that reads its few
        sensor values as Python floats (:meth:`_one_slider_calls`): numpy's per-call cost would be
        most of the work. Both compute y = (a_0 d_0 + a_1 d_1) +
        a_2 d_2, the accelerometer's three axes a projected on the rail's direction d, in that
        order: the same bits. When d is one of the accelerometer's axes (+-1 there, 0 elsewhere),
        y is that axis' reading times +-1: the same value, the other terms being zeros.
        """
        m, d = self.model, self.data
        mujoco.mj_checkPos(m, d)  # mj_step's checks, before the forward pass as there
        mujoco.mj_checkVel(m, d)
        mujoco.mj_forward(m, d)
        self._sensed = True
        s = self._sensordata
        if self._acc_axis is not None:
            y = s[self._acc_axis] * self._acc_sign
        else:
            a, c = self._acc_adr, self._acc_dir
            y = (s[a[:, 0]] * c[:, 0] + s[a[:, 1]] * c[:, 1]) + s[a[:, 2]] * c[:, 2]
        x = s[self._x_adr] if self._x_adr is not None else self._qpos[self._qadr]
        xdot = s[self._xdot_adr] if self._xdot_adr is not None else self._qvel[self._vadr]
        return y, x, xdot

    def _reset_bad_state(self) -> None:
        """What mj_step's checks would reset (with their warnings): let them, and compute again."""
        m, d = self.model, self.data
        mujoco.mj_checkPos(m, d)
        mujoco.mj_checkVel(m, d)
        mujoco.mj_forward(m, d)

    def step(self, u, nstep: int) -> None:
        """Apply the forces u in N (one per slider: an array, or a float for one slider) and hold
        them over ``nstep`` physics steps.

        Right after :meth:`sense`, the first step does not recompute what sense's ``mj_forward``
        already did at this state: its position and velocity stages, which the force does not
        enter, and the sensors. It runs the rest of ``mj_step`` (actuation and acceleration with
        the new force, ``mj_checkAcc``, the RK4 integrator): the same trajectory, bit for bit
        (tests/test_plant.py), and sense + step then cost about one ``mj_step``, not 1.4 of them.
        The one difference: ``d.sensordata`` keeps sense's reading, where ``mj_step`` would leave
        its first stage's (read sensors with :meth:`sense`). Other integrators, and models with
        optional engine features enabled, take plain ``mj_step``.
        """
        m, d = self.model, self.data
        self._ctrl[self._act] = u / self._force_per_ctrl
        if self._sensed and self._rk4_after_sense:
            mujoco.mj_forwardSkip(m, d, _VEL, 1)  # skip the sensors
            mujoco.mj_checkAcc(m, d)
            mujoco.mj_RungeKutta(m, d, 4)
            nstep -= 1
        self._sensed = False
        if nstep > 0:
            mujoco.mj_step(m, d, nstep=nstep)


@dataclass(frozen=True)
class Conditioning:
    """cond P(t) at the supplying window's typical age ``age`` (s), for a plant and the shipped one.

    ``warning`` is a sentence saying why and how bad when ``ratio`` = cond / reference exceeds
    ``CONDITION_RATIO_WARN``, else None.
    """

    equations: str
    age: float
    cond: float
    reference: float
    ratio: float
    warning: str | None


def supplying_age(eps: float, t_max: float, windows: int, duration: float) -> float:
    """The typical age in s of the window that supplies the estimate: the middle of its span.

    With N >= 2 staggered windows the oldest supplies, aged from t_max (1 - 1/N) to t_max; with
    one window, every age from eps to t_max. A run shorter than that never gets older than its length.
    """
    age = t_max * (1 - 0.5 / windows) if windows > 1 else 0.5 * (eps + t_max)
    return min(age, duration)


@functools.lru_cache(maxsize=1)
def _reference_params() -> PlantParams:
    return load_plant().params


def conditioning(params: PlantParams, scenario) -> Conditioning:
    """The conditioning criterion of a run: cond P(t*) for ``params`` against the shipped plant.

    ``scenario`` gives the equation set (by name), eps, t_max, windows and duration. P(t) is the
    matrix each window inverts; the estimate's sensitivity to noise and rounding in its moments
    grows with cond P. The shipped plant (m = 1 kg, c = 2 N*s/m, k = 4 N/m), at the same equation
    set and age, is the reference: a ratio of 100 or more means x̂ is roughly that much more
    sensitive to the same noise.
    """
    from ..numerics.equations import EQUATION_SETS, condition_numbers  # numpy only
    from ..numerics.general_slider import GENERAL

    age = supplying_age(scenario.eps, scenario.t_max, scenario.windows, scenario.duration)
    ref = _reference_params()
    with np.errstate(all="ignore"):
        if scenario.equations == GENERAL:
            name = f"the {GENERAL} estimator"
            cond, base = (_general_cond(q, scenario, age) for q in (params, ref))
        else:
            eq = EQUATION_SETS[scenario.equations]
            name = f"the {eq.name} set"
            cond = float(condition_numbers(eq, np.array([age]), params.a, params.b)[0])
            base = float(condition_numbers(eq, np.array([age]), ref.a, ref.b)[0])
    ratio = cond / base if np.isfinite(cond) else float("inf")
    warning = None
    if not ratio <= CONDITION_RATIO_WARN:
        warning = (
            f"the plant (m = {params.mass:g} kg, c = {params.damping:g} N*s/m, k = {params.stiffness:g} N/m) is "
            f"nearly unobservable from acceleration with {name}: cond P(t) = {cond:.1e} at window age "
            f"{age:.3g} s, {ratio:.1e} times the shipped plant's {base:.1e}; noise and rounding in the estimates "
            "grow by up to that factor (the loop may diverge)"
        )
    return Conditioning(scenario.equations, age, cond, base, ratio, warning)


def _general_cond(params: PlantParams, scenario, age: float) -> float:
    """cond P at ``age`` s of the general estimator on the slider ``params`` (its period: the scenario's)."""
    from ..numerics.general_estimator import condition_number
    from ..numerics.general_slider import slider_system

    h = scenario.control_period or params.timestep
    sys = slider_system(params.mass, params.damping, params.stiffness)
    return condition_number(sys, scenario.general_config(), h, age)


def fastest_rate(a: float, b: float) -> float:
    """The largest |s| in 1/s over the roots of s^2 - a s - b (the plant's modes), > 0 when b < 0."""
    return float(np.max(np.abs(np.roots([1.0, -a, -b]))))


def initial_state_problem(params: PlantParams, x0: float, xdot0: float) -> str | None:
    """Why MuJoCo could not start from x0 in m, xdot0 in m/s (it resets a state past ``MAX_VALUE``), or None."""
    for name, value, unit in (("x0", x0, "m"), ("xdot0", xdot0, "m/s")):
        if not (np.isfinite(value) and abs(value) <= MAX_VALUE):
            return f"{name} must be a finite value of at most {MAX_VALUE:g} {unit} in magnitude, got {value:g} {unit}"
    accel = params.b * x0 + params.a * xdot0
    if not abs(accel) <= MAX_VALUE:
        return (
            f"the initial state x0 = {x0:g} m, xdot0 = {xdot0:g} m/s gives an acceleration of {accel:.3g} m/s^2, "
            f"past MuJoCo's bound of {MAX_VALUE:g}: it would reset the state"
        )
    return None


def _check_forces(m: mujoco.MjModel, joints: list[int], path: str) -> None:
    """Refuse forces and constraints the estimator's model m xddot + c xdot + k x = u does not have."""
    o = m.opt
    if o.viscosity != 0 or o.density != 0 or np.any(o.wind != 0):
        raise ModelError(
            f"{path}: the model has fluid forces (viscosity {o.viscosity:g}, density {o.density:g}, "
            f"wind {' '.join(f'{w:g}' for w in o.wind)} m/s) that the estimator ignores: set them to 0"
        )
    if m.neq or m.ntendon:
        raise ModelError(f"{path}: the model has equality constraints or tendons, which the estimator ignores")
    if m.npair:
        raise ModelError(f"{path}: the model has explicit contact pairs, which the estimator ignores")
    if not o.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT:
        sliding = {int(m.jnt_bodyid[j]) for j in joints}
        body, ct, ca = m.geom_bodyid, m.geom_contype, m.geom_conaffinity
        for g in range(m.ngeom):
            if body[g] not in sliding or not (ct[g] or ca[g]):
                continue
            for h in range(m.ngeom):
                if body[h] != body[g] and (ct[g] & ca[h] or ct[h] & ca[g]):
                    raise ModelError(
                        f"{path}: geom {g} of a sliding body can touch geom {h}: contacts are forces the "
                        "estimator ignores (set contype and conaffinity to 0, or disable contacts)"
                    )
    for i in range(m.nu):
        motor = (
            m.actuator_trntype[i] == mujoco.mjtTrn.mjTRN_JOINT
            and m.actuator_dyntype[i] == mujoco.mjtDyn.mjDYN_NONE
            and m.actuator_gaintype[i] == mujoco.mjtGain.mjGAIN_FIXED
            and m.actuator_biastype[i] == mujoco.mjtBias.mjBIAS_NONE
        )
        if not motor:
            raise ModelError(
                f"{path}: actuator {i} is not a plain motor on a joint (it has dynamics, a bias or a "
                "non-fixed gain): its force is not the commanded u the estimator assumes"
            )
    for i in range(m.nsensor):
        if m.sensor_type[i] == mujoco.mjtSensor.mjSENS_ACCELEROMETER and m.sensor_cutoff[i] > 0:
            raise ModelError(f"{path}: the accelerometer has a cutoff of {m.sensor_cutoff[i]:g}: it would clip y")
    check_engine_terms(m, path, "slider", "the estimator")


def check_model_files(path: str, _seen: frozenset = frozenset()) -> None:
    """Refuse a model path, or a file it includes, that MuJoCo could not read or would hang on.

    The path must name a readable regular file (not a directory, FIFO or device) whose name the
    file system accepts and that MuJoCo can be given (valid UTF-8); the same holds for every file
    the MJCF names in an ``<include>`` or asset, which are checked before MuJoCo opens any of them.
    """
    if not _seen:
        _check_file(path, "model file")
    real = os.path.realpath(path)
    if real in _seen:
        raise ModelError(f"{path}: an <include> includes itself, directly or through other files")
    _seen = _seen | {real}
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError, ValueError):
        return  # MuJoCo's parser gives the clearer message
    folder = os.path.dirname(path)
    compiler = root.find("compiler")
    dirs = [folder]
    if compiler is not None:
        for attr in ("assetdir", "meshdir", "texturedir"):
            if compiler.get(attr):
                dirs.append(os.path.join(folder, compiler.get(attr)))
    for element in root.iter():
        for attr, value in element.attrib.items():
            if not attr.startswith("file") or not value:
                continue
            places = [folder] if element.tag == "include" else dirs
            for place in places:
                candidate = os.path.join(place, value)
                if os.path.lexists(candidate):
                    _check_file(candidate, f"{path}: the file of <{element.tag} {attr}>")
                    if element.tag == "include":
                        check_model_files(candidate, _seen)
                    break


def _check_file(path: str, what: str) -> None:
    try:
        path.encode("utf-8")
    except UnicodeEncodeError:
        raise ModelError(f"{what} path is not valid UTF-8, which MuJoCo needs: {path!r}") from None
    try:
        info = os.stat(path)
    except FileNotFoundError:
        raise ModelError(f"{what} not found: {path}") from None
    except OSError as exc:
        raise ModelError(f"{what} cannot be used: {path}: {exc.strerror or exc}") from None
    if stat.S_ISDIR(info.st_mode):
        raise ModelError(f"{what} is a directory, not an MJCF file: {path}")
    if not stat.S_ISREG(info.st_mode):
        raise ModelError(f"{what} is not a regular file (a FIFO, socket or device): {path}")
    try:
        with open(path, "rb"):
            pass
    except OSError as exc:
        raise ModelError(f"{what} cannot be read: {path}: {exc.strerror or exc}") from None


def _compile(path: str, spec_or_none=None) -> mujoco.MjModel:
    try:
        if spec_or_none is None:
            return mujoco.MjModel.from_xml_path(path)
        return spec_or_none.compile()
    except Exception as exc:  # MuJoCo raises ValueError with the parser's message
        text = " ".join(str(exc).split())  # MuJoCo's message, on one line
        first = (text[:200] + "…" if len(text) > 200 else text) or type(exc).__name__
        raise ModelError(f"{path}: cannot compile the model: {first}") from None


def replicate(path: str, n: int) -> mujoco.MjSpec:
    """An MjSpec holding ``n`` independent copies of the slider of the MJCF file at ``path``.

    The first copy is the file itself; the others are its sliding bodies (with their actuators
    and sensors, without the world's static geometry, lights or keyframes), attached side by
    side in blocks of 1, 2, 4, ... copies, so that building 1000 copies takes a fraction of a
    second rather than the minutes of a thousand attachments to one growing spec.
    """
    if n < 1:
        raise ValueError(f"need at least one slider, got {n}")
    parent = mujoco.MjSpec.from_file(path)
    parent.copy_during_attach = True
    block = mujoco.MjSpec.from_file(path)
    for key in list(block.keys):
        block.delete(key)
    for element in list(block.worldbody.geoms) + list(block.worldbody.lights):
        block.delete(element)
    blocks, size, level = [], 1, 0
    while size <= n - 1:
        blocks.append((block, size))
        bigger = block.copy()
        bigger.copy_during_attach = True
        bigger.attach(block, prefix=f"d{level}_", frame=bigger.worldbody.add_frame(pos=[0, 0.3 * size, 0]))
        block, size, level = bigger, 2 * size, level + 1
    remaining, offset = n - 1, 1
    for i, (b, s) in reversed(list(enumerate(blocks))):
        if remaining >= s:
            parent.attach(b, prefix=f"b{i}_", frame=parent.worldbody.add_frame(pos=[0, 0.3 * offset, 0]))
            remaining, offset = remaining - s, offset + s
    return parent


def load_plant(path: str | os.PathLike | None = None, n_sliders: int = 1) -> SliderPlant:
    """Compile the MJCF file at ``path`` (default: the shipped slider) and check it.

    With ``n_sliders`` > 1 the model holds that many independent copies (see :func:`replicate`),
    stepped together by one ``mj_step``.
    """
    path = os.fsdecode(default_model_path() if path is None else path)
    check_model_files(path)
    with messages.held():  # a refused model gets its one error line, not MuJoCo's remarks too
        plant = SliderPlant(_compile(path), path)
        if plant.n_sliders != 1:
            raise ModelError(f"{path}: the model must hold one slider, found {plant.n_sliders}")
        if plant.params.stiffness == 0:
            raise ModelError(
                f"{path}: the slide joint has no spring (stiffness k = 0): position is then "
                "unobservable from acceleration, so the estimator cannot work"
            )
    if n_sliders == 1:
        return plant
    return SliderPlant(_compile(path, replicate(path, n_sliders)), path)


def check_engine_terms(m: mujoco.MjModel, path: str, body: str, model: str) -> None:
    """Refuse MuJoCo options and terms beyond a linear mechanism: disabled springs, dampers, actuation
    or sensors, sleeping bodies, a disabled motor group, nonlinear joint or actuator terms, delays,
    plugins. ``body`` names what slides ("slider", "cart"), ``model`` what would ignore the term."""
    o = m.opt
    D, E = mujoco.mjtDisableBit, mujoco.mjtEnableBit
    for bit, what in (
        (D.mjDSBL_SPRING, "springs"),
        (D.mjDSBL_DAMPER, "dampers"),
        (D.mjDSBL_ACTUATION, "actuation"),
        (D.mjDSBL_SENSOR, "sensors"),
    ):
        if o.disableflags & bit:
            raise ModelError(f"{path}: the model disables {what}, which {model} assumes")
    if o.enableflags & E.mjENBL_SLEEP:
        raise ModelError(f"{path}: the model lets bodies sleep: a resting {body} would stop being simulated")
    groups = np.clip(m.actuator_group, 0, 30).astype(np.int64)
    if m.nu and np.any(int(o.disableactuator) & (1 << groups)):
        raise ModelError(f"{path}: the model disables the motor's actuator group")
    extra = {  # MuJoCo's terms beyond a linear mechanism, each 0 in a plant the estimators model
        "nonlinear damping (dampingpoly)": m.dof_dampingpoly,
        "nonlinear stiffness (stiffnesspoly)": m.jnt_stiffnesspoly,
        "a plastic spring (springyield)": m.jnt_springyield,
        "actuator delay": m.actuator_delay,
        "actuator damping": m.actuator_damping,
        "actuator armature": m.actuator_armature,
        "actuator dampingpoly": m.actuator_dampingpoly,
        "a joint actuator force limit": m.jnt_actfrclimited,
        "sensor delay": m.sensor_delay,
        "sensor sampling interval": m.sensor_interval,
    }
    for what, values in extra.items():
        if np.any(np.asarray(values) != 0):
            raise ModelError(f"{path}: the model has {what}, which {model} ignores")
    if m.nplugin:
        raise ModelError(f"{path}: the model uses engine plugins, whose forces and sensors {model} ignores")
