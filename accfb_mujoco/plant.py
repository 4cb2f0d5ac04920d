"""The MuJoCo plant: a slider on a spring and damper, read from an MJCF file.

The MJCF file is the single source of the plant's parameters. :func:`load_plant` compiles it,
checks that it is the linear plant the estimator assumes, and reads m, c, k, the timestep and
the initial state (keyframe ``initial``) from the compiled model.

Run:  python -c "from accfb_mujoco.plant import load_plant; print(load_plant().params)"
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
    return Path(__file__).resolve().parent.parent / "models" / "slider.xml"


@dataclass(frozen=True)
class PlantParams:
    """Parameters read from the compiled model (SI units).

    mass in kg (with armature), damping c in N*s/m, stiffness k in N/m, timestep in s,
    x0 in m and xdot0 in m/s from the keyframe, integrator as MuJoCo names it.
    """

    model_path: str
    mass: float
    damping: float
    stiffness: float
    timestep: float
    x0: float
    xdot0: float
    integrator: str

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
    """A compiled slider model and its data, with the addresses resolved once.

    Use :meth:`reset`, then per control step :meth:`sense` (which runs ``mj_forward``) and
    :meth:`step`. The force command is held over the ``nstep`` physics steps of
    :meth:`step`: a zero-order hold.
    """

    def __init__(self, model: mujoco.MjModel, path: str) -> None:
        m = self.model = model
        self.data = mujoco.MjData(m)
        S, J = mujoco.mjtSensor, mujoco.mjtJoint

        slides = [j for j in range(m.njnt) if m.jnt_type[j] == J.mjJNT_SLIDE]
        jnt = _one(slides, "slide joint", path)
        if m.nv != 1:
            raise ModelError(f"{path}: the model must have a single degree of freedom, found {m.nv}")
        self._qadr, self._vadr = int(m.jnt_qposadr[jnt]), int(m.jnt_dofadr[jnt])
        if m.jnt_limited[jnt] or m.dof_frictionloss[self._vadr] > 0:
            raise ModelError(f"{path}: the slide joint must have no limits and no friction loss")
        if m.qpos_spring[self._qadr] != 0:
            raise ModelError(f"{path}: the slide joint's springref must be 0 m")

        motors = [
            i
            for i in range(m.nu)
            if m.actuator_trntype[i] == mujoco.mjtTrn.mjTRN_JOINT
            and m.actuator_trnid[i, 0] == jnt
            and m.actuator_dyntype[i] == mujoco.mjtDyn.mjDYN_NONE
            and m.actuator_gaintype[i] == mujoco.mjtGain.mjGAIN_FIXED
            and m.actuator_biastype[i] == mujoco.mjtBias.mjBIAS_NONE
        ]
        self._act = _one(motors, "motor actuator on the slide joint", path)
        if m.actuator_ctrllimited[self._act] or m.actuator_forcelimited[self._act]:
            raise ModelError(f"{path}: the motor must have no control or force limit")
        # joint force = gear * gain * ctrl
        self._force_per_ctrl = float(m.actuator_gear[self._act, 0] * m.actuator_gainprm[self._act, 0])
        if self._force_per_ctrl == 0:
            raise ModelError(f"{path}: the motor's gear times gain is 0: it applies no force")

        accels = [i for i in range(m.nsensor) if m.sensor_type[i] == S.mjSENS_ACCELEROMETER]
        acc = _one(accels, "accelerometer sensor", path)
        self._acc_adr = int(m.sensor_adr[acc])
        site = int(m.sensor_objid[acc])
        if m.site_bodyid[site] != m.jnt_bodyid[jnt]:
            raise ModelError(f"{path}: the accelerometer's site must be on the sliding body")

        def truth_sensor(kind: int) -> int | None:
            ids = [i for i in range(m.nsensor) if m.sensor_type[i] == kind and m.sensor_objid[i] == jnt]
            return int(m.sensor_adr[ids[0]]) if ids else None

        self._x_adr = truth_sensor(S.mjSENS_JOINTPOS)
        self._xdot_adr = truth_sensor(S.mjSENS_JOINTVEL)

        key = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, KEYFRAME)
        if key < 0:
            raise ModelError(f"{path}: the model has no keyframe named '{KEYFRAME}' for the initial state")
        self._key = key

        mujoco.mj_resetDataKeyframe(m, self.data, key)
        mujoco.mj_forward(m, self.data)
        d = self.data
        axis = d.xaxis[jnt].copy()
        if abs(float(np.dot(m.opt.gravity, axis))) > 1e-12:
            raise ModelError(f"{path}: the rail must be horizontal (gravity has a component along it)")
        # The accelerometer reads in its site's frame; project onto the rail's direction there.
        self._acc_dir = d.site_xmat[site].reshape(3, 3).T @ axis
        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M)
        self.params = PlantParams(
            model_path=path,
            mass=float(M[self._vadr, self._vadr]),
            damping=float(m.dof_damping[self._vadr]),
            stiffness=float(m.jnt_stiffness[jnt]),
            timestep=float(m.opt.timestep),
            x0=float(d.qpos[self._qadr]),
            xdot0=float(d.qvel[self._vadr]),
            integrator=mujoco.mjtIntegrator(m.opt.integrator).name.removeprefix("mjINT_"),
        )
        if not self.params.mass > 0:
            raise ModelError(f"{path}: the sliding body has no mass")

    def reset(self, x0: float, xdot0: float) -> None:
        """Reset to the keyframe, then set x(0) in m and xdot(0) in m/s."""
        mujoco.mj_resetDataKeyframe(self.model, self.data, self._key)
        self.data.qpos[self._qadr] = x0
        self.data.qvel[self._vadr] = xdot0
        self.data.ctrl[:] = 0.0

    def sense(self) -> tuple[float, float, float]:
        """Run ``mj_forward`` at the current state with the force still held; return
        (accelerometer along the rail in m/s^2, true x in m, true xdot in m/s)."""
        m, d = self.model, self.data
        mujoco.mj_forward(m, d)
        s = d.sensordata
        y = float(self._acc_dir @ s[self._acc_adr : self._acc_adr + 3])
        x = float(s[self._x_adr]) if self._x_adr is not None else float(d.qpos[self._qadr])
        xdot = float(s[self._xdot_adr]) if self._xdot_adr is not None else float(d.qvel[self._vadr])
        return y, x, xdot

    def step(self, u: float, nstep: int) -> None:
        """Apply the force u in N and hold it over ``nstep`` physics steps."""
        self.data.ctrl[self._act] = u / self._force_per_ctrl
        mujoco.mj_step(self.model, self.data, nstep=nstep)


def load_plant(path: str | os.PathLike | None = None) -> SliderPlant:
    """Compile the MJCF file at ``path`` (default: the shipped slider) and check it."""
    path = str(default_model_path() if path is None else path)
    if not os.path.isfile(path):
        raise ModelError(f"model file not found: {path}")
    try:
        model = mujoco.MjModel.from_xml_path(path)
    except Exception as exc:  # MuJoCo raises ValueError with the parser's message
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ModelError(f"{path}: cannot compile the model: {first}") from None
    plant = SliderPlant(model, path)
    if plant.params.stiffness == 0:
        raise ModelError(
            f"{path}: the slide joint has no spring (stiffness k = 0): position is then "
            "unobservable from acceleration, so the estimator cannot work"
        )
    return plant
