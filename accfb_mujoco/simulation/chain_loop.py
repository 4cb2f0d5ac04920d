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
from .loop import BLOCK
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
    y_true, y_meas (R, p) in m/s^2 (y_meas NaN where dropped), dropped (R, p) bool; u (R,) the
    force commanded now in N
    (NaN once a run diverged); x_ref (n,), u_ref, q_int_ref: the reference and the controlled
    cart's integral of it; est: the estimate, or None before eps.
    """

    k: int
    t: float
    x: np.ndarray
    q_int: np.ndarray
    y_true: np.ndarray
    y_meas: np.ndarray
    dropped: np.ndarray
    u: np.ndarray
    x_ref: np.ndarray
    u_ref: float
    q_int_ref: float
    est: GeneralEstimate | None


class ChainBlock:
    """Control instants k0 .. k0 + B - 1 of a chain's batch of R runs (n states, c carts, p accelerometers).

    ``block[name]`` has shape (B, R, width) for each field of :meth:`fields` (``u`` (B, R)): the
    state ``x`` [q; qdot] and ``q_int``, the readings ``y_true``, ``y_meas`` and ``dropped``, the
    estimate's ``est_x``, ``est_q_int``, ``est_x0``, ``est_window_x0``, ``est_window_start`` and
    ``est_bias`` (NaN where no estimate existed; the bias NaN unless estimated, ``has_bias``).
    ``t``, ``valid`` (an estimate existed), ``u_ref`` and ``q_int_ref`` have shape (B,), ``x_ref`` (B, n).
    """

    def __init__(self, k0: int, data: dict, t: np.ndarray, ref: dict, has_bias: bool) -> None:
        self.k0, self.data, self.t, self.ref, self.has_bias = k0, data, t, ref, has_bias

    @staticmethod
    def fields(R: int, n: int, p: int) -> dict[str, tuple]:
        """The shape of one instant of each field."""
        c = n // 2
        return {
            "x": (R, n),
            "q_int": (R, c),
            "y_true": (R, p),
            "y_meas": (R, p),
            "dropped": (R, p),
            "u": (R,),
            "est_x": (R, n),
            "est_q_int": (R, c),
            "est_x0": (R, n),
            "est_window_x0": (R, n),
            "est_window_start": (R,),
            "est_bias": (R, p),
        }

    def __getitem__(self, name: str) -> np.ndarray:
        return self.data[name]

    @property
    def valid(self) -> np.ndarray:
        return ~np.isnan(self.data["est_window_start"][:, 0])  # an estimate has a window start


class ChainPerStep:
    """The per-step adaptor on the block protocol: hands each instant of every :class:`ChainBlock` to
    ``on_step`` as a :class:`ChainStep`, in order, every value the block's (tests/test_chain.py)."""

    def __init__(self, on_step: Callable[[ChainStep], None]) -> None:
        self.on_step = on_step

    def take_block(self, block: ChainBlock) -> None:
        d, valid, ref = block.data, block.valid, block.ref
        for i in range(block.t.size):
            est = None
            if valid[i]:
                est = GeneralEstimate(
                    x=d["est_x"][i],
                    q_int=d["est_q_int"][i],
                    x0=d["est_x0"][i],
                    window_x0=d["est_window_x0"][i],
                    window_start=float(d["est_window_start"][i, 0]),
                    bias=d["est_bias"][i] if block.has_bias else None,
                )
            self.on_step(
                ChainStep(
                    block.k0 + i,
                    float(block.t[i]),
                    d["x"][i],
                    d["q_int"][i],
                    d["y_true"][i],
                    d["y_meas"][i],
                    d["dropped"][i],
                    d["u"][i],
                    ref["x_ref"][i],
                    float(ref["u_ref"][i]),
                    float(ref["q_int_ref"][i]),
                    est,
                )
            )


class _ChainRows:
    """The instants of the current block, as the loop makes them: one row of every field per instant."""

    def __init__(self, R: int, n: int, p: int) -> None:
        shapes = ChainBlock.fields(R, n, p)
        self.data = {
            name: np.zeros((BLOCK, *shape), dtype=bool if name == "dropped" else float)
            for name, shape in shapes.items()
        }
        self.count = 0

    def take(self, k0: int, t: np.ndarray, ref, has_bias: bool) -> ChainBlock:
        """The block so far, starting at instant k0; the rows are emptied."""
        B, self.count = self.count, 0
        at = slice(k0, k0 + B)
        data = {name: a[:B].copy() for name, a in self.data.items()}
        refs = {"x_ref": ref.x[at], "u_ref": ref.u[at], "q_int_ref": ref.q_int[at]}
        return ChainBlock(k0, data, t[at], refs, has_bias)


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
    blocks = getattr(on_step, "take_block", None) or ChainPerStep(on_step).take_block  # the one protocol: blocks
    rows = _ChainRows(R, system.n, p)
    row = rows.data
    has_bias = False  # an estimate came with a bias
    no_drops = np.zeros((R, p), dtype=bool)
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
        lost = no_drops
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
        i = rows.count
        row["x"][i], row["q_int"][i], row["y_true"][i], row["y_meas"][i] = x, q_int, y, y_meas
        row["dropped"][i], row["u"][i] = lost, u
        if e is None:
            for name in ("est_x", "est_q_int", "est_x0", "est_window_x0", "est_window_start", "est_bias"):
                row[name][i] = np.nan
        else:
            row["est_x"][i], row["est_q_int"][i], row["est_x0"][i] = e.x, e.q_int, e.x0
            row["est_window_x0"][i], row["est_window_start"][i] = e.window_x0, e.window_start
            if e.bias is None:
                row["est_bias"][i] = np.nan
            else:
                row["est_bias"][i], has_bias = e.bias, True
        rows.count += 1
        if rows.count == BLOCK or k == K:
            blocks(rows.take(k + 1 - rows.count, t, ref, has_bias))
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
    """Keeps every instant of every run of a batch, a block observer: the one behind :func:`run_chain`; :meth:`trace`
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

    def take_block(self, block: ChainBlock) -> None:
        o, c, d = self.out, self.c, block.data
        at = slice(block.k0, block.k0 + block.t.size)

        def put(name: str, values: np.ndarray) -> None:
            o[name][:, at] = values.swapaxes(0, 1)  # (B, R, ...) to (R, B, ...)

        x, est_x, est_x0, window_x0 = d["x"], d["est_x"], d["est_x0"], d["est_window_x0"]
        put("x", x[:, :, :c])
        put("xdot", x[:, :, c:])
        put("x_int", d["q_int"])
        for name in ("y_true", "y_meas", "dropped", "u", "est_window_start", "est_bias"):
            put(name, d[name])
        put("est_x", est_x[:, :, :c])
        put("est_xdot", est_x[:, :, c:])
        put("est_x_int", d["est_q_int"])
        put("est_x0", est_x0[:, :, :c])
        put("est_xdot0", est_x0[:, :, c:])
        put("est_window_x0", window_x0[:, :, :c])
        put("est_window_xdot0", window_x0[:, :, c:])
        self.ref_state[at], self.ref_u[at], self.ref_q_int[at] = (
            block.ref["x_ref"],
            block.ref["u_ref"],
            block.ref["q_int_ref"],
        )
        self.valid[at] = block.valid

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
