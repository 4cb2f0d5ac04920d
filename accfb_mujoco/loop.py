"""The closed loop: MuJoCo plant, accelerometer sample, algebraic estimator, PID force.

An explicit stepping loop, not ``mjcb_control``. The model integrates with RK4, under which
``mjcb_control`` runs four times per step at the intermediate stage states; the force would then
not be held over the step, and the callback's accelerometer value is stale (API-NOTES.md). The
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
from dataclasses import asdict, dataclass

import mujoco
import numpy as np

from . import __version__
from .controller import PidController, PidGains
from .equations import EQUATION_SETS
from .estimator import AlgebraicEstimator, EstimatorConfig
from .noise import GaussianNoise, SampleDropper, sigma_for_snr, snr_db
from .plant import SliderPlant
from .reference import ReferenceSample, make_reference


@dataclass(frozen=True)
class Scenario:
    """One closed-loop run (SI units).

    duration : run length in s; samples at 0, T, 2T, ..., duration.
    control_period : T in s, a whole multiple of the model timestep (None: the timestep).
    eps, t_max, windows : estimator window settings (see EstimatorConfig).
    equations : name of the equation set.
    quadrature : "exact-zoh" or "trapezoid" (see accfb_mujoco.quadrature).
    law : "exact" or "paper" (see controller).
    poles : closed-loop poles in 1/s.
    reference : "step" (0 -> 1 m over 1 s, then hold) or "periodic" (0 -> 1 -> 0 m every 4 s).
    noise_snr_db : requested SNR in dB; None for a noise-free run.
    seed : seed of the noise and dropout streams.
    accel_bias : constant accelerometer offset in m/s^2, unknown to the estimator.
    drop_rate : probability that a sample is dropped (read as NaN).
    x0, xdot0 : initial state in m and m/s; None takes the model's keyframe.
    """

    duration: float = 2.0
    control_period: float | None = None
    eps: float = 0.05
    t_max: float = 2.0
    windows: int = 2
    equations: str = "paper"
    quadrature: str = "exact-zoh"
    law: str = "exact"
    poles: tuple[float, float, float] = (-5.0, -5.0, -5.0)
    reference: str = "step"
    noise_snr_db: float | None = None
    seed: int = 1
    accel_bias: float = 0.0
    drop_rate: float = 0.0
    x0: float | None = None
    xdot0: float | None = None

    def __post_init__(self) -> None:
        if not (np.isfinite(self.duration) and self.duration > 0):
            raise ValueError(f"duration must be a finite time > 0 s, got {self.duration}")
        if self.control_period is not None and not (np.isfinite(self.control_period) and self.control_period > 0):
            raise ValueError(f"control period must be a finite time > 0 s, got {self.control_period}")
        if self.equations not in EQUATION_SETS:
            raise ValueError(f"equations must be one of {sorted(EQUATION_SETS)}, got {self.equations!r}")
        if self.noise_snr_db is not None and not np.isfinite(self.noise_snr_db):
            raise ValueError(f"the noise SNR must be a finite number of dB, got {self.noise_snr_db}")
        if not np.isfinite(self.accel_bias):
            raise ValueError(f"the accelerometer bias must be finite, got {self.accel_bias}")
        if not (np.isfinite(self.drop_rate) and 0 <= self.drop_rate < 1):
            raise ValueError(f"the drop rate must be a probability in [0, 1), got {self.drop_rate}")
        for name in ("x0", "xdot0"):
            value = getattr(self, name)
            if value is not None and not np.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value}")
        self.estimator_config()  # validates eps, t_max, windows, quadrature
        make_reference(self.reference)
        PidGains.from_poles(self.poles)

    def estimator_config(self) -> EstimatorConfig:
        return EstimatorConfig(
            eps=self.eps,
            t_max=self.t_max,
            equations=EQUATION_SETS[self.equations],
            quadrature=self.quadrature,
            windows=self.windows,
        )

    def as_dict(self) -> dict:
        return asdict(self)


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


def control_steps(scenario: Scenario, timestep: float) -> tuple[int, int, float]:
    """(physics steps per control period, number of control intervals, control period in s)."""
    period = scenario.control_period or timestep
    nstep = round(period / timestep)
    if nstep < 1 or abs(nstep * timestep - period) > 1e-9 * period:
        raise ValueError(f"control period {period} s is not a whole multiple of the model timestep {timestep} s")
    period = nstep * timestep
    n = round(scenario.duration / period)
    if n < 1 or abs(n * period - scenario.duration) > 1e-9 * scenario.duration:
        raise ValueError(f"duration {scenario.duration} s is not a whole number of control periods {period} s")
    return nstep, n, period


def simulate(plant: SliderPlant, scenario: Scenario, progress: Callable[[float], None] | None = None) -> Trace:
    """Run the closed loop once; ``progress`` (if given) is called with the fraction done.

    A noisy scenario first runs noise-free: sigma is set from that run's accelerometer power and
    the requested SNR (SPEC.md section 4), and the same sigma then drives the noisy run.
    """
    if scenario.noise_snr_db is None:
        return _run(plant, scenario, sigma=0.0, progress=progress)
    clean = _run(plant, scenario, sigma=0.0, progress=None if progress is None else lambda f: progress(f / 2))
    sigma = sigma_for_snr(clean.y_true, scenario.noise_snr_db)
    later = None if progress is None else lambda f: progress(0.5 + f / 2)
    trace = _run(plant, scenario, sigma=sigma, progress=later)
    noise = trace.y_meas - trace.y_true - scenario.accel_bias
    ok = ~trace.dropped
    # Against the noise-free run's signal this is the requested SNR, up to the draw. Against the
    # noisy run's own acceleration it is higher: the noisy force feeds through into y.
    trace.config["realised_snr_db"] = snr_db(clean.y_true[ok], noise[ok])
    trace.config["closed_loop_snr_db"] = snr_db(trace.y_true[ok], noise[ok])
    return trace


def _ref_at(ref: ReferenceSample, k: int) -> ReferenceSample:
    return ReferenceSample(x=ref.x[k], xdot=ref.xdot[k], xddot=ref.xddot[k], x_int=ref.x_int[k])


def _run(plant: SliderPlant, sc: Scenario, sigma: float, progress: Callable[[float], None] | None) -> Trace:
    p = plant.params
    nstep, n, h = control_steps(sc, p.timestep)
    x0 = p.x0 if sc.x0 is None else sc.x0
    xdot0 = p.xdot0 if sc.xdot0 is None else sc.xdot0
    estimator = AlgebraicEstimator(p.a, p.b, sc.estimator_config())
    controller = PidController(p.mass, p.damping, p.stiffness, PidGains.from_poles(sc.poles), sc.law)
    noise = GaussianNoise(sigma, [sc.seed])
    dropper = SampleDropper(sc.drop_rate, [sc.seed]) if sc.drop_rate > 0 else None
    t = np.arange(n + 1) * h
    ref = make_reference(sc.reference)(t)
    names = ("x", "xdot", "y_true", "y_meas", "u", "est_x", "est_xdot", "est_x_int", "est_x0", "est_xdot0",
             "est_window_start", "est_window_x0", "est_window_xdot0", "est_bias")  # fmt: skip
    cols = {name: np.full(n + 1, np.nan) for name in names}
    valid = np.zeros(n + 1, dtype=bool)
    dropped = np.zeros(n + 1, dtype=bool)
    every = max(1, n // 100)

    plant.reset(x0, xdot0)
    u_held = 0.0  # the force acting before the first command
    for k in range(n + 1):
        y, x, xdot = plant.sense()
        y_meas = y + sc.accel_bias + (noise.draw()[0] if sigma > 0 else 0.0)
        if dropper is not None and k > 0 and dropper.draw()[0]:
            y_meas, dropped[k] = np.nan, True
        est = estimator.update(t[k], y_meas, u_held / p.mass)
        u = float(controller(_ref_at(ref, k), est)[0])
        cols["x"][k], cols["xdot"][k], cols["y_true"][k], cols["y_meas"][k], cols["u"][k] = x, xdot, y, y_meas, u
        if est is not None:
            valid[k] = True
            cols["est_x"][k], cols["est_xdot"][k], cols["est_x_int"][k] = est.x[0], est.xdot[0], est.x_int[0]
            cols["est_x0"][k], cols["est_xdot0"][k] = est.x0[0], est.xdot0[0]
            cols["est_window_start"][k] = est.window_start
            cols["est_window_x0"][k], cols["est_window_xdot0"][k] = est.window_x0[0], est.window_xdot0[0]
            if est.bias is not None:
                cols["est_bias"][k] = est.bias[0]
        if k < n:
            plant.step(u, nstep)
            u_held = u
        if progress is not None and (k % every == 0 or k == n):
            progress(k / n)

    x, xdot = cols["x"], cols["xdot"]
    # True integral of x: the trapezoid with its end corrections (exact for the cubic Hermite
    # interpolant of x and xdot), O(h^4), far below the estimation errors.
    pieces = 0.5 * h * (x[:-1] + x[1:]) + h * h / 12 * (xdot[:-1] - xdot[1:])
    x_int = np.concatenate([[0.0], np.cumsum(pieces)])
    config = {
        "scenario": sc.as_dict(),
        "plant": asdict(p),
        "control_period_s": h,
        "physics_steps_per_control": nstep,
        "noise_sigma": sigma,
        "dropped_samples": int(dropped.sum()),
        "versions": {"mujoco": mujoco.__version__, "accfb_mujoco": __version__},
    }
    return Trace(
        t=t, x=x, xdot=xdot, x_int=x_int, y_true=cols["y_true"], y_meas=cols["y_meas"], dropped=dropped,
        u=cols["u"], x_ref=ref.x, xdot_ref=ref.xdot, xddot_ref=ref.xddot, x_int_ref=ref.x_int,
        est_valid=valid, est_x=cols["est_x"], est_xdot=cols["est_xdot"], est_x_int=cols["est_x_int"],
        est_x0=cols["est_x0"], est_xdot0=cols["est_xdot0"], est_window_start=cols["est_window_start"],
        est_window_x0=cols["est_window_x0"], est_window_xdot0=cols["est_window_xdot0"],
        est_bias=cols["est_bias"], x0=x0, xdot0=xdot0, config=config,
    )  # fmt: skip
