"""The MuJoCo plant: a slider on a spring and damper, read from an MJCF file.

The MJCF file is the single source of the plant's parameters. :func:`load_plant` compiles it,
checks that it is the linear plant the estimator assumes, and reads m, c, k, the timestep and
the initial state (keyframe ``initial``) from the compiled model.

Run:  python -c "from accfb_mujoco.simulation.plant import load_plant; print(load_plant().params)"
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import mujoco
import numpy as np

KEYFRAME = "initial"


class ModelError(ValueError):
    """The model file is missing, does not parse, or is not the plant the estimator assumes."""


def default_model_path() -> Path:
    """The shipped ``slider.xml``: inside the installed package, or ``models/`` of a checkout."""
    shipped = resources.files("accfb_mujoco") / "models" / "slider.xml"
    if shipped.is_file():
        return Path(str(shipped))
    return Path(__file__).resolve().parents[2] / "models" / "slider.xml"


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
        mujoco.mj_resetDataKeyframe(m, self.data, key)
        x0, xdot0 = float(self.data.qpos[qadr[0]]), float(self.data.qvel[vadr[0]])
        mujoco.mj_forward(m, self.data)
        d = self.data
        # The accelerometer reads in its site's frame; project onto the rail's direction there.
        self._acc_dir = np.zeros((self.n_sliders, 3))
        for k, (jnt, site) in enumerate(dirs):
            axis = d.xaxis[jnt].copy()
            if abs(float(np.dot(m.opt.gravity, axis))) > 1e-12:
                raise ModelError(f"{path}: the rail must be horizontal (gravity has a component along it)")
            self._acc_dir[k] = d.site_xmat[site].reshape(3, 3).T @ axis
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
            geometry=scene_geometry(m, d, joints[0], x0),
        )
        if not self.params.mass > 0:
            raise ModelError(f"{path}: the sliding body has no mass")

    def reset(self, x0: float, xdot0: float) -> None:
        """Reset every slider to x(0) in m and xdot(0) in m/s, with no force."""
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self._qadr] = x0
        self.data.qvel[self._vadr] = xdot0

    def sense(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Run ``mj_forward`` at the current state with the force still held; return
        (accelerometer along the rail in m/s^2, true x in m, true xdot in m/s), each (N,)."""
        m, d = self.model, self.data
        mujoco.mj_forward(m, d)
        s = d.sensordata
        y = np.einsum("ij,ij->i", s[self._acc_adr], self._acc_dir)
        x = s[self._x_adr] if self._x_adr is not None else d.qpos[self._qadr].copy()
        xdot = s[self._xdot_adr] if self._xdot_adr is not None else d.qvel[self._vadr].copy()
        return y, x, xdot

    def step(self, u: np.ndarray, nstep: int) -> None:
        """Apply the forces u in N (one per slider) and hold them over ``nstep`` physics steps."""
        self.data.ctrl[self._act] = u / self._force_per_ctrl
        mujoco.mj_step(self.model, self.data, nstep=nstep)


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
    path = str(default_model_path() if path is None else path)
    if not os.path.isfile(path):
        raise ModelError(f"model file not found: {path}")
    model = _compile(path)
    plant = SliderPlant(model, path)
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
