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
from dataclasses import asdict, dataclass, replace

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
from .trace import Trace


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


@dataclass(frozen=True)
class ChainStep:
    """One control instant of a batch of R runs (n states, c carts, p accelerometers).

    x (R, n) true state [q; qdot] in m, m/s; q_int (R, c) its position integrals since t = 0 in m*s;
    y_true, y_meas (R, p) in m/s^2 (y_meas NaN where dropped), dropped (R, p) bool or None (no
    sample dropped); u (R,) the force commanded now in N
    (NaN once a run diverged); x_ref (n,), u_ref, q_int_ref: the reference and the controlled
    cart's integral of it; est: the estimate, or None before eps.
    """

    k: int
    t: float
    x: np.ndarray
    q_int: np.ndarray
    y_true: np.ndarray
    y_meas: np.ndarray
    dropped: np.ndarray | None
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
        lost = None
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
        on_step(
            ChainStep(k, float(t[k]), x, q_int, y, y_meas, lost, u, ref.x[k], float(ref.u[k]), float(ref.q_int[k]), e)
        )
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
    """Keeps every instant of every run of a batch: the observer behind :func:`run_chain`; :meth:`trace`
    makes the :class:`~accfb_mujoco.simulation.trace.Trace` (runs, instants, carts)."""

    def __init__(self, R: int, samples: int, n: int, p: int) -> None:
        c = self.c = n // 2
        self.out = {
            "x": np.zeros((R, samples, c)),
            "xdot": np.zeros((R, samples, c)),
            "x_int": np.zeros((R, samples, c)),
            "y_true": np.zeros((R, samples, p)),
            "y_meas": np.zeros((R, samples, p)),
            "dropped": np.zeros((R, samples, p), dtype=bool),
            "u": np.zeros((R, samples)),
            "est_x": np.full((R, samples, c), np.nan),
            "est_xdot": np.full((R, samples, c), np.nan),
            "est_x_int": np.full((R, samples, c), np.nan),
            "est_x0": np.full((R, samples, c), np.nan),
            "est_xdot0": np.full((R, samples, c), np.nan),
            "est_window_start": np.full((R, samples), np.nan),
            "est_window_x0": np.full((R, samples, c), np.nan),
            "est_window_xdot0": np.full((R, samples, c), np.nan),
            "est_bias": np.full((R, samples, p), np.nan),
        }
        self.ref_state = np.zeros((samples, n))  # the reference x* [q*; qdot*]
        self.ref_u = np.zeros(samples)  # its force u*, N
        self.ref_q_int = np.zeros(samples)  # the controlled cart's integral of q*, m*s
        self.valid = np.zeros(samples, dtype=bool)

    def __call__(self, st: ChainStep) -> None:
        o, k, c = self.out, st.k, self.c
        o["x"][:, k], o["xdot"][:, k], o["x_int"][:, k] = st.x[:, :c], st.x[:, c:], st.q_int
        o["y_true"][:, k], o["y_meas"][:, k] = st.y_true, st.y_meas
        if st.dropped is not None:
            o["dropped"][:, k] = st.dropped
        o["u"][:, k] = st.u
        self.ref_state[k], self.ref_u[k], self.ref_q_int[k] = st.x_ref, st.u_ref, st.q_int_ref
        e = st.est
        if e is not None:
            self.valid[k] = True
            o["est_x"][:, k], o["est_xdot"][:, k], o["est_x_int"][:, k] = e.x[:, :c], e.x[:, c:], e.q_int
            o["est_x0"][:, k], o["est_xdot0"][:, k] = e.x0[:, :c], e.x0[:, c:]
            o["est_window_start"][:, k] = e.window_start
            o["est_window_x0"][:, k], o["est_window_xdot0"][:, k] = e.window_x0[:, :c], e.window_x0[:, c:]
            if e.bias is not None:
                o["est_bias"][:, k] = e.bias

    def trace(self, t: np.ndarray, plant: Plant, config: dict, runs: list[dict], select=slice(None)) -> Trace:
        """The runs ``select`` of the batch as a :class:`~accfb_mujoco.simulation.trace.Trace`; ``runs``
        their own entries (one dict each)."""
        c, ci = self.c, config["controlled"]
        A, B = plant.system.A, plant.system.B
        # the controlled cart's reference acceleration: x*' = A x* + B u* (the flat reference obeys the model)
        xddot_ref = self.ref_state @ A[c + ci] + B[c + ci] * self.ref_u
        x0 = plant.params.initial_state
        out = {name: a[select] for name, a in self.out.items()}
        if not isinstance(select, slice):
            out = {name: a.copy() for name, a in out.items()}
        return Trace(
            t=t,
            x_ref=self.ref_state[:, :c],
            xdot_ref=self.ref_state[:, c:],
            xddot_ref=xddot_ref,
            x_int_ref=self.ref_q_int,
            est_valid=self.valid,
            x0=np.asarray(x0[:c], dtype=float),
            xdot0=np.asarray(x0[c:], dtype=float),
            controlled=ci,
            config=config,
            runs=runs,
            **out,
        )


def run_chain(
    plant: Plant,
    sc: Scenario,
    seeds=None,
    sigma: np.ndarray | None = None,
    progress: Callable[[float], None] | None = None,
) -> Trace:
    """Run one closed loop per seed (default: the scenario's seed; the plant must hold ``len(seeds)``
    runs) and keep every instant; return the :class:`~accfb_mujoco.simulation.trace.Trace`.

    ``sigma`` (p,) in m/s^2 overrides the noise level; by default it comes from ``sc.noise_snr_db``
    and the noise-free run's samples (:func:`noise_sigma`).
    """
    seeds = [sc.seed] if seeds is None else [int(s) for s in np.atleast_1d(seeds)]
    sigma = noise_sigma(plant, sc) if sigma is None else sigma
    rec = ChainRecorder(len(seeds), samples(plant, sc), plant.system.n, plant.system.p)
    config = run_chain_batch(plant, sc, seeds, sigma, rec, progress)
    t = np.arange(samples(plant, sc)) * config["control_period_s"]
    return rec.trace(t, plant, config, [{"seed": s} for s in seeds])


def summary(tr: Trace, after: float | None = None) -> dict:
    """Max estimation errors over t >= ``after`` (default: the first estimate), per run, and the
    controlled cart's tracking error at the end."""
    start = tr.t[np.argmax(tr.est_valid)] if after is None else after
    sel = (tr.t >= start - 1e-12) & tr.est_valid
    return {
        "position_max_m": np.max(np.abs(tr.x[:, sel] - tr.est_x[:, sel]), axis=(1, 2)),
        "velocity_max_m_s": np.max(np.abs(tr.xdot[:, sel] - tr.est_xdot[:, sel]), axis=(1, 2)),
        "integral_max_m_s": np.max(np.abs(tr.x_int[:, sel] - tr.est_x_int[:, sel]), axis=(1, 2)),
        "tracking_end_m": tr.x[:, -1, tr.controlled] - tr.x_ref[-1, tr.controlled],
    }
