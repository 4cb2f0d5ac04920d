"""The closed loop for a linear mechanism: MuJoCo, accelerometer samples, general estimator, flat tracking.

An explicit stepping loop with exact zero-order-hold semantics, as the slider's
(:mod:`accfb_mujoco.simulation.loop`):

    for each control instant t_k:
        mj_forward                      sensors at t_k, force u_{k-1} still acting
        y_k = accelerometers + noise    (one row per accelerometer)
        estimate = estimator(t_k, y_k, u_{k-1})
        u_k = u*(t_k) - K (x_hat - x*) - k_I int(q_c_hat - q_c*)    (u* alone before eps)
        hold u_k over the next control period

Run:  python -m accfb_mujoco.simulation.chain_loop models/chain2.xml
"""

from __future__ import annotations

import sys
from dataclasses import asdict, dataclass, field

import mujoco
import numpy as np

from ..numerics.flatness import FlatTracking
from ..numerics.general_estimator import GeneralEstimator, GeneralEstimatorConfig, recommended_config
from ..numerics.noise import GaussianNoise, check_snr
from .linear_plant import LinearPlant, load_linear_plant


@dataclass(frozen=True)
class ChainScenario:
    """One closed-loop experiment on a linear mechanism (SI units).

    Parameters
    ----------
    duration : run length in s.
    nstep : physics steps per control period (the control period is nstep times the model's timestep).
    noise_snr_db : accelerometer SNR in dB (each row's sigma from the noise-free run's power), or None.
    distance, move_duration : the controlled cart goes 0 -> distance m over 0 -> move_duration s.
    poles : the n + 1 closed-loop poles in 1/s, or None for all at -5.
    estimator : the estimator's tunables, or None for :func:`recommended_config` (by conditioning).
    accel_bias : a constant bias in m/s^2 added to every accelerometer sample (estimate it with
        ``GeneralEstimatorConfig(bias=True)``).
    """

    duration: float = 6.0
    nstep: int = 1
    noise_snr_db: float | None = None
    distance: float = 1.0
    move_duration: float = 2.0
    poles: tuple[float, ...] | None = None
    estimator: GeneralEstimatorConfig | None = None
    accel_bias: float = 0.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.duration) and self.duration > 0):
            raise ValueError(f"duration must be a finite time > 0 s, got {self.duration}")
        if not (isinstance(self.nstep, int) and self.nstep >= 1):
            raise ValueError(f"nstep must be a whole number >= 1, got {self.nstep}")
        if self.noise_snr_db is not None:
            check_snr(self.noise_snr_db)
        if not np.isfinite(self.accel_bias):
            raise ValueError(f"accel_bias must be a finite value in m/s^2, got {self.accel_bias}")


@dataclass
class ChainTrace:
    """A batch of runs, sample k at t[k]; run r in the first axis of every per-run array.

    x, est_x: (R, K+1, n) state [q; qdot] in m, m/s; q_int, est_q_int: (R, K+1, c) in m*s;
    y_true, y_meas: (R, K+1, p) in m/s^2; u: (R, K+1) in N (held from t[k] to t[k+1]);
    x_ref (K+1, n), u_ref (K+1,), q_int_ref (K+1,) of the controlled cart; est_valid (K+1,);
    est_x0 (R, K+1, n): the run's initial state as estimated; est_bias (R, K+1, p) in m/s^2 (NaN
    unless the estimator estimates the bias).
    """

    t: np.ndarray
    x: np.ndarray
    q_int: np.ndarray
    y_true: np.ndarray
    y_meas: np.ndarray
    u: np.ndarray
    x_ref: np.ndarray
    u_ref: np.ndarray
    q_int_ref: np.ndarray
    est_valid: np.ndarray
    est_x: np.ndarray
    est_q_int: np.ndarray
    est_x0: np.ndarray
    est_bias: np.ndarray
    controlled: int
    config: dict = field(default_factory=dict)


def run_chain(plant: LinearPlant, sc: ChainScenario, seeds=(1,), sigma: np.ndarray | None = None) -> ChainTrace:
    """Run one closed loop per seed (the plant must hold ``len(seeds)`` runs); return the trace.

    ``sigma`` (p,) in m/s^2 overrides the noise level; by default it comes from ``sc.noise_snr_db``
    and the noise-free run's accelerometer power (SPEC section 4's SNR, per accelerometer).
    """
    seeds = [int(s) for s in np.atleast_1d(seeds)]
    R = len(seeds)
    if plant.n_runs != R:
        raise ValueError(f"the plant holds {plant.n_runs} runs for {R} seeds")
    system = plant.system
    n, c, p = system.n, system.n // 2, system.p
    h = sc.nstep * plant.params.timestep
    K = int(round(sc.duration / h))
    cfg = sc.estimator or recommended_config(system, h)
    if sigma is None and sc.noise_snr_db is not None:
        quiet = run_chain(load_linear_plant(plant.path), ChainScenario(**{**asdict(sc), "noise_snr_db": None,
                          "estimator": cfg, "accel_bias": 0.0}))  # fmt: skip
        sigma = np.sqrt(np.mean(quiet.y_true[0] ** 2, axis=0)) / 10 ** (sc.noise_snr_db / 20)
    sigma = np.zeros(p) if sigma is None else np.broadcast_to(np.asarray(sigma, dtype=float), (p,))
    noise = [GaussianNoise(float(s_), seeds) for s_ in sigma] if np.any(sigma > 0) else None
    track = FlatTracking(system.A, system.B, distance=sc.distance, duration=sc.move_duration, poles=sc.poles)
    ci = track.controlled_index
    est = GeneralEstimator(system, h, cfg, R)
    t = np.arange(K + 1) * h
    ref = track(t)
    out = {
        "x": np.zeros((R, K + 1, n)), "q_int": np.zeros((R, K + 1, c)), "y_true": np.zeros((R, K + 1, p)),
        "y_meas": np.zeros((R, K + 1, p)), "u": np.zeros((R, K + 1)), "est_x": np.full((R, K + 1, n), np.nan),
        "est_q_int": np.full((R, K + 1, c), np.nan), "est_x0": np.full((R, K + 1, n), np.nan),
        "est_bias": np.full((R, K + 1, p), np.nan),
    }  # fmt: skip
    valid = np.zeros(K + 1, dtype=bool)
    plant.reset()
    u_held = np.zeros(R)
    q_int = np.zeros((R, c))
    x_prev = None
    diverged = np.zeros(R, dtype=bool)
    for k in range(K + 1):
        y, x = plant.sense()
        y_meas = y + sc.accel_bias
        if noise is not None:
            y_meas = y_meas + np.stack([g.draw() for g in noise], axis=1)
        e = est.update(t[k], y_meas, u_held)
        u = track.control(ref.x[k], ref.u[k], ref.q_int[k], None if e is None else e.x,
                          None if e is None else e.q_int[:, ci])  # fmt: skip
        u = np.array(u, dtype=float).reshape(-1)
        if u.size != R:
            u = np.full(R, u[0])
        diverged |= ~(np.abs(u) < mujoco.mjMAXVAL)
        u[diverged] = np.nan
        if k > 0:  # the true integral: trapezoid with end corrections, O(h^4)
            q_int = q_int + 0.5 * h * (x_prev[:, :c] + x[:, :c]) + h * h / 12 * (x_prev[:, c:] - x[:, c:])
        out["x"][:, k], out["q_int"][:, k], out["y_true"][:, k], out["y_meas"][:, k] = x, q_int, y, y_meas
        out["u"][:, k] = u
        if e is not None:
            valid[k] = True
            out["est_x"][:, k], out["est_q_int"][:, k], out["est_x0"][:, k] = e.x, e.q_int, e.x0
            if e.bias is not None:
                out["est_bias"][:, k] = e.bias
        if k < K:
            u_held = np.where(diverged, 0.0, u)
            plant.step(u_held, sc.nstep)
        x_prev = x
    config = {
        "model": plant.path, "control_period_s": h, "estimator": asdict(cfg), "noise_sigma": sigma.tolist(),
        "seeds": seeds, "diverged_runs": int(diverged.sum()), "K": track.K.tolist(), "k_I": track.k_I,
        "observability_warning": plant.observability.warning, "joints": list(plant.params.joint_names),
        "sensors": list(plant.params.sensor_names), "geometry": plant.geometry,
    }  # fmt: skip
    return ChainTrace(t=t, x_ref=ref.x, u_ref=ref.u, q_int_ref=ref.q_int, est_valid=valid, controlled=ci,
                      config=config, **out)  # fmt: skip


def summary(tr: ChainTrace, after: float | None = None) -> dict:
    """Max estimation errors over t >= ``after`` (default: the first estimate), per run, and the
    controlled cart's tracking error at the end."""
    c = tr.x.shape[2] // 2
    start = tr.t[np.argmax(tr.est_valid)] if after is None else after
    sel = (tr.t >= start - 1e-12) & tr.est_valid
    err = tr.x[:, sel] - tr.est_x[:, sel]
    return {
        "position_max_m": np.max(np.abs(err[:, :, :c]), axis=(1, 2)),
        "velocity_max_m_s": np.max(np.abs(err[:, :, c:]), axis=(1, 2)),
        "integral_max_m_s": np.max(np.abs(tr.q_int[:, sel] - tr.est_q_int[:, sel]), axis=(1, 2)),
        "tracking_end_m": tr.x[:, -1, tr.controlled] - tr.x_ref[-1, tr.controlled],
    }


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    path = args[0] if args else "models/chain2.xml"
    tr = run_chain(load_linear_plant(path), ChainScenario())
    for name, value in summary(tr).items():
        print(f"{name}: {value[0]:.3g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
