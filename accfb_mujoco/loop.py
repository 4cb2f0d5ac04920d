"""The closed loop: MuJoCo plant, accelerometer sample, algebraic estimator, PID force.

An explicit stepping loop, not ``mjcb_control``. The model integrates with RK4, under which
``mjcb_control`` runs four times per step at the intermediate stage states; the force would then
not be held over the step, and the callback's accelerometer value is stale (API-NOTES.md). The
explicit loop gives exact zero-order-hold semantics and has no global state to uninstall:

    for each control instant t_k:
        mj_forward                      sensors at t_k, force u_{k-1} still acting
        y_k = accelerometer + noise     the sample a real sensor would give at t_k
        estimate = estimator(t_k, y_k, u_{k-1}/m)
        u_k = controller(x*(t_k), estimate)
        hold u_k over the next control period (``nstep`` physics steps of mj_step)

The loop returns a :class:`Trace` of plain numpy arrays; recording and metrics consume it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import mujoco
import numpy as np

from . import __version__
from .controller import PidController, PidGains
from .equations import EQUATION_SETS
from .estimator import AlgebraicEstimator, EstimatorConfig
from .noise import GaussianNoise, sigma_for_snr, snr_db
from .plant import SliderPlant
from .reference import RestToRest


@dataclass(frozen=True)
class Scenario:
    """One closed-loop run (SI units).

    duration : run length in s; samples at 0, T, 2T, ..., duration.
    control_period : T in s, a whole multiple of the model timestep (None: the timestep).
    eps, t_max : estimator window settings in s (see EstimatorConfig).
    equations : name of the equation set.
    law : "exact" or "paper" (see controller).
    poles : closed-loop poles in 1/s.
    noise_snr_db : requested SNR in dB; None for a noise-free run.
    seed : seed of the noise stream.
    x0, xdot0 : initial state in m and m/s; None takes the model's keyframe.
    reference : the reference move.
    """

    duration: float = 2.0
    control_period: float | None = None
    eps: float = 0.05
    t_max: float = 2.0
    equations: str = "paper"
    law: str = "exact"
    poles: tuple[float, float, float] = (-5.0, -5.0, -5.0)
    noise_snr_db: float | None = None
    seed: int = 1
    x0: float | None = None
    xdot0: float | None = None
    reference: RestToRest = field(default_factory=RestToRest)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.duration) and self.duration > 0):
            raise ValueError(f"duration must be a finite time > 0 s, got {self.duration}")
        if self.control_period is not None and not (np.isfinite(self.control_period) and self.control_period > 0):
            raise ValueError(f"control period must be a finite time > 0 s, got {self.control_period}")
        if self.equations not in EQUATION_SETS:
            raise ValueError(f"equations must be one of {sorted(EQUATION_SETS)}, got {self.equations!r}")
        if self.noise_snr_db is not None and not np.isfinite(self.noise_snr_db):
            raise ValueError(f"the noise SNR must be a finite number of dB, got {self.noise_snr_db}")
        for name in ("x0", "xdot0"):
            value = getattr(self, name)
            if value is not None and not np.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value}")
        EstimatorConfig(eps=self.eps, t_max=self.t_max)  # validates eps and t_max
        PidGains.from_poles(self.poles)  # validates the poles

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass
class Trace:
    """Everything one run produced, sample k at time t[k] (arrays of shape (K+1,)).

    Estimates are NaN where none existed (``est_valid`` False): before epsilon, and after each
    window restart until the window is epsilon old again.
    """

    t: np.ndarray  # s
    x: np.ndarray  # true position, m
    xdot: np.ndarray  # true velocity, m/s
    x_int: np.ndarray  # true integral of x since t = 0, m*s
    y_true: np.ndarray  # noise-free accelerometer sample, m/s^2
    y_meas: np.ndarray  # sample given to the estimator, m/s^2
    u: np.ndarray  # force computed at t[k] and held until t[k+1], N
    x_ref: np.ndarray
    xdot_ref: np.ndarray
    xddot_ref: np.ndarray
    x_int_ref: np.ndarray
    est_valid: np.ndarray  # bool
    est_x: np.ndarray
    est_xdot: np.ndarray
    est_x_int: np.ndarray
    est_x0: np.ndarray
    est_xdot0: np.ndarray
    x0: float  # true initial state
    xdot0: float
    noise_sigma: float  # m/s^2
    config: dict  # scenario, plant parameters, realised SNR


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


def simulate(plant: SliderPlant, scenario: Scenario) -> Trace:
    """Run the closed loop once.

    A noisy scenario first runs noise-free: sigma is set from that run's accelerometer power and
    the requested SNR (SPEC.md section 4), and the same sigma then drives the noisy run.
    """
    if scenario.noise_snr_db is None:
        return _run(plant, scenario, sigma=0.0)
    clean = _run(plant, scenario, sigma=0.0)
    sigma = sigma_for_snr(clean.y_true, scenario.noise_snr_db)
    trace = _run(plant, scenario, sigma=sigma)
    noise = trace.y_meas - trace.y_true
    # Against the noise-free run's signal this is the requested SNR, up to the draw. Against the
    # noisy run's own acceleration it is higher: the noisy force feeds through into y.
    trace.config["realised_snr_db"] = snr_db(clean.y_true, noise)
    trace.config["closed_loop_snr_db"] = snr_db(trace.y_true, noise)
    return trace


def _run(plant: SliderPlant, sc: Scenario, sigma: float) -> Trace:
    p = plant.params
    nstep, n, h = control_steps(sc, p.timestep)
    x0 = p.x0 if sc.x0 is None else sc.x0
    xdot0 = p.xdot0 if sc.xdot0 is None else sc.xdot0
    estimator = AlgebraicEstimator(
        p.a, p.b, EstimatorConfig(eps=sc.eps, t_max=sc.t_max, equations=EQUATION_SETS[sc.equations])
    )
    controller = PidController(p.mass, p.damping, p.stiffness, PidGains.from_poles(sc.poles), sc.law)
    noise = GaussianNoise(sigma, [sc.seed])
    t = np.arange(n + 1) * h
    ref = sc.reference(t)
    cols = {
        name: np.full(n + 1, np.nan)
        for name in ("x", "xdot", "y_true", "y_meas", "u", "est_x", "est_xdot", "est_x_int", "est_x0", "est_xdot0")
    }
    valid = np.zeros(n + 1, dtype=bool)

    plant.reset(x0, xdot0)
    u_held = 0.0  # the force acting before the first command
    for k in range(n + 1):
        y, x, xdot = plant.sense()
        e = noise.draw()[0] if sigma > 0 else 0.0
        y_meas = y + e
        est = estimator.update(t[k], y_meas, u_held / p.mass)
        u = float(controller(_ref_at(ref, k), est)[0])
        cols["x"][k], cols["xdot"][k], cols["y_true"][k], cols["y_meas"][k], cols["u"][k] = x, xdot, y, y_meas, u
        if est is not None:
            valid[k] = True
            cols["est_x"][k], cols["est_xdot"][k], cols["est_x_int"][k] = est.x[0], est.xdot[0], est.x_int[0]
            cols["est_x0"][k], cols["est_xdot0"][k] = est.x0[0], est.xdot0[0]
        if k < n:
            plant.step(u, nstep)
            u_held = u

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
        "versions": {"mujoco": mujoco.__version__, "accfb_mujoco": __version__},
    }
    return Trace(
        t=t,
        x=x,
        xdot=xdot,
        x_int=x_int,
        y_true=cols["y_true"],
        y_meas=cols["y_meas"],
        u=cols["u"],
        x_ref=ref.x,
        xdot_ref=ref.xdot,
        xddot_ref=ref.xddot,
        x_int_ref=ref.x_int,
        est_valid=valid,
        est_x=cols["est_x"],
        est_xdot=cols["est_xdot"],
        est_x_int=cols["est_x_int"],
        est_x0=cols["est_x0"],
        est_xdot0=cols["est_xdot0"],
        x0=x0,
        xdot0=xdot0,
        noise_sigma=sigma,
        config=config,
    )


def _ref_at(ref, k: int):
    from .reference import ReferenceSample

    return ReferenceSample(x=ref.x[k], xdot=ref.xdot[k], xddot=ref.xddot[k], x_int=ref.x_int[k])
