"""A linear MuJoCo mechanism on a rail: carts, springs, dampers, one motor, accelerometers.

The MJCF file is the single source of the plant. :func:`load_linear_plant` compiles it, checks
that it is a linear mechanism the general estimator can model (slide joints along one horizontal
rail, no limits, friction or contact, springs and dampers on the joints and on fixed tendons,
exactly one plain motor, at least one accelerometer), and reads from the compiled model:

* M from ``mj_fullM`` (masses and armature), constant for slide joints;
* K and D from ``jnt_stiffness`` and ``dof_damping`` plus, for every fixed tendon L = a^T q,
  its stiffness and damping times a a^T;
* b, the joint force per unit command, from the motor's transmission (gear times gain);
* S, each accelerometer's reading per joint acceleration, from its site's Jacobian along the rail;
* the timestep and the initial state (keyframe ``initial``).

Run:  python -c "from accfb_mujoco.simulation.linear_plant import *; print(load_linear_plant('models/chain2.xml'))"
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import mujoco
import numpy as np

from ..numerics.statespace import LinearSystem, check_observability, from_mechanical
from . import messages
from .plant import KEYFRAME, TIMESTEP_RESOLUTION, ModelError, _compile, check_engine_terms, check_model_files, replicate


@dataclass(frozen=True)
class MechanicalParams:
    """M in kg, D in N*s/m, K in N/m (c x c), b (c,), S (p, c); timestep in s; x0 = [q0; qdot0]."""

    model_path: str
    M: np.ndarray
    D: np.ndarray
    K: np.ndarray
    b: np.ndarray
    S: np.ndarray
    timestep: float
    x0: np.ndarray
    joint_names: tuple[str, ...]
    sensor_names: tuple[str, ...]


class LinearPlant:
    """A compiled linear mechanism, and ``n_runs`` copies of it stepped together, addresses resolved once.

    Per control step: :meth:`sense` (``mj_forward`` with the force still held) returns the
    accelerometer readings along the rail, shape (n_runs, p), and the true state (n_runs, n);
    :meth:`step` holds the forces (n_runs,) over ``nstep`` physics steps.
    """

    def __init__(self, model: mujoco.MjModel, path: str, n_runs: int = 1, batch: mujoco.MjModel | None = None) -> None:
        self.model = m = model
        self.path = path
        axis, joints = _check(m, path)
        self.n_carts = c = len(joints)
        self._qadr = np.array([m.jnt_qposadr[j] for j in joints])
        self._vadr = np.array([m.jnt_dofadr[j] for j in joints])
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)  # at qpos0: M, the axes and the Jacobians of slide joints do not depend on q
        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M)
        M = M[np.ix_(self._vadr, self._vadr)]
        K = np.diag(m.jnt_stiffness[joints].astype(float))
        D = np.diag(m.dof_damping[self._vadr].astype(float))
        col = {int(j): k for k, j in enumerate(joints)}
        for t in range(m.ntendon):
            a = np.zeros(c)
            for w in range(m.tendon_adr[t], m.tendon_adr[t] + m.tendon_num[t]):
                a[col[int(m.wrap_objid[w])]] += m.wrap_prm[w]
            K += m.tendon_stiffness[t] * np.outer(a, a)  # force -k L dL/dq = -k a a^T q
            D += m.tendon_damping[t] * np.outer(a, a)
        self._act = 0
        b = np.zeros(c)
        b[col[int(m.actuator_trnid[0, 0])]] = m.actuator_gear[0, 0] * m.actuator_gainprm[0, 0]
        if not np.any(b):
            raise ModelError(f"{path}: the motor's gear times gain is 0: it applies no force")
        sensors = [i for i in range(m.nsensor) if m.sensor_type[i] == mujoco.mjtSensor.mjSENS_ACCELEROMETER]
        S, dirs, names = np.zeros((len(sensors), c)), [], []
        jac = np.zeros((3, m.nv))
        for r, i in enumerate(sensors):
            site = int(m.sensor_objid[i])
            mujoco.mj_jacSite(m, d, jac, None, site)
            S[r] = (axis @ jac)[self._vadr]  # acceleration of the site along the rail per qddot
            dirs.append(d.site_xmat[site].reshape(3, 3).T @ axis)  # the rail in the site's frame
            names.append(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_SENSOR, i) or f"accelerometer{r}")
        if not np.any(S):
            raise ModelError(f"{path}: no accelerometer is on a moving cart")
        self._acc_adr = np.array([m.sensor_adr[i] for i in sensors])[:, None] + np.arange(3)  # (p, 3)
        self._acc_dir = np.array(dirs)
        key = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, KEYFRAME)
        if key < 0:
            raise ModelError(f"{path}: the model has no keyframe named '{KEYFRAME}' for the initial state")
        x0 = np.concatenate([m.key_qpos[key, self._qadr], m.key_qvel[key, self._vadr]])
        jnames = tuple(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) or f"joint{j}" for j in joints)
        self.params = MechanicalParams(path, M, D, K, b, S, float(m.opt.timestep), x0, jnames, tuple(names))
        self.system: LinearSystem = from_mechanical(M, D, K, b, S, jnames, names)
        try:
            self.observability = check_observability(self.system)
        except ValueError as exc:
            raise ModelError(f"{path}: {exc}") from None
        rate = float(np.max(np.abs(np.linalg.eigvals(self.system.A))))
        if rate * m.opt.timestep > TIMESTEP_RESOLUTION:
            raise ModelError(
                f"{path}: the timestep {m.opt.timestep:g} s is too large for the plant: its fastest mode "
                f"(|s| = {rate:.3g} 1/s) needs a timestep of at most {TIMESTEP_RESOLUTION / rate:.3g} s"
            )
        self.geometry = _geometry(m, d, joints, axis, col)
        self._bind(m if batch is None else batch, n_runs, joints, sensors, self._acc_dir)

    def _bind(self, bm: mujoco.MjModel, n_runs: int, joints: list[int], sensors: list[int], dirs) -> None:
        """Resolve, in the model ``bm`` of ``n_runs`` copies, each copy's joints, motor and accelerometers.

        Copies are told apart by the prefix their names carry (see :func:`~.plant.replicate`); run r
        is the r-th prefix in sorted order, the file's own (unprefixed) copy first.
        """
        m, obj = self.model, mujoco.mjtObj
        name = lambda model, kind, i: mujoco.mj_id2name(model, kind, i) or ""  # noqa: E731
        jn = [name(m, obj.mjOBJ_JOINT, j) for j in joints]
        sn = [name(m, obj.mjOBJ_SENSOR, i) for i in sensors]
        an = name(m, obj.mjOBJ_ACTUATOR, 0)
        if bm is not m and (not all(jn) or not all(sn) or not an):
            raise ModelError(f"{self.path}: a batch needs every joint, accelerometer and the motor named")
        prefixes = [""]
        if bm is not m:
            names = (name(bm, obj.mjOBJ_JOINT, j) for j in range(bm.njnt))
            prefixes = sorted({x[: len(x) - len(jn[0])] for x in names if x.endswith(jn[0])})
        if len(prefixes) != n_runs:
            raise ModelError(f"{self.path}: found {len(prefixes)} copies of the mechanism for {n_runs} runs")

        def ids(kind, names):
            out = [[mujoco.mj_name2id(bm, kind, p + n) for n in names] for p in prefixes]
            if min(min(r) for r in out) < 0:
                raise ModelError(f"{self.path}: a copy of the mechanism misses one of {names}")
            return np.array(out)

        if bm is m:
            jid, sid, aid = np.array([joints]), np.array([sensors]), np.array([0])
        else:
            jid, sid, aid = ids(obj.mjOBJ_JOINT, jn), ids(obj.mjOBJ_SENSOR, sn), ids(obj.mjOBJ_ACTUATOR, [an])[:, 0]
        self.batch_model = bm
        self.n_runs = n_runs
        self._bq, self._bv = bm.jnt_qposadr[jid], bm.jnt_dofadr[jid]  # (R, c)
        self._bacc = bm.sensor_adr[sid][:, :, None] + np.arange(3)  # (R, p, 3)
        self._bact = aid
        self.data = mujoco.MjData(bm)

    def reset(self, x0: np.ndarray | None = None) -> None:
        """Reset every run to the state x0 = [q; qdot] (default: the keyframe), with no force."""
        x0 = self.params.x0 if x0 is None else np.asarray(x0, dtype=float)
        c = self.n_carts
        mujoco.mj_resetData(self.batch_model, self.data)
        self.data.qpos[self._bq], self.data.qvel[self._bv] = x0[:c], x0[c:]

    def sense(self) -> tuple[np.ndarray, np.ndarray]:
        """(accelerometer readings along the rail in m/s^2, (n_runs, p); true state [q; qdot], (n_runs, n))."""
        d = self.data
        mujoco.mj_forward(self.batch_model, d)  # every copy at once
        y = np.einsum("rpk,pk->rp", d.sensordata[self._bacc], self._acc_dir)
        return y, np.concatenate([d.qpos[self._bq], d.qvel[self._bv]], axis=1)

    def step(self, u: np.ndarray, nstep: int) -> None:
        """Hold the forces u in N (one per run) over ``nstep`` physics steps."""
        u = np.array(u, dtype=float).reshape(-1)
        if u.size not in (1, self.n_runs):
            raise ValueError(f"expected {self.n_runs} forces, one per run, got {u.size}")
        self.data.ctrl[self._bact] = u
        mujoco.mj_step(self.batch_model, self.data, nstep=nstep)


def _geometry(m: mujoco.MjModel, d: mujoco.MjData, joints: list[int], axis: np.ndarray, col: dict) -> dict:
    """For drawing: each cart's position along the rail at q = 0 (m), its box half sizes (m), and the
    springs as pairs of cart indices (-1 for the wall), all from the compiled model."""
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


def load_linear_plant(path: str | os.PathLike, n_runs: int = 1) -> LinearPlant:
    """Compile the MJCF file at ``path``, check it and read its linear model (see the module docstring)."""
    path = os.fsdecode(path)
    check_model_files(path)
    if not (isinstance(n_runs, int) and n_runs >= 1):
        raise ValueError(f"n_runs must be a whole number >= 1, got {n_runs}")
    with messages.held():
        model = _compile(path)
        batch = None if n_runs == 1 else _compile(path, replicate(path, n_runs))
        return LinearPlant(model, path, n_runs, batch)


def _plain_motor(m: mujoco.MjModel, i: int) -> bool:
    return (
        m.actuator_trntype[i] == mujoco.mjtTrn.mjTRN_JOINT
        and m.actuator_dyntype[i] == mujoco.mjtDyn.mjDYN_NONE
        and m.actuator_gaintype[i] == mujoco.mjtGain.mjGAIN_FIXED
        and m.actuator_biastype[i] == mujoco.mjtBias.mjBIAS_NONE
    )


def _check(m: mujoco.MjModel, path: str) -> tuple[np.ndarray, list[int]]:
    """Refuse anything but the linear mechanism; return the rail's world axis and the joint ids."""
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
        raise ModelError(f"{path}: the model has fluid forces, which the linear model ignores: set them to 0")
    if m.neq or m.npair:
        raise ModelError(f"{path}: the model has equality constraints or contact pairs, which the linear model ignores")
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
    if m.nu != 1 or not _plain_motor(m, 0):
        raise ModelError(f"{path}: the model needs exactly one plain motor on a slide joint, found {m.nu} actuators")
    if m.actuator_ctrllimited[0] or m.actuator_forcelimited[0]:
        raise ModelError(f"{path}: the motor must have no control or force limit")
    acc = [i for i in range(m.nsensor) if m.sensor_type[i] == mujoco.mjtSensor.mjSENS_ACCELEROMETER]
    if not acc:
        raise ModelError(f"{path}: the model needs at least one accelerometer, found none")
    if any(m.sensor_cutoff[i] > 0 for i in acc):
        raise ModelError(f"{path}: an accelerometer has a cutoff: it would clip y")
    check_engine_terms(m, path, "cart", "the linear model")
    return axis, joints
