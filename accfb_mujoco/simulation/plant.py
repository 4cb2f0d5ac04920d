"""The MuJoCo plant: a linear chain of carts on a horizontal rail, from an MJCF file; the slider is one cart.

The MJCF file is the single source of the plant. :func:`load_plant` compiles it, checks that it
is a linear mechanism the estimators can model (slide joints along one horizontal rail, no
limits, friction or contact, springs and dampers on the joints and on fixed tendons, exactly one
plain motor, at least one accelerometer), and reads from the compiled model:

* M from ``mj_fullM`` (masses and armature), constant for slide joints;
* K and D from ``jnt_stiffness`` and ``dof_damping`` plus, for every fixed tendon L = a^T q,
  its stiffness and damping times a a^T;
* b, the joint force per N of command, 1 on the motor's joint (the motor's gear times gain
  converts N to MuJoCo's ctrl);
* S, each accelerometer's reading per joint acceleration, from its site's Jacobian along the rail;
* the timestep and the initial state (keyframe ``initial``).

Run:  python -c "from accfb_mujoco.simulation.plant import load_plant; print(load_plant().params)"
      python -c "from accfb_mujoco.simulation.plant import load_plant; print(load_plant('models/chain2.xml').system)"
"""

from __future__ import annotations

import functools
import os
import stat
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import NamedTuple

import mujoco
import numpy as np

from ..model_files import default_model_file
from ..numerics.statespace import (
    LinearSystem,
    Observability,
    UnobservableError,
    check_observability,
    from_mechanical,
)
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
    """The linear model read from the compiled MJCF file (SI units): M q'' + D q' + K q = b u.

    ``mass_matrix`` M in kg, ``damping_matrix`` D in N*s/m and ``stiffness_matrix`` K in N/m are
    (c, c) over the c carts' slide joints (in joint order, named ``joint_names``); ``input_gain``
    b (c,) is the joint force per N of the motor's command u (1 on the motor's joint);
    ``sensor_gain`` S (p, c) is each of the p accelerometers' reading per joint acceleration,
    along the rail (named ``sensor_names``). ``q0`` in m and ``qdot0`` in m/s (c,) are the
    keyframe's initial state, ``timestep`` in s, ``integrator`` as MuJoCo names it, ``geometry``
    what a 3D view of the first cart draws (:class:`SceneGeometry`). Matrices are tuples (rows of
    floats): the parameters compare, hash and serialise as values.

    The slider is the chain of one cart: ``mass``, ``damping``, ``stiffness``, ``x0``, ``xdot0``,
    ``a`` and ``b`` are its scalars (one-cart models only).
    """

    model_path: str
    timestep: float
    integrator: str
    joint_names: tuple[str, ...]
    sensor_names: tuple[str, ...]
    mass_matrix: tuple[tuple[float, ...], ...]
    damping_matrix: tuple[tuple[float, ...], ...]
    stiffness_matrix: tuple[tuple[float, ...], ...]
    input_gain: tuple[float, ...]
    sensor_gain: tuple[tuple[float, ...], ...]
    q0: tuple[float, ...]
    qdot0: tuple[float, ...]
    geometry: SceneGeometry | None = None

    @property
    def n_carts(self) -> int:
        return len(self.joint_names)

    @property
    def initial_state(self) -> np.ndarray:
        """The keyframe's state [q0; qdot0], (2c,), m and m/s."""
        return np.array(self.q0 + self.qdot0)

    def _one(self, value):
        if self.n_carts != 1:
            raise ValueError(f"{self.model_path}: a chain of {self.n_carts} carts has no single cart's scalars")
        return value

    @property
    def mass(self) -> float:
        """m in kg (with armature), one cart."""
        return self._one(self.mass_matrix[0][0])

    @property
    def damping(self) -> float:
        """c in N*s/m, one cart."""
        return self._one(self.damping_matrix[0][0])

    @property
    def stiffness(self) -> float:
        """k in N/m, one cart."""
        return self._one(self.stiffness_matrix[0][0])

    @property
    def x0(self) -> float:
        """x(0) in m from the keyframe, one cart."""
        return self._one(self.q0[0])

    @property
    def xdot0(self) -> float:
        """xdot(0) in m/s from the keyframe, one cart."""
        return self._one(self.qdot0[0])

    @property
    def a(self) -> float:
        """a = -c/m in 1/s, one cart."""
        return -self.damping / self.mass

    @property
    def b(self) -> float:
        """b = -k/m in 1/s^2, one cart."""
        return -self.stiffness / self.mass

    def with_coefficients(self, mass=None, damping=None, stiffness=None) -> PlantParams:
        """A copy of a one-cart model with m in kg, c in N*s/m or k in N/m replaced (None: kept)."""
        m, c, k = (
            self.mass if mass is None else mass,
            self.damping if damping is None else damping,
            self.stiffness if stiffness is None else stiffness,
        )
        return replace(self, mass_matrix=((float(m),),), damping_matrix=((float(c),),), stiffness_matrix=((float(k),),))

    def as_dict(self) -> dict:
        """Every field (matrices as nested lists), and a cart's scalars for a one-cart model."""
        out = asdict(self)
        if self.n_carts == 1:
            out.update(mass=self.mass, damping=self.damping, stiffness=self.stiffness, x0=self.x0, xdot0=self.xdot0)
        return out


def _rows(a: np.ndarray) -> tuple:
    return tuple(tuple(float(v) for v in row) for row in np.atleast_2d(a))


class Plant:
    """A compiled linear chain of carts on one horizontal rail, and ``n_runs`` copies of it stepped together.

    The slider is the chain of one cart. Per control step: :meth:`sense` (``mj_forward`` with
    the force still held) returns the accelerometer readings along the rail (n_runs, p) and the
    true state [q; qdot] (n_runs, 2c); :meth:`step` holds the forces in N (n_runs,) over
    ``nstep`` physics steps: a zero-order hold. A model of one cart and one accelerometer also has
    :meth:`read`, the same reading as per-run values (y, x, xdot), and ``scalar`` True: the one
    loop's fast path for one cart (:mod:`~accfb_mujoco.simulation.loop`; any other model goes
    through :meth:`sense`); with one run it is a closure over plain floats (an optimisation,
    tested ``==`` against :meth:`sense`).

    ``model`` is the compiled model stepped: ``batch``, the model of ``n_runs`` copies
    (:func:`replicate`), whose copy r's joints, motor and sensors are the r-th block of the single
    model's, in order; else the single model, ``single_model``, from which the plant is read.
    """

    def __init__(self, model: mujoco.MjModel, path: str, n_runs: int = 1, batch: mujoco.MjModel | None = None) -> None:
        self.single_model = model
        self.path = path
        r = _reading(model, path)
        self.n_carts, self._act = r.params.n_carts, 0
        self.params, self.system, self.observability, self.layout = r.params, r.system, r.observability, r.layout
        self._bind(model if batch is None else batch, n_runs, r.sensors, r.dirs, r.force_per_ctrl)

    def _bind(self, bm, n_runs: int, sensors: list[int], dirs: np.ndarray, force_per_ctrl: float) -> None:
        """Views of MjData's arrays and each copy's addresses in the model ``bm`` of ``n_runs`` copies, made once.

        Copy r holds the r-th block of the single model's joints, actuators and sensors
        (:func:`replicate` attaches whole copies in order), so its addresses are the single
        model's offset by r blocks. MjData's arrays never move, so the views stay valid; each
        binding attribute access from Python would otherwise build a new array object per step.
        """
        m = self.single_model
        if not (bm.njnt == n_runs * m.njnt and bm.nu == n_runs * m.nu and bm.nsensor == n_runs * m.nsensor):
            raise ModelError(f"{self.path}: the batched model does not hold {n_runs} copies of the mechanism")
        self.model, self.n_runs = bm, n_runs  # the model stepped: the copies' (the single model for one run)
        self.data = d = mujoco.MjData(bm)
        runs = np.arange(n_runs)
        jid = runs[:, None] * m.njnt + np.arange(m.njnt)  # every joint is a cart's (see _check)
        sid = runs[:, None] * m.nsensor + np.array(sensors, dtype=int)
        self._bq, self._bv = bm.jnt_qposadr[jid], bm.jnt_dofadr[jid]  # (R, c)
        self._bact = runs * m.nu + self._act  # (R,)
        self._bacc = bm.sensor_adr[sid][:, :, None] + np.arange(3)  # (R, p, 3)
        self._acc_dir = dirs  # (p, 3)
        self._force_per_ctrl = force_per_ctrl
        self._sensordata, self._qpos, self._qvel, self._ctrl = d.sensordata, d.qpos, d.qvel, d.ctrl
        self._sensed = False  # sense() has just run mj_forward at the current state
        # the step without the stages sense() computed (see step()); plain mj_step for anything else
        self._rk4_after_sense = bm.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4 and bm.opt.enableflags == 0
        self.scalar = self.n_carts == 1 and len(sensors) == 1
        if self.scalar:
            # one cart, one accelerometer: the slider's per-run reading (read), addresses as (R,)
            self._qadr, self._vadr, self._acc_adr = self._bq[:, 0], self._bv[:, 0], self._bacc[:, 0]
            # The rail's direction in the accelerometer's frame, when it is one of the frame's axes
            # (the usual model): y is that axis' reading, the projection's other terms being zeros.
            unit = np.abs(dirs[0]) == 1.0
            self._acc_axis = None
            if unit.sum() == 1 and ((dirs[0] == 0.0) | unit).all():
                self._acc_axis = self._acc_adr[:, unit][:, 0]  # the address of that axis, per run
                self._acc_sign = float(dirs[0][unit][0])
            if n_runs == 1:  # plain floats: addresses as ints, values through memoryviews
                self._views = tuple(memoryview(a) for a in (d.sensordata, d.qpos, d.qvel, d.ctrl, d.qacc))
                axis = None if self._acc_axis is None else (int(self._acc_axis[0]), self._acc_sign)
                self._one = (
                    [int(i) for i in self._acc_adr[0]] if axis is None else axis,
                    [float(v) for v in dirs[0]],
                    int(self._qadr[0]),
                    int(self._vadr[0]),
                    int(self._bact[0]),
                    force_per_ctrl,
                )
                # read() and step() of one run: closures over the addresses and views, which a
                # closed-loop step calls once each (attribute lookups would be a tenth of their cost)
                self.read, self.step = self._one_run_calls()
        else:
            self.read = self._no_read

    def _no_read(self):
        raise ValueError(
            f"{self.path}: read() gives one cart's one accelerometer; this model has "
            f"{self.n_carts} carts and {self.system.p} accelerometers: use sense()"
        )

    def _one_run_calls(self):
        """:meth:`read` and :meth:`step` of one run of one cart, on plain floats (the same operations)."""
        m, d = self.model, self.data
        forward, forward_skip, check_acc = mujoco.mj_forward, mujoco.mj_forwardSkip, mujoco.mj_checkAcc
        runge_kutta, mj_step = mujoco.mj_RungeKutta, mujoco.mj_step
        acc, (d0, d1, d2), iq, idof, act, per_ctrl = self._one
        s, qpos, qvel, ctrl, qacc = self._views
        rk4_after_sense = self._rk4_after_sense
        on_axis = len(acc) == 2  # the rail along one of the accelerometer's axes: (address, sign)
        a0, a1, a2 = (acc[0], acc[1], None) if on_axis else acc
        generic_step = functools.partial(Plant.step, self)  # forces as an array
        ndarray, vel, top = np.ndarray, _VEL, MAX_VALUE

        def read():
            forward(m, d)
            # mj_step's checks of qpos and qvel (NaN or beyond MuJoCo's bound), tested here rather
            # than by two more calls per step: when they would reset the state, let them
            if not (-top < qpos[iq] < top and -top < qvel[idof] < top):  # |q| < top: False for NaN too
                self._reset_bad_state()
            self._sensed = True
            y = s[a0] * a1 if on_axis else (s[a0] * d0 + s[a1] * d1) + s[a2] * d2
            return y, qpos[iq], qvel[idof]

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

        read.__doc__, step.__doc__ = Plant.read.__doc__, Plant.step.__doc__
        return read, step

    def reset(self, q0=None, qdot0=None) -> None:
        """Reset every run to positions q0 in m and velocities qdot0 in m/s (each (c,) or one value
        for every cart; None: the keyframe's), with no force."""
        p = self.params
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self._bq] = p.q0 if q0 is None else q0
        self.data.qvel[self._bv] = p.qdot0 if qdot0 is None else qdot0
        self._sensed = False

    def _forward(self) -> None:
        """``mj_step``'s checks of the state (``mj_checkPos``, ``mj_checkVel``: NaN or beyond MuJoCo's
        bound, reset with a warning), then ``mj_forward``: the reading is taken at the state the
        next step integrates from."""
        bm, d = self.model, self.data
        mujoco.mj_checkPos(bm, d)
        mujoco.mj_checkVel(bm, d)
        mujoco.mj_forward(bm, d)  # every copy at once
        self._sensed = True

    def _projected(self) -> np.ndarray:
        """Each accelerometer's three axes a projected on the rail's direction d, (a_0 d_0 + a_1 d_1) + a_2 d_2."""
        a, c = self._sensordata[self._bacc], self._acc_dir
        return (a[..., 0] * c[:, 0] + a[..., 1] * c[:, 1]) + a[..., 2] * c[:, 2]

    def sense(self) -> tuple[np.ndarray, np.ndarray]:
        """(accelerometer readings along the rail in m/s^2, (n_runs, p); true state [q; qdot] in m, m/s, (n_runs, 2c)).

        Runs ``mj_forward`` at the current state with the force still held (after ``mj_step``'s
        state checks).
        """
        self._forward()
        return self._projected(), np.concatenate([self._qpos[self._bq], self._qvel[self._bv]], axis=1)

    def read(self):
        """One cart's reading as per-run values (y in m/s^2, x in m, xdot in m/s): arrays (n_runs,).

        A plant of one run replaces this method on its instance by a closure that reads its few
        sensor values as Python floats (:meth:`_one_run_calls`): numpy's per-call cost would be
        most of the work. Both compute :meth:`sense`'s y = (a_0 d_0 + a_1 d_1) + a_2 d_2, in that
        order: the same bits. When d is one of the accelerometer's axes (+-1 there, 0 elsewhere),
        y is that axis' reading times +-1: the same value, the other terms being zeros.
        """
        self._forward()
        s = self._sensordata
        if self._acc_axis is not None:
            y = s[self._acc_axis] * self._acc_sign
        else:
            y = self._projected()[:, 0]
        return y, self._qpos[self._qadr], self._qvel[self._vadr]

    def _reset_bad_state(self) -> None:
        """What mj_step's checks would reset (with their warnings): let them, and compute again."""
        self._forward()

    def step(self, u, nstep: int) -> None:
        """Apply the forces u in N (one per run: an array, or a float for one run) and hold them over
        ``nstep`` physics steps.

        Right after :meth:`sense`, the first step does not recompute what sense's ``mj_forward``
        already did at this state: its position and velocity stages, which the force does not
        enter, and the sensors. It runs the rest of ``mj_step`` (actuation and acceleration with
        the new force, ``mj_checkAcc``, the RK4 integrator): the same trajectory, bit for bit
        (tests/test_plant.py), and sense + step then cost about one ``mj_step``, not 1.4 of them.
        The one difference: ``d.sensordata`` keeps sense's reading, where ``mj_step`` would leave
        its first stage's (read sensors with :meth:`sense`). Other integrators, and models with
        optional engine features enabled, take plain ``mj_step``.
        """
        bm, d = self.model, self.data
        if isinstance(u, np.ndarray) and u.size not in (1, self.n_runs):
            raise ValueError(f"expected {self.n_runs} forces, one per run, got {u.size}")
        self._ctrl[self._bact] = u / self._force_per_ctrl
        if self._sensed and self._rk4_after_sense:
            mujoco.mj_forwardSkip(bm, d, _VEL, 1)  # skip the sensors
            mujoco.mj_checkAcc(bm, d)
            mujoco.mj_RungeKutta(bm, d, 4)
            nstep -= 1
        self._sensed = False
        if nstep > 0:
            mujoco.mj_step(bm, d, nstep=nstep)


class _Reading(NamedTuple):
    """What a :class:`Plant` reads from its single model (:func:`_read`): the same for every plant of it."""

    params: PlantParams
    system: LinearSystem
    observability: Observability
    layout: dict
    sensors: list[int]
    dirs: np.ndarray
    force_per_ctrl: float


_READINGS: dict[tuple, tuple] = {}  # (id(model), path) -> (model, reading), for models compiled_model keeps


def _reading(m: mujoco.MjModel, path: str) -> _Reading:
    """:func:`_read` of ``m``, made once per model that :func:`compiled_model` keeps and path.

    Those models are never modified (their file's version is their key), so their reading is the
    same at every load: a command that loads its plant in several places, or a batch (the single
    model read again for the model of its copies), checks and reads it once. A reading during
    which MuJoCo warned is not kept, so that each load shows and counts its warnings. Any other
    model (compiled by the caller, who may edit it) is read at every construction.
    """
    key = (id(m), path)
    got = _READINGS.get(key)
    if got is not None and got[0] is m:
        return got[1]
    warned = messages.count()
    reading = _read(m, path)
    if messages.count() == warned and any(kept is m for kept in _COMPILED.values()):
        _READINGS[key] = (m, reading)
        while len(_READINGS) > 2 * _COMPILED_KEPT:
            del _READINGS[next(iter(_READINGS))]
    return reading


def _read(m: mujoco.MjModel, path: str) -> _Reading:
    """Check the single model ``m`` (:func:`_check`) and read its linear model, parameters and layout."""
    axis, joints = _check(m, path)
    c = len(joints)
    qadr = np.array([m.jnt_qposadr[j] for j in joints])
    vadr = np.array([m.jnt_dofadr[j] for j in joints])
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)  # at qpos0: M, the axes and the Jacobians of slide joints do not depend on q
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    M = M[np.ix_(vadr, vadr)]
    K = np.diag(m.jnt_stiffness[joints].astype(float))
    D = np.diag(m.dof_damping[vadr].astype(float))
    col = {int(j): k for k, j in enumerate(joints)}
    for t in range(m.ntendon):
        a = np.zeros(c)
        for w in range(m.tendon_adr[t], m.tendon_adr[t] + m.tendon_num[t]):
            a[col[int(m.wrap_objid[w])]] += m.wrap_prm[w]
        K += m.tendon_stiffness[t] * np.outer(a, a)  # force -k L dL/dq = -k a a^T q
        D += m.tendon_damping[t] * np.outer(a, a)
    force_per_ctrl = float(m.actuator_gear[0, 0] * m.actuator_gainprm[0, 0])  # joint force per ctrl
    if force_per_ctrl == 0:
        raise ModelError(f"{path}: the motor's gear times gain is 0: it applies no force")
    b = np.zeros(c)
    b[col[int(m.actuator_trnid[0, 0])]] = 1.0  # u is the joint force in N
    sensors = [i for i in range(m.nsensor) if m.sensor_type[i] == mujoco.mjtSensor.mjSENS_ACCELEROMETER]
    S, dirs, names = np.zeros((len(sensors), c)), [], []
    jac = np.zeros((3, m.nv))
    for r, i in enumerate(sensors):
        site = int(m.sensor_objid[i])
        mujoco.mj_jacSite(m, d, jac, None, site)
        S[r] = (axis @ jac)[vadr]  # acceleration of the site along the rail per qddot
        dirs.append(d.site_xmat[site].reshape(3, 3).T @ axis)  # the rail in the site's frame
        names.append(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_SENSOR, i) or f"accelerometer{r}")
    if not np.any(S):
        raise ModelError(f"{path}: no accelerometer is on a moving cart")
    key = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, KEYFRAME)
    if key < 0:
        raise ModelError(f"{path}: the model has no keyframe named '{KEYFRAME}' for the initial state")
    if not (np.isfinite(m.opt.timestep) and m.opt.timestep >= MIN_TIMESTEP):
        raise ModelError(f"{path}: the timestep must be a finite time >= {MIN_TIMESTEP:g} s, got {m.opt.timestep:g} s")
    if not np.all(np.diag(M) > 0):
        raise ModelError(f"{path}: a sliding body has no mass")
    jnames = tuple(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) or f"joint{j}" for j in joints)
    params = PlantParams(
        model_path=path,
        timestep=float(m.opt.timestep),
        integrator=mujoco.mjtIntegrator(m.opt.integrator).name.removeprefix("mjINT_"),
        joint_names=jnames,
        sensor_names=tuple(names),
        mass_matrix=_rows(M),
        damping_matrix=_rows(D),
        stiffness_matrix=_rows(K),
        input_gain=tuple(float(v) for v in b),
        sensor_gain=_rows(S),
        q0=tuple(float(v) for v in m.key_qpos[key, qadr]),
        qdot0=tuple(float(v) for v in m.key_qvel[key, vadr]),
        geometry=scene_geometry(m, d, joints[0], float(d.qpos[qadr[0]])),  # d is at qpos0 here
    )
    system = from_mechanical(M, D, K, b, S, jnames, names)
    try:
        observability = check_observability(system)
    except UnobservableError as exc:
        if c != 1 or K[0, 0] == 0:
            raise ModelError(f"{path}: {exc}") from None
        # One cart: the observability matrix of y = (-k x - c xdot + u) / m has determinant
        # (k/m)^2, so the state is observable exactly when k != 0; a weak spring is then only
        # badly conditioned (the conditioning criterion says how badly), not refused.
        observability = Observability(2, 0.0, "", f"the plant is nearly unobservable: {exc}")
    rate = float(np.max(np.abs(np.linalg.eigvals(system.A))))
    if rate * m.opt.timestep > TIMESTEP_RESOLUTION:
        raise ModelError(
            f"{path}: the timestep {m.opt.timestep:g} s is too large for the plant: its fastest mode "
            f"(|s| = {rate:.3g} 1/s) needs a timestep of at most {TIMESTEP_RESOLUTION / rate:.3g} s"
        )
    problem = initial_state_problem(params, params.q0, params.qdot0)
    if problem:
        raise ModelError(f"{path}: keyframe '{KEYFRAME}': {problem}")
    layout = _layout(m, d, joints, axis, col)
    return _Reading(params, system, observability, layout, sensors, np.array(dirs), force_per_ctrl)


def _layout(m: mujoco.MjModel, d: mujoco.MjData, joints: list[int], axis: np.ndarray, col: dict) -> dict:
    """For drawing a chain: each cart's position along the rail at q = 0 (m), its box half sizes (m),
    and the springs as pairs of cart indices (-1 for the wall), all from the compiled model."""
    rest, half = [], []
    for j in joints:
        body = int(m.jnt_bodyid[j])
        rest.append(float(d.xpos[body] @ axis))
        boxes = [g for g in range(m.ngeom) if m.geom_bodyid[g] == body and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX]
        half.append(m.geom_size[boxes[0]].tolist() if boxes else [0.05, 0.05, 0.05])
    springs = [(-1, k) for k, j in enumerate(joints) if m.jnt_stiffness[j] > 0 or m.dof_damping[m.jnt_dofadr[j]] > 0]
    for t in range(m.ntendon):
        ends = [col[int(m.wrap_objid[w])] for w in range(m.tendon_adr[t], m.tendon_adr[t] + m.tendon_num[t])]
        if len(ends) == 2:
            springs.append((min(ends), max(ends)))
    return {"rest_m": rest, "half_size_m": half, "springs": springs}


def _plain_motor(m: mujoco.MjModel, i: int) -> bool:
    return (
        m.actuator_trntype[i] == mujoco.mjtTrn.mjTRN_JOINT
        and m.actuator_dyntype[i] == mujoco.mjtDyn.mjDYN_NONE
        and m.actuator_gaintype[i] == mujoco.mjtGain.mjGAIN_FIXED
        and m.actuator_biastype[i] == mujoco.mjtBias.mjBIAS_NONE
    )


def _check(m: mujoco.MjModel, path: str) -> tuple[np.ndarray, list[int]]:
    """Refuse anything but a linear chain of carts on one horizontal rail; return the rail's world
    axis and the joint ids. Every model, the slider included, passes the same checks."""
    J = mujoco.mjtJoint
    joints = list(range(m.njnt))
    if not joints or any(m.jnt_type[j] != J.mjJNT_SLIDE for j in joints) or m.nv != m.njnt:
        raise ModelError(f"{path}: every joint must be a cart's slide joint (found other joint types or none)")
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    axis = d.xaxis[joints[0]].copy()
    for j in joints:
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) or f"joint {j}"
        if np.linalg.norm(np.cross(d.xaxis[j], axis)) > 1e-12:
            raise ModelError(f"{path}: slide joint '{name}' is not along the rail of the first joint")
        if m.jnt_limited[j] or m.dof_frictionloss[m.jnt_dofadr[j]] > 0:
            raise ModelError(f"{path}: slide joint '{name}' must have no limits and no friction loss")
        if m.qpos_spring[m.jnt_qposadr[j]] != 0:
            raise ModelError(f"{path}: slide joint '{name}' must have springref 0 m")
    if abs(float(np.dot(m.opt.gravity, axis))) > 1e-12:
        raise ModelError(f"{path}: the rail must be horizontal (gravity has a component along it)")
    o = m.opt
    if o.viscosity != 0 or o.density != 0 or np.any(o.wind != 0):
        raise ModelError(
            f"{path}: the model has fluid forces (viscosity {o.viscosity:g}, density {o.density:g}, "
            f"wind {' '.join(f'{w:g}' for w in o.wind)} m/s) that the linear model ignores: set them to 0"
        )
    if m.neq:
        raise ModelError(f"{path}: the model has equality constraints, which the linear model ignores")
    if m.npair:
        raise ModelError(f"{path}: the model has explicit contact pairs, which the linear model ignores")
    if not o.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT:
        ct, ca, body = m.geom_contype, m.geom_conaffinity, m.geom_bodyid
        for g in range(m.ngeom):
            for h in range(g + 1, m.ngeom):
                if body[g] != body[h] and (body[g] or body[h]) and (ct[g] & ca[h] or ct[h] & ca[g]):
                    raise ModelError(
                        f"{path}: geoms {g} and {h} can touch: contacts are forces the linear model ignores "
                        "(set contype and conaffinity to 0, or disable contacts)"
                    )
    for t in range(m.ntendon):
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_TENDON, t) or f"tendon {t}"
        wraps = range(m.tendon_adr[t], m.tendon_adr[t] + m.tendon_num[t])
        if any(m.wrap_type[w] != mujoco.mjtWrap.mjWRAP_JOINT for w in wraps):
            raise ModelError(f"{path}: tendon '{name}' is not a fixed tendon over joints")
        if np.any(m.tendon_lengthspring[t] != 0):
            raise ModelError(f"{path}: tendon '{name}' must have springlength 0 m (a spring between carts)")
        if m.tendon_limited[t] or m.tendon_frictionloss[t] > 0 or m.tendon_armature[t] != 0:
            raise ModelError(f"{path}: tendon '{name}' must have no limits, friction loss or armature")
        if np.any(m.tendon_stiffnesspoly[t] != 0) or np.any(m.tendon_dampingpoly[t] != 0):
            raise ModelError(f"{path}: tendon '{name}' has nonlinear stiffness or damping")
    for i in range(m.nu):
        if not _plain_motor(m, i):
            raise ModelError(
                f"{path}: actuator {i} is not a plain motor on a joint (it has dynamics, a bias or a "
                "non-fixed gain): its force is not the commanded u the linear model assumes"
            )
    if m.nu != 1:
        raise ModelError(f"{path}: the model needs exactly one plain motor on a slide joint, found {m.nu} actuators")
    if m.actuator_ctrllimited[0] or m.actuator_forcelimited[0]:
        raise ModelError(f"{path}: the motor must have no control or force limit")
    acc = [i for i in range(m.nsensor) if m.sensor_type[i] == mujoco.mjtSensor.mjSENS_ACCELEROMETER]
    if not acc:
        raise ModelError(f"{path}: the model needs at least one accelerometer, found none")
    for i in acc:
        if m.sensor_cutoff[i] > 0:
            raise ModelError(f"{path}: the accelerometer has a cutoff of {m.sensor_cutoff[i]:g}: it would clip y")
    check_engine_terms(m, path, "cart", "the linear model")
    return axis, joints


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


def initial_state_problem(params: PlantParams, q0, qdot0) -> str | None:
    """Why MuJoCo could not start from positions q0 in m and velocities qdot0 in m/s (each (c,), or one
    value for a one-cart model): it resets a state past ``MAX_VALUE``. None when it can."""
    q, qdot = np.atleast_1d(np.asarray(q0, dtype=float)), np.atleast_1d(np.asarray(qdot0, dtype=float))
    for name, values, unit in (("x0", q, "m"), ("xdot0", qdot, "m/s")):
        for value in values:
            if not (np.isfinite(value) and abs(value) <= MAX_VALUE):
                return (
                    f"{name} must be a finite value of at most {MAX_VALUE:g} {unit} in magnitude, got {value:g} {unit}"
                )
    M, D, K = (np.array(a) for a in (params.mass_matrix, params.damping_matrix, params.stiffness_matrix))
    with np.errstate(over="ignore", invalid="ignore"):
        accel = np.linalg.solve(M, -(K @ q) - D @ qdot)
    if not np.all(np.abs(accel) <= MAX_VALUE):
        state = ", ".join(f"{v:g}" for v in q), ", ".join(f"{v:g}" for v in qdot)
        return (
            f"the initial state x0 = {state[0]} m, xdot0 = {state[1]} m/s gives an acceleration of "
            f"{np.max(np.abs(accel)):.3g} m/s^2, past MuJoCo's bound of {MAX_VALUE:g}: it would reset the state"
        )
    return None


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
    elements = _elements(path)
    if elements is None:
        return  # MuJoCo's parser gives the clearer message
    folder = os.path.dirname(path)
    dirs = [folder]
    for tag, attrib in elements:
        if tag == "compiler":
            for attr in ("assetdir", "meshdir", "texturedir"):
                if attrib.get(attr):
                    dirs.append(os.path.join(folder, attrib[attr]))
    for tag, attrib in elements:
        for attr, value in attrib.items():
            if not attr.startswith("file") or not value:
                continue
            places = [folder] if tag == "include" else dirs
            for place in places:
                candidate = os.path.join(place, value)
                if os.path.lexists(candidate):
                    _check_file(candidate, f"{path}: the file of <{tag} {attr}>")
                    if tag == "include":
                        check_model_files(candidate, _seen)
                    break


def _elements(path: str) -> list[tuple[str, dict]] | None:
    """Every element's (tag, attributes) of an XML file, in document order; None if it is not XML.

    Only the start tags are kept, from one feed of the whole file to expat: no tree, no text, no
    comments. ElementTree's parse was quadratic in the file's comments (a 100 MB file of short
    comments ran for minutes; MuJoCo compiles it in half a second).
    """
    from xml.parsers import expat

    out: list[tuple[str, dict]] = []
    parser = expat.ParserCreate()
    parser.StartElementHandler = lambda tag, attrib: out.append((tag, attrib))
    try:
        with open(path, "rb") as f:
            parser.Parse(f.read(), True)
    except (expat.ExpatError, OSError, ValueError):
        return None
    return out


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


_COMPILED: dict[tuple, mujoco.MjModel] = {}  # a few files' compiled models, keyed by _file_key
_COMPILED_KEPT = 4


def _file_key(path: str) -> tuple:
    """The file's identity and version: its real path, inode, size and modification time (ns)."""
    info = os.stat(path)
    return os.path.realpath(path), info.st_ino, info.st_size, info.st_mtime_ns


def compiled_model(path: str) -> mujoco.MjModel:
    """The compiled model of the MJCF file at ``path``, compiled once per process while the file is unchanged.

    A command reads its model in several places (the checks of its options, the noise-free run
    that sets sigma, the runs); they share the one compiled model, which no caller modifies (a
    :class:`Plant` binds its own ``MjData``). A file that does not compile is not kept.
    """
    key = _file_key(path)
    model = _COMPILED.get(key)
    if model is None:
        model = _compile(path)
        _COMPILED[key] = model
        while len(_COMPILED) > _COMPILED_KEPT:
            del _COMPILED[next(iter(_COMPILED))]
    return model


def _spec(path: str) -> mujoco.MjSpec:
    """The MjSpec of the MJCF file at ``path``, whatever its name ends with.

    ``MjSpec.from_file`` picks its decoder by the suffix and refuses a file not named ``.xml``
    that ``MjModel.from_xml_path`` compiles; such a file is parsed from its text, with its folder
    as the model's folder (for its assets).
    """
    if path.lower().endswith(".xml"):
        return mujoco.MjSpec.from_file(path)
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except UnicodeDecodeError:
        raise ModelError(f"{path}: the model file is not UTF-8 text, which MuJoCo's MJCF parser needs") from None
    if any(tag == "include" for tag, _ in _elements(path) or ()):
        # from_string would resolve the include from the current folder, not the model's
        raise ModelError(
            f"{path}: a model that <include>s other files must be named .xml for batched runs "
            "(MuJoCo finds its includes only then); rename it"
        )
    spec = mujoco.MjSpec.from_string(text)
    spec.modelfiledir = os.path.dirname(os.path.abspath(path))
    return spec


def replicate(path: str, n: int) -> mujoco.MjSpec:
    """An MjSpec holding ``n`` independent copies of the slider of the MJCF file at ``path``.

    The first copy is the file itself; the others are its sliding bodies (with their actuators
    and sensors, without the world's static geometry, lights or keyframes), attached side by
    side in blocks of 1, 2, 4, ... copies, so that building 1000 copies takes a fraction of a
    second rather than the minutes of a thousand attachments to one growing spec.
    """
    if n < 1:
        raise ValueError(f"need at least one slider, got {n}")
    parent = _spec(path)
    parent.copy_during_attach = True
    block = _spec(path)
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


def load_plant(path: str | os.PathLike | None = None, n_runs: int = 1) -> Plant:
    """Compile the MJCF file at ``path`` (default: the shipped slider), check it and read its linear model.

    With ``n_runs`` > 1 the plant steps that many independent copies together (see
    :func:`replicate`), each run's alone equal to the plant of one run. The file is compiled once
    per process while unchanged (:func:`compiled_model`); the model of the copies is compiled from them.
    """
    path = os.fsdecode(default_model_path() if path is None else path)
    if not (isinstance(n_runs, (int, np.integer)) and n_runs >= 1):
        raise ValueError(f"n_runs must be a whole number >= 1, got {n_runs}")
    check_model_files(path)
    with messages.held():  # a refused model gets its one error line, not MuJoCo's remarks too
        plant = Plant(compiled_model(path), path)
        if n_runs == 1:
            return plant
        return Plant(plant.model, path, n_runs, _compile(path, replicate(path, n_runs)))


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
