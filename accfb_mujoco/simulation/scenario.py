"""One closed-loop run's settings: :class:`Scenario`, and its control grid on a model's timestep."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ..numerics.controller import PidGains
from ..numerics.equations import EQUATION_SETS
from ..numerics.estimator import EstimatorConfig
from ..numerics.reference import make_reference

_DEFAULT = EstimatorConfig.recommended()  # the estimator settings of a scenario default to this preset


@dataclass(frozen=True)
class Scenario:
    """One closed-loop run (SI units).

    duration : run length in s; samples at 0, T, 2T, ..., duration.
    control_period : T in s, a whole multiple of the model timestep (None: the timestep).
    eps, t_max, windows : estimator window settings (see EstimatorConfig; defaults: its recommended preset).
    equations : name of the equation set.
    quadrature : "exact-zoh" or "trapezoid" (see accfb_mujoco.numerics.quadrature).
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
    eps: float = _DEFAULT.eps
    t_max: float = _DEFAULT.t_max
    windows: int = _DEFAULT.windows
    equations: str = _DEFAULT.equations.name
    quadrature: str = _DEFAULT.quadrature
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
        if self.duration <= self.eps:
            raise ValueError(f"duration {self.duration} s must exceed eps = {self.eps} s, or no estimate would exist")
        if not (isinstance(self.seed, (int, np.integer)) and self.seed >= 0):
            raise ValueError(f"seed must be a whole number >= 0, got {self.seed}")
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
