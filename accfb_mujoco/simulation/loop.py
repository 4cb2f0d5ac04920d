"""The closed loop: MuJoCo plant, accelerometer sample, algebraic estimator, PID force.

An explicit stepping loop, not ``mjcb_control``. The model integrates with RK4, under which
``mjcb_control`` runs four times per step at the intermediate stage states; the force would then
not be held over the step, and the callback's accelerometer value is stale (docs/equations.md, section 10). The
explicit loop gives exact zero-order-hold semantics and has no global state to uninstall:

    for each control instant t_k:
        mj_forward                      sensors at t_k, force u_{k-1} still acting
        y_k = accelerometer + bias + noise (or NaN when the read is dropped)
        estimate = estimator(t_k, y_k, u_{k-1}/m)
        u_k = controller(x*(t_k), estimate)
        hold u_k over the next control period (``nstep`` physics steps of mj_step)

The loop returns a :class:`Trace` of plain numpy arrays; recording and metrics consume it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, replace

import mujoco
import numpy as np

from .. import __version__
from ..numerics.controller import PidController, PidGains
from ..numerics.estimator import AlgebraicEstimator, Estimate
from ..numerics.general_slider import GENERAL, GeneralSliderEstimator
from ..numerics.identification import Identification
from ..numerics.noise import GaussianNoise, SampleDropper, sigma_for_snr, snr_db
from ..numerics.reference import ReferenceSample, make_reference
from ..numerics.selftuning import NormalisedInput, SelfTuningConfig, SelfTuningEstimator
from . import messages
from .plant import SliderPlant, load_plant
from .scenario import Scenario, control_steps


@dataclass
class Trace:
    """Everything one run produced, sample k at time t[k] (arrays of shape (K+1,)).

    Estimates are NaN where none existed (``est_valid`` False): before epsilon, and with a single
    window after each restart until it is epsilon old again. ``y_meas`` is NaN where the sample
    was dropped (``dropped`` True).
    """

    t: np.ndarray  # s
    x: np.ndarray  # true position, m
    xdot: np.ndarray  # true velocity, m/s
    x_int: np.ndarray  # true integral of x since t = 0, m*s
    y_true: np.ndarray  # the true acceleration, the noise-free and bias-free sample, m/s^2
    y_meas: np.ndarray  # sample given to the estimator, m/s^2
    dropped: np.ndarray  # bool: the sample was dropped
    u: np.ndarray  # force computed at t[k] and held until t[k+1], N
    x_ref: np.ndarray
    xdot_ref: np.ndarray
    xddot_ref: np.ndarray
    x_int_ref: np.ndarray
    est_valid: np.ndarray  # bool
    est_x: np.ndarray
    est_xdot: np.ndarray
    est_x_int: np.ndarray
    est_x0: np.ndarray  # the run's initial state, as estimated
    est_xdot0: np.ndarray
    est_window_start: np.ndarray  # s: start of the window that supplied the estimate
    est_window_x0: np.ndarray  # that window's own initial state, as estimated
    est_window_xdot0: np.ndarray
    est_bias: np.ndarray  # m/s^2, NaN for sets that do not estimate it
    x0: float  # true initial state
    xdot0: float
    config: dict  # scenario, plant parameters, noise level, versions
    # identification of m, c, k (scenario.identify only, else None): the identifier's latest solution,
    # NaN before its first estimate; bias NaN unless the equation set estimates one
    id_mass: np.ndarray | None = None  # kg
    id_damping: np.ndarray | None = None  # N*s/m
    id_stiffness: np.ndarray | None = None  # N/m
    id_bias: np.ndarray | None = None  # m/s^2
    id_excited: np.ndarray | None = None  # bool: the identification is trusted


@dataclass(frozen=True)
class Step:
    """One control instant of a batch of runs: every array has shape (n_runs,)."""

    k: int
    t: float  # s
    x: np.ndarray  # m
    xdot: np.ndarray  # m/s
    x_int: np.ndarray  # true integral of x since t = 0, m*s
    y_true: np.ndarray  # the true acceleration, m/s^2
    y_meas: np.ndarray  # the sample given to the estimator (NaN if dropped), m/s^2
    dropped: np.ndarray  # bool
    u: np.ndarray  # the force commanded now (NaN once a run has diverged), N
    ref: ReferenceSample  # scalars
    est: Estimate | None
    u_applied: np.ndarray  # the force the plant holds until the next instant (0 once diverged), N
    ident: Identification | None = None  # the self-tuning estimator's latest identification (identify only)


def clean_signal(plant: SliderPlant, scenario: Scenario) -> np.ndarray:
    """The accelerometer samples of the scenario's run without noise or dropouts (one slider), m/s^2.

    Nothing random is left in it, so every seed of a batch shares the same signal and sigma.
    """
    clean = []
    quiet = replace(scenario, noise_snr_db=None, drop_rate=0.0)
    run_batch(plant, quiet, seeds=[scenario.seed], sigma=0.0, on_step=lambda st: clean.append(st.y_true[0]))
    return np.array(clean)


def noise_sigma(plant: SliderPlant, scenario: Scenario) -> float:
    """sigma in m/s^2 for the scenario's SNR, from its noise-free run (0 for a noise-free scenario).

    The paper's SNR (docs/equations.md, section 8) compares the noise with the accelerometer signal; the
    closed loop's signal depends on the noise, so the noise-free run of the same scenario sets it.
    """
    if scenario.noise_snr_db is None:
        return 0.0
    return sigma_for_snr(clean_signal(plant, scenario), scenario.noise_snr_db)


def run_batch(
    plant: SliderPlant,
    sc: Scenario,
    seeds,
    sigma: float,
    on_step: Callable[[Step], None],
    progress: Callable[[float], None] | None = None,
    estimator=None,
) -> dict:
    """Run one closed loop per seed, all in the plant's model at once; return the configuration.

    The plant must hold exactly ``len(seeds)`` sliders. Run j draws its noise and dropouts from
    ``seeds[j]`` alone, so it is the same whether it runs alone or in a batch. ``on_step`` sees
    every control instant. ``estimator`` replaces the algebraic estimator in the loop: any object
    with its ``update(t, y, v)`` for ``len(seeds)`` runs. Without it, a scenario with ``identify``
    runs the self-tuning estimator from the scenario's prior, and each step carries its identification;
    one with ``equations="general"`` runs the general estimator of any linear plant on the slider.
    """
    seeds = np.atleast_1d(np.asarray(seeds, dtype=np.int64))
    n_runs = seeds.size
    if plant.n_sliders != n_runs:
        raise ValueError(f"the plant holds {plant.n_sliders} sliders for {n_runs} runs")
    p = plant.params
    nstep, n, h = control_steps(sc, p.timestep)
    x0 = p.x0 if sc.x0 is None else sc.x0
    xdot0 = p.xdot0 if sc.xdot0 is None else sc.xdot0
    tuner = None
    if estimator is None and sc.identify:
        tuner = SelfTuningEstimator(*sc.prior(p), SelfTuningConfig(estimator=sc.estimator_config()), n_runs=n_runs)
        estimator = NormalisedInput(tuner, p.mass)  # the loop passes u/m with the plant's m: back to u
    elif estimator is None and sc.equations == GENERAL:
        estimator = GeneralSliderEstimator(p.mass, p.damping, p.stiffness, h, sc.general_config(), n_runs)
    elif estimator is None:
        estimator = AlgebraicEstimator(p.a, p.b, sc.estimator_config(), n_runs=n_runs)
    ever_excited = np.zeros(n_runs, dtype=bool)
    controller = PidController(p.mass, p.damping, p.stiffness, PidGains.from_poles(sc.poles), sc.law)
    noise = GaussianNoise(sigma, seeds) if sigma > 0 else None
    dropper = SampleDropper(sc.drop_rate, seeds) if sc.drop_rate > 0 else None
    t = np.arange(n + 1) * h
    ref = make_reference(sc.reference)(t)
    every = max(1, n // 100)

    warnings_before = messages.count()
    plant.reset(x0, xdot0)
    u_held = np.zeros(n_runs)  # the force acting before the first command
    x_int = np.zeros(n_runs)
    x_prev = xdot_prev = None
    diverged = np.zeros(n_runs, dtype=bool)
    any_diverged = False
    none_dropped = np.zeros(n_runs, dtype=bool)  # shared by the steps without drops: never written
    bias = sc.accel_bias
    half_h, h2_12 = 0.5 * h, h * h / 12  # the same scalars as 0.5 * h * (...) and h * h / 12 * (...)
    for k in range(n + 1):
        y, x, xdot = plant.sense()
        y_meas = y + bias if bias != 0.0 else y
        if noise is not None:
            y_meas = y_meas + noise.draw()
        dropped = dropper.draw() if (dropper is not None and k > 0) else none_dropped
        if dropper is not None and dropped.any():
            y_meas = np.where(dropped, np.nan, y_meas)
        est = estimator.update(t[k], y_meas, u_held / p.mass)
        ident = None if tuner is None else tuner.identification
        if ident is not None:
            ever_excited |= ident.excited
        ref_k = ReferenceSample(x=ref.x[k], xdot=ref.xdot[k], xddot=ref.xddot[k], x_int=ref.x_int[k])
        u = controller(ref_k, est)
        if u.shape != (n_runs,):
            u = np.broadcast_to(u, (n_runs,))
        # A loop whose estimate diverged commands a huge or non-finite force. Such a run is unstable: it is
        # marked, its force reads NaN in the trace from then on, and the plant and the estimator
        # get no force rather than a NaN (MuJoCo would zero it silently, and NaN would poison the
        # estimator's integrals).
        if any_diverged or not (np.abs(u) < mujoco.mjMAXVAL).all():  # MuJoCo's bound on a sane value (1e10)
            diverged |= ~(np.abs(u) < mujoco.mjMAXVAL)  # NaN too
            any_diverged = True
            u = np.where(diverged, np.nan, u)
            applied = np.where(diverged, 0.0, u)
        else:
            applied = u
        if k > 0:
            # the true integral of x: trapezoid with its end corrections (exact for the cubic
            # Hermite interpolant of x and xdot), O(h^4), far below the estimation errors
            x_int = x_int + half_h * (x_prev + x) + h2_12 * (xdot_prev - xdot)
        on_step(Step(k, t[k], x, xdot, x_int, y, y_meas, dropped, u, ref_k, est, applied, ident))
        if k < n:
            u_held = applied
            plant.step(u_held, nstep)
        x_prev, xdot_prev = x, xdot
        if progress is not None and (k % every == 0 or k == n):
            progress(k / n)
    config = {
        "scenario": sc.as_dict(),
        "plant": asdict(p),
        "control_period_s": h,
        "physics_steps_per_control": nstep,
        "noise_sigma": sigma,
        "diverged_runs": int(diverged.sum()),
        "mujoco_warnings": messages.count() - warnings_before,  # shown on stderr once messages.install() ran
        "versions": {"mujoco": mujoco.__version__, "accfb_mujoco": __version__},
    }
    if tuner is not None:
        config["identification"] = {"prior": list(tuner.prior), "excited_runs": int(ever_excited.sum())}
    return config


class TraceRecorder:
    """Keeps every sample of every run of a batch: the observer behind :func:`simulate`."""

    FIELDS = ("x", "xdot", "x_int", "y_true", "y_meas", "u", "est_x", "est_xdot", "est_x_int", "est_x0",
              "est_xdot0", "est_window_start", "est_window_x0", "est_window_xdot0", "est_bias")  # fmt: skip

    def __init__(self, n_runs: int, n_samples: int) -> None:
        self.cols = {name: np.full((n_runs, n_samples), np.nan) for name in self.FIELDS}
        self.dropped = np.zeros((n_runs, n_samples), dtype=bool)
        self.valid = np.zeros(n_samples, dtype=bool)
        self.ref = {name: np.zeros(n_samples) for name in ("x", "xdot", "xddot", "x_int")}
        self.ident: dict[str, np.ndarray] | None = None  # made at the first identification (identify only)
        self._shape = (n_runs, n_samples)

    def __call__(self, st: Step) -> None:
        c, k = self.cols, st.k
        c["x"][:, k], c["xdot"][:, k], c["x_int"][:, k] = st.x, st.xdot, st.x_int
        c["y_true"][:, k], c["y_meas"][:, k], c["u"][:, k] = st.y_true, st.y_meas, st.u
        self.dropped[:, k] = st.dropped
        for name in self.ref:
            self.ref[name][k] = getattr(st.ref, name)
        if st.ident is not None:
            self._identification(st.ident, k)
        e = st.est
        if e is None:
            return
        self.valid[k] = True
        c["est_x"][:, k], c["est_xdot"][:, k], c["est_x_int"][:, k] = e.x, e.xdot, e.x_int
        c["est_x0"][:, k], c["est_xdot0"][:, k] = e.x0, e.xdot0
        c["est_window_start"][:, k] = e.window_start
        c["est_window_x0"][:, k], c["est_window_xdot0"][:, k] = e.window_x0, e.window_xdot0
        if e.bias is not None:
            c["est_bias"][:, k] = e.bias

    def _identification(self, ident: Identification, k: int) -> None:
        if self.ident is None:
            self.ident = {name: np.full(self._shape, np.nan) for name in ("mass", "damping", "stiffness", "bias")}
            self.ident["excited"] = np.zeros(self._shape, dtype=bool)
        i = self.ident
        i["mass"][:, k], i["damping"][:, k], i["stiffness"][:, k] = ident.mass, ident.damping, ident.stiffness
        i["excited"][:, k] = ident.excited
        if ident.bias is not None:
            i["bias"][:, k] = ident.bias

    def trace(self, j: int, t: np.ndarray, x0: float, xdot0: float, config: dict) -> Trace:
        """Run j as a :class:`Trace`."""
        c = {name: values[j].copy() for name, values in self.cols.items()}
        ids = {f"id_{name}": values[j].copy() for name, values in (self.ident or {}).items()}
        return Trace(
            t=t, x=c["x"], xdot=c["xdot"], x_int=c["x_int"], y_true=c["y_true"], y_meas=c["y_meas"],
            dropped=self.dropped[j].copy(), u=c["u"], x_ref=self.ref["x"], xdot_ref=self.ref["xdot"],
            xddot_ref=self.ref["xddot"], x_int_ref=self.ref["x_int"], est_valid=self.valid.copy(),
            est_x=c["est_x"], est_xdot=c["est_xdot"], est_x_int=c["est_x_int"], est_x0=c["est_x0"],
            est_xdot0=c["est_xdot0"], est_window_start=c["est_window_start"], est_window_x0=c["est_window_x0"],
            est_window_xdot0=c["est_window_xdot0"], est_bias=c["est_bias"], x0=x0, xdot0=xdot0,
            config=dict(config, dropped_samples=int(self.dropped[j].sum())), **ids,
        )  # fmt: skip


def simulate_batch(
    plant: SliderPlant, scenario: Scenario, seeds, progress: Callable[[float], None] | None = None
) -> list[Trace]:
    """One :class:`Trace` per seed, all runs in one batched simulation (the plant holds one slider per seed)."""
    seeds = list(np.atleast_1d(seeds))
    single = plant if plant.n_sliders == 1 else load_plant(plant.params.model_path)
    clean = clean_signal(single, scenario) if scenario.noise_snr_db is not None else None
    sigma = 0.0 if clean is None else sigma_for_snr(clean, scenario.noise_snr_db)
    _, n, _ = control_steps(scenario, plant.params.timestep)
    recorder = TraceRecorder(len(seeds), n + 1)
    config = run_batch(plant, scenario, seeds, sigma, recorder, progress)
    p = plant.params
    x0 = p.x0 if scenario.x0 is None else scenario.x0
    xdot0 = p.xdot0 if scenario.xdot0 is None else scenario.xdot0
    t = np.arange(n + 1) * config["control_period_s"]
    traces = [recorder.trace(j, t, x0, xdot0, dict(config, seed=int(s))) for j, s in enumerate(seeds)]
    if clean is not None:
        for tr in traces:
            noise = tr.y_meas - tr.y_true - scenario.accel_bias
            ok = ~tr.dropped
            # Against the noise-free run's signal this is the requested SNR, up to the draw. Against
            # the noisy run's own acceleration it is higher: the noisy force feeds through into y.
            tr.config["realised_snr_db"] = snr_db(clean[ok], noise[ok])
            tr.config["closed_loop_snr_db"] = snr_db(tr.y_true[ok], noise[ok])
    return traces


def simulate(plant: SliderPlant, scenario: Scenario, progress: Callable[[float], None] | None = None) -> Trace:
    """Run the closed loop once: the batch of one run with the scenario's seed.

    A noisy scenario first runs noise-free: sigma is set from that run's accelerometer power and
    the requested SNR (docs/equations.md, section 8), and the same sigma then drives the noisy run.
    """
    return simulate_batch(plant, scenario, [scenario.seed], progress)[0]
