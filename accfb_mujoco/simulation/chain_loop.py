"""The closed loop for a linear mechanism: MuJoCo, accelerometer samples, general estimator, flat tracking.

An explicit stepping loop with exact zero-order-hold semantics, as the slider's
(:mod:`accfb_mujoco.simulation.loop`):

    for each control instant t_k:
        mj_forward                      sensors at t_k, force u_{k-1} still acting
        y_k = accelerometers + bias + noise (one row per accelerometer; NaN where dropped)
        estimate = estimator(t_k, y_k, u_{k-1})
        u_k = u*(t_k) - K (x_hat - x*) - k_I int(q_c_hat - q_c*)    (u* alone before eps)
        hold u_k over the next control period

Run:  accfb-sim --model models/chain2.xml
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace

import mujoco
import numpy as np

from ..numerics.flatness import FlatTracking
from ..numerics.general_estimator import GeneralEstimate
from ..numerics.general_slider import GENERAL
from ..numerics.noise import GaussianNoise, SampleDropper, sigma_for_snr
from . import messages
from .estimators import estimator_config, make_chain_estimator
from .plant import Plant
from .scenario import Scenario, SettingError, control_steps


def samples(plant: Plant, sc: Scenario) -> int:
    """The number of control instants of a run, K + 1 (samples at 0, h, ..., duration)."""
    return control_steps(sc, plant.params.timestep)[1] + 1


def _check(plant: Plant, sc: Scenario) -> None:
    """Refuse the scenario's settings that a chain's loop does not honour (they must keep their defaults)."""
    if sc.equations != GENERAL:
        raise SettingError("equations", f"a chain of carts runs the '{GENERAL}' estimator, not {sc.equations!r}")
    if len(set(sc.poles)) != 1:
        raise SettingError(
            "poles", "a chain's flat-output tracking places its n + 1 poles at one value: give equal poles"
        )
    defaults = Scenario(equations=GENERAL)
    ignored = ("law", "reference", "probe_rms", "x0", "xdot0", "identify")
    changed = [name for name in ignored if getattr(sc, name) != getattr(defaults, name)]
    if changed:
        raise SettingError(changed[0], f"a chain's loop does not honour {', '.join(changed)}")


@dataclass
class ChainTrace:
    """A batch of runs, sample k at t[k]; run r in the first axis of every per-run array.

    x, est_x: (R, K+1, n) state [q; qdot] in m, m/s; q_int, est_q_int: (R, K+1, c) in m*s;
    y_true, y_meas: (R, K+1, p) in m/s^2 (y_meas NaN where dropped); u: (R, K+1) in N (held from
    t[k] to t[k+1]); x_ref (K+1, n), u_ref (K+1,), q_int_ref (K+1,) of the controlled cart;
    est_valid (K+1,); est_x0 (R, K+1, n): the run's initial state as estimated; est_bias
    (R, K+1, p) in m/s^2 (NaN unless the estimator estimates the bias).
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


@dataclass(frozen=True)
class ChainStep:
    """One control instant of a batch of R runs (n states, c carts, p accelerometers).

    x (R, n) true state [q; qdot] in m, m/s; q_int (R, c) its position integrals since t = 0 in m*s;
    y_true, y_meas (R, p) in m/s^2 (y_meas NaN where dropped); u (R,) the force commanded now in N
    (NaN once a run diverged); x_ref (n,), u_ref, q_int_ref: the reference and the controlled
    cart's integral of it; est: the estimate, or None before eps.
    """

    k: int
    t: float
    x: np.ndarray
    q_int: np.ndarray
    y_true: np.ndarray
    y_meas: np.ndarray
    u: np.ndarray
    x_ref: np.ndarray
    u_ref: float
    q_int_ref: float
    est: GeneralEstimate | None


def clean_signal(plant: Plant, sc: Scenario) -> np.ndarray:
    """The accelerometer samples (K+1, p) in m/s^2 of the scenario's run without noise or dropped samples.

    Nothing random is left, so every seed shares it (and sigma). ``plant`` may hold any number of
    runs; the noise-free run is a single one of the same model.
    """
    single = plant if plant.n_runs == 1 else Plant(plant.single_model, plant.path)
    rows = []
    cfg = estimator_config(plant, sc)
    quiet = replace(sc, noise_snr_db=None, drop_rate=0.0, eps=cfg.eps, t_max=cfg.t_max, windows=cfg.windows)
    run_chain_batch(single, quiet, [sc.seed], np.zeros(plant.system.p), lambda st: rows.append(st.y_true[0]))
    return np.array(rows)


def noise_sigma(plant: Plant, sc: Scenario) -> np.ndarray:
    """sigma (p,) in m/s^2 per accelerometer for the scenario's SNR (zeros without noise).

    One definition of the noise level for every model (docs/equations.md, section 8): accelerometer
    j's sigma is :func:`~accfb_mujoco.numerics.noise.sigma_for_snr` of its own samples in the
    scenario's noise-free closed-loop run, RMS / 10^(SNR/20). On the slider's one accelerometer
    this is the slider loop's sigma (:func:`accfb_mujoco.simulation.loop.noise_sigma`), bit for
    bit, so its figures at 25 dB do not move; on a chain every accelerometer has the requested SNR
    against its own signal, so a weak row is not drowned by a level set from a strong one.
    """
    if sc.noise_snr_db is None:
        return np.zeros(plant.system.p)
    clean = clean_signal(plant, sc)
    return np.array([sigma_for_snr(clean[:, j], sc.noise_snr_db) for j in range(clean.shape[1])])


def run_chain_batch(
    plant: Plant,
    sc: Scenario,
    seeds,
    sigma: np.ndarray,
    on_step: Callable[[ChainStep], None],
    progress: Callable[[float], None] | None = None,
    estimator=None,
) -> dict:
    """Run one closed loop per seed, all in the plant's batched model; ``on_step`` sees every instant.

    ``estimator`` (default: :func:`~accfb_mujoco.simulation.estimators.make_chain_estimator`'s) is
    any object with the general estimator's ``update(t, y, u)`` and ``dropped`` for the runs.
    The plant must hold ``len(seeds)`` runs. Run r draws its noise and dropouts from ``seeds[r]``
    alone (accelerometer j > 0 from the seed's stream j), so it is the same alone or in a batch.
    Returns the configuration of the runs.
    """
    seeds = [int(s) for s in np.atleast_1d(seeds)]
    R = len(seeds)
    if plant.n_runs != R:
        raise ValueError(f"the plant holds {plant.n_runs} runs for {R} seeds")
    system = plant.system
    c, p = system.c, system.p
    _check(plant, sc)
    nstep, K, h = control_steps(sc, plant.params.timestep)
    cfg = estimator_config(plant, sc)
    if not sc.duration > cfg.eps:
        raise ValueError(f"duration {sc.duration:g} s must exceed eps = {cfg.eps:g} s, or no estimate would exist")
    sigma = np.broadcast_to(np.asarray(sigma, dtype=float), (p,))
    noise = [GaussianNoise(float(s_), seeds, stream=j) for j, s_ in enumerate(sigma)] if np.any(sigma > 0) else None
    drops = [SampleDropper(sc.drop_rate, seeds, stream=j) for j in range(p)] if sc.drop_rate > 0 else None
    poles = (sc.poles[0],) * (system.n + 1)
    track = FlatTracking(system.A, system.B, distance=sc.distance, duration=sc.move_duration, poles=poles)
    ci = track.controlled_index
    est = make_chain_estimator(plant, sc, R, cfg) if estimator is None else estimator
    t = np.arange(K + 1) * h
    ref = track(t)
    every = max(1, K // 100)
    warnings_before = messages.count()
    plant.reset()
    u_held = np.zeros(R)
    q_int = np.zeros((R, c))
    x_prev = None
    diverged = np.zeros(R, dtype=bool)
    for k in range(K + 1):
        y, x = plant.sense()
        y_meas = y + sc.accel_bias if sc.accel_bias else y
        if noise is not None:
            y_meas = y_meas + np.stack([g.draw() for g in noise], axis=1)
        if drops is not None and k > 0:
            lost = np.stack([d.draw() for d in drops], axis=1)
            if lost.any():
                y_meas = np.where(lost, np.nan, y_meas)
        e = est.update(t[k], y_meas, u_held)
        u = track.control(
            ref.x[k], ref.u[k], ref.q_int[k], None if e is None else e.x, None if e is None else e.q_int[:, ci]
        )
        u = np.array(u, dtype=float).reshape(-1)
        if u.size != R:
            u = np.full(R, u[0])
        diverged |= ~(np.abs(u) < mujoco.mjMAXVAL)
        u[diverged] = np.nan
        if k > 0:  # the true integral: trapezoid with end corrections, O(h^4)
            q_int = q_int + 0.5 * h * (x_prev[:, :c] + x[:, :c]) + h * h / 12 * (x_prev[:, c:] - x[:, c:])
        on_step(ChainStep(k, float(t[k]), x, q_int, y, y_meas, u, ref.x[k], float(ref.u[k]), float(ref.q_int[k]), e))
        if k < K:
            u_held = np.where(diverged, 0.0, u)
            plant.step(u_held, nstep)
        x_prev = x
        if progress is not None and (k % every == 0 or k == K):
            progress(k / max(K, 1))
    return {
        "model": plant.path,
        "control_period_s": h,
        "estimator": asdict(cfg),
        "noise_sigma": sigma.tolist(),
        "seeds": seeds,
        "diverged_runs": int(diverged.sum()),
        "dropped_samples": est.dropped.tolist(),
        "K": track.K.tolist(),
        "k_I": track.k_I,
        "observability_warning": plant.observability.warning,
        "joints": list(plant.params.joint_names),
        "sensors": list(plant.params.sensor_names),
        "geometry": plant.layout,
        "controlled": ci,
        "accel_bias": sc.accel_bias,
        "drop_rate": sc.drop_rate,
        "noise_snr_db": sc.noise_snr_db,
        "duration_s": sc.duration,
        "mujoco_warnings": messages.count() - warnings_before,
    }


class ChainRecorder:
    """Keeps every instant of every run of a batch: the observer behind :func:`run_chain`."""

    def __init__(self, R: int, samples: int, n: int, p: int) -> None:
        c = n // 2
        self.out = {
            "x": np.zeros((R, samples, n)),
            "q_int": np.zeros((R, samples, c)),
            "y_true": np.zeros((R, samples, p)),
            "y_meas": np.zeros((R, samples, p)),
            "u": np.zeros((R, samples)),
            "est_x": np.full((R, samples, n), np.nan),
            "est_q_int": np.full((R, samples, c), np.nan),
            "est_x0": np.full((R, samples, n), np.nan),
            "est_bias": np.full((R, samples, p), np.nan),
        }
        self.ref = {"x_ref": np.zeros((samples, n)), "u_ref": np.zeros(samples), "q_int_ref": np.zeros(samples)}
        self.valid = np.zeros(samples, dtype=bool)

    def __call__(self, st: ChainStep) -> None:
        o, k = self.out, st.k
        o["x"][:, k], o["q_int"][:, k], o["y_true"][:, k], o["y_meas"][:, k] = st.x, st.q_int, st.y_true, st.y_meas
        o["u"][:, k] = st.u
        self.ref["x_ref"][k], self.ref["u_ref"][k], self.ref["q_int_ref"][k] = st.x_ref, st.u_ref, st.q_int_ref
        e = st.est
        if e is not None:
            self.valid[k] = True
            o["est_x"][:, k], o["est_q_int"][:, k], o["est_x0"][:, k] = e.x, e.q_int, e.x0
            if e.bias is not None:
                o["est_bias"][:, k] = e.bias


def run_chain(
    plant: Plant,
    sc: Scenario,
    seeds=None,
    sigma: np.ndarray | None = None,
    progress: Callable[[float], None] | None = None,
) -> ChainTrace:
    """Run one closed loop per seed (default: the scenario's seed; the plant must hold ``len(seeds)``
    runs) and keep every instant; return the trace.

    ``sigma`` (p,) in m/s^2 overrides the noise level; by default it comes from ``sc.noise_snr_db``
    and the noise-free run's samples (:func:`noise_sigma`).
    """
    seeds = [sc.seed] if seeds is None else [int(s) for s in np.atleast_1d(seeds)]
    sigma = noise_sigma(plant, sc) if sigma is None else sigma
    rec = ChainRecorder(len(seeds), samples(plant, sc), plant.system.n, plant.system.p)
    config = run_chain_batch(plant, sc, seeds, sigma, rec, progress)
    t = np.arange(samples(plant, sc)) * config["control_period_s"]
    return ChainTrace(t=t, est_valid=rec.valid, controlled=config["controlled"], config=config, **rec.out, **rec.ref)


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
