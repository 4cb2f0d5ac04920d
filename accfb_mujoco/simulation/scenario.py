"""One closed-loop run's settings: :class:`Scenario`, and its control grid on a model's timestep.

Every setting has a validated range. Those that need no model are checked when a
:class:`Scenario` is made; :func:`check_scenario` checks the rest against a plant (its
timestep, its coefficients). A refused setting raises :class:`SettingError`, which names the
field, so that a command can name its own option.
"""

from __future__ import annotations

import typing
from dataclasses import asdict, dataclass, fields, replace

import numpy as np

from ..numerics.config import AUTO_MIN_AGE, check_auto
from ..numerics.controller import DEFAULT_POLES, PidGains
from ..numerics.equations import EQUATION_SETS
from ..numerics.estimator import EstimatorConfig
from ..numerics.general_estimator import GeneralEstimatorConfig
from ..numerics.general_slider import GENERAL
from ..numerics.noise import SEED_MAX, check_snr
from ..numerics.reference import Multisine, make_reference
from ..numerics.selftuning import check_prior
from .plant import MAX_VALUE, PlantParams, initial_state_problem

MAX_PHYSICS_STEPS = 10**9  # physics steps in one run: about an hour of mj_step, the ceiling of a sane run
CHAIN_DURATION = 6.0  # s: a chain's default run (its reference moves over 0-2 s)
MAX_WINDOWS = 1000  # every window is updated at every sample: a step's cost grows with their number


_PROBE_BAND = {"probe_min_hz": 0.2, "probe_max_hz": 3.0}  # Hz: the probe's default band (Scenario's defaults)


class SettingError(ValueError):
    """A setting out of its range; ``field`` names the Scenario field."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field


_DEFAULT = EstimatorConfig.recommended()  # the estimator settings of a scenario default to this preset


@dataclass(frozen=True)
class EstimatorSettings:
    """The estimator of a run, one nested configuration for every model (SI units).

    eps, t_max, windows : the window settings (see EstimatorConfig; defaults: its recommended preset).
        With ``equations="general"``, eps and t_max may both be None: chosen by conditioning for the
        plant at the control period (:func:`~accfb_mujoco.numerics.general_estimator.recommended_config`).
    equations : name of the equation set, or "general" for the general estimator of any linear plant
        (:mod:`accfb_mujoco.numerics.general_slider`; exact-zoh only, no identification). A chain of
        more than one cart runs the general estimator, estimating a bias per accelerometer when the
        scenario has ``accel_bias``.
    quadrature : "exact-zoh" or "trapezoid" (see accfb_mujoco.numerics.quadrature).
    max_std : with ``eps="auto"``, the largest predicted position std in m of a used estimate
        (EstimatorConfig's max_std; with ``equations="general"`` GeneralEstimatorConfig's, on a chain
        the largest over the carts; the loop gives the estimator the simulation's sigma); eps then becomes the guard
        ``AUTO_MIN_AGE``, and on a chain t_max may be None (chosen by conditioning). None: the fixed eps.

    :class:`Scenario` checks these settings with the rest (some depend on the run's duration).
    """

    eps: float | None = _DEFAULT.eps
    t_max: float | None = _DEFAULT.t_max
    windows: int = _DEFAULT.windows
    equations: str = _DEFAULT.equations.name
    quadrature: str = _DEFAULT.quadrature
    max_std: float | None = None

    def __post_init__(self) -> None:
        if isinstance(self.eps, str):
            try:
                check_auto(self.eps, self.max_std)
            except ValueError as exc:  # eps "auto" is right: its max_std is missing or wrong
                raise SettingError("max_std" if self.eps == "auto" else "eps", str(exc)) from None
            object.__setattr__(self, "eps", AUTO_MIN_AGE)  # the guard: the variance decides
        if self.max_std is not None:
            try:
                check_auto(self.eps, self.max_std)
            except ValueError as exc:
                raise SettingError("max_std", str(exc)) from None


ESTIMATOR_FIELDS = tuple(f.name for f in fields(EstimatorSettings))


@dataclass(frozen=True, init=False)
class Scenario:
    """One closed-loop run on any model, the slider or a chain of carts (SI units).

    Made from keywords: every field below, and the estimator's settings either nested
    (``estimator=EstimatorSettings(...)``) or flat (``eps=...``, ``equations=...``: they replace the
    nested ones). :meth:`as_dict` and :func:`setting_defaults` give the flat settings, as commands,
    sweeps and recordings name them.

    duration : run length in s; samples at 0, T, 2T, ..., duration.
    control_period : T in s, a whole multiple of the model timestep (None: the timestep).
    estimator : the estimator and its windows (:class:`EstimatorSettings`); read its settings as
        ``scenario.eps``, ``scenario.equations``, ... too.
    law : "exact" or "paper" (see controller).
    poles : closed-loop poles in 1/s: the slider's PID; a chain's flat-output tracking places its
        n + 1 poles all at the one value these share (they must then be equal).
    reference : "step" (0 -> 1 m over 1 s, then hold) or "periodic" (0 -> 1 -> 0 m every 4 s).
    distance, move_duration : a chain's reference: its controlled cart goes 0 -> distance m over
        0 -> move_duration s (:class:`~accfb_mujoco.numerics.flatness.FlatTracking`).
    probe_rms : RMS in m of a probing signal added to the reference (0: none), to excite the plant
        for identification; probe_min_hz, probe_max_hz : its band in Hz
        (:class:`~accfb_mujoco.numerics.reference.Multisine`).
    noise_snr_db : requested SNR in dB; None for a noise-free run.
    noise_std : instead, the accelerometer noise's absolute standard deviation in m/s^2, the same
        for every accelerometer (a real sensor's sigma does not scale with the signal); None: none,
        or the SNR's. Not both.
    seed : seed of the noise and dropout streams.
    accel_bias : constant accelerometer offset in m/s^2, unknown to the estimator.
    drop_rate : probability that a sample is dropped (read as NaN).
    x0, xdot0 : initial state in m and m/s; None takes the model's keyframe.
    identify : identify m, c, k from the samples and estimate the state with the identified model
        (the self-tuning estimator of accfb_mujoco.numerics.selftuning).
    prior_mass, prior_damping, prior_stiffness : its prior model in kg, N*s/m, N/m; None takes the
        plant's own value. Only with ``identify``.
    error_bars : whether a noisy run's estimator carries the predicted standard deviation of every
        estimate (the recordings' ±2σ bands; about a fifth more estimator time); noise-free: none.
    """

    duration: float = 2.0
    control_period: float | None = None
    estimator: EstimatorSettings = EstimatorSettings()
    law: str = "exact"
    poles: tuple[float, float, float] = DEFAULT_POLES
    reference: str = "step"
    probe_rms: float = 0.0
    probe_min_hz: float = _PROBE_BAND["probe_min_hz"]
    probe_max_hz: float = _PROBE_BAND["probe_max_hz"]
    noise_snr_db: float | None = None
    noise_std: float | None = None
    seed: int = 1
    accel_bias: float = 0.0
    drop_rate: float = 0.0
    x0: float | None = None
    xdot0: float | None = None
    identify: bool = False
    prior_mass: float | None = None
    prior_damping: float | None = None
    prior_stiffness: float | None = None
    distance: float = 1.0
    move_duration: float = 2.0
    error_bars: bool = True

    def __init__(self, **settings) -> None:
        flat = {name: settings.pop(name) for name in ESTIMATOR_FIELDS if name in settings}
        estimator = settings.pop("estimator", None) or EstimatorSettings()
        if not isinstance(estimator, EstimatorSettings):
            raise TypeError(f"estimator must be an EstimatorSettings, got {type(estimator).__name__}")
        unknown = sorted(set(settings) - set(_OWN_DEFAULTS))
        if unknown:
            raise TypeError(f"Scenario got unexpected settings {unknown}")
        for name, default in _OWN_DEFAULTS.items():
            object.__setattr__(self, name, settings.get(name, default))
        object.__setattr__(self, "estimator", replace(estimator, **flat) if flat else estimator)
        self.__post_init__()

    eps = property(lambda self: self.estimator.eps, doc="the estimator's eps in s (None: by conditioning)")
    t_max = property(lambda self: self.estimator.t_max, doc="the estimator's t_max in s (None: by conditioning)")
    windows = property(lambda self: self.estimator.windows, doc="the estimator's number of windows")
    equations = property(lambda self: self.estimator.equations, doc="the estimator's equation set, by name")
    quadrature = property(lambda self: self.estimator.quadrature, doc="the estimator's quadrature")

    @classmethod
    def for_chain(cls, **fields) -> Scenario:
        """A scenario with a chain's defaults: ``CHAIN_DURATION`` s, the general estimator, eps and
        t_max chosen by conditioning for the plant (each overridden by ``fields``)."""
        return cls(**({"duration": CHAIN_DURATION, "equations": GENERAL, "eps": None, "t_max": None} | fields))

    def __post_init__(self) -> None:
        if not (np.isfinite(self.duration) and self.duration > 0):
            raise SettingError("duration", f"duration must be a finite time > 0 s, got {self.duration}")
        if self.eps is None or self.t_max is None:
            auto = self.estimator.max_std is not None  # a chain's eps "auto": its t_max may be left to the conditioning
            if not ((self.eps is None or auto) and self.t_max is None and self.equations == GENERAL):
                raise SettingError(
                    "eps", f"eps and t_max may be left to the conditioning (None) together, with '{GENERAL}' only"
                )
        elif self.duration <= self.eps:
            raise SettingError(
                "duration", f"duration {self.duration} s must exceed eps = {self.eps} s, or no estimate would exist"
            )
        if not (isinstance(self.seed, (int, np.integer)) and 0 <= self.seed <= SEED_MAX):
            raise SettingError("seed", f"seed must be a whole number from 0 to {SEED_MAX}, got {self.seed}")
        if self.control_period is not None and not (np.isfinite(self.control_period) and self.control_period > 0):
            raise SettingError(
                "control_period", f"control period must be a finite time > 0 s, got {self.control_period}"
            )
        if self.equations not in EQUATION_SETS and self.equations != GENERAL:
            raise SettingError(
                "equations", f"equations must be one of {[*EQUATION_SETS, GENERAL]}, got {self.equations!r}"
            )
        if self.noise_snr_db is not None:
            _wrap("noise_snr_db", check_snr, self.noise_snr_db)
        if self.noise_std is not None:
            if self.noise_snr_db is not None:
                raise SettingError(
                    "noise_std",
                    "the noise is set either by its SNR in dB or by its standard deviation in m/s^2: give one",
                )
            if not (np.isfinite(self.noise_std) and 0 <= self.noise_std <= MAX_VALUE):
                raise SettingError(
                    "noise_std",
                    f"the noise's standard deviation must be a finite value from 0 to {MAX_VALUE:g} m/s^2, "
                    f"got {self.noise_std}",
                )
        if not (np.isfinite(self.accel_bias) and abs(self.accel_bias) <= MAX_VALUE):
            raise SettingError(
                "accel_bias",
                f"the accelerometer bias must be finite and at most {MAX_VALUE:g} m/s^2 in magnitude "
                f"(MuJoCo's bound on a sane value), got {self.accel_bias}",
            )
        if not (np.isfinite(self.drop_rate) and 0 <= self.drop_rate < 1):
            raise SettingError("drop_rate", f"the drop rate must be a probability in [0, 1), got {self.drop_rate}")
        for name in ("x0", "xdot0"):
            value = getattr(self, name)
            if value is not None and not (np.isfinite(value) and abs(value) <= MAX_VALUE):
                raise SettingError(name, f"{name} must be finite and at most {MAX_VALUE:g} in magnitude, got {value}")
        if not (isinstance(self.windows, (int, np.integer)) and 1 <= self.windows <= MAX_WINDOWS):
            raise SettingError("windows", f"windows must be a whole number from 1 to {MAX_WINDOWS}, got {self.windows}")
        if self.eps is not None and not (np.isfinite(self.eps) and self.eps > 0):
            raise SettingError("eps", f"eps must be a finite time > 0 s, got {self.eps}")
        if self.eps is not None and self.t_max is not None and not (np.isfinite(self.t_max) and self.t_max > self.eps):
            raise SettingError("t_max", f"t_max must be a finite time > eps = {self.eps} s, got {self.t_max}")
        if not (np.isfinite(self.move_duration) and self.move_duration > 0):
            raise SettingError("move_duration", f"move_duration must be a finite time > 0 s, got {self.move_duration}")
        if not (np.isfinite(self.distance) and abs(self.distance) <= MAX_VALUE):
            raise SettingError("distance", f"distance must be finite, at most {MAX_VALUE:g} m, got {self.distance}")
        self._check_identification()
        if self.equations == GENERAL:
            self._check_general()
        else:
            _wrap("windows", self.estimator_config)  # the windows' stagger against eps, the quadrature
        _wrap("reference", make_reference, self.reference)
        self._check_probe()
        _wrap("poles", PidGains.from_poles, self.poles)

    def _check_identification(self) -> None:
        if not isinstance(self.identify, (bool, np.bool_)):
            raise SettingError("identify", f"identify must be True or False, got {self.identify!r}")
        priors = {"mass": self.prior_mass, "damping": self.prior_damping, "stiffness": self.prior_stiffness}
        for name, value in priors.items():
            if value is None:
                continue
            if not self.identify:
                raise SettingError(f"prior_{name}", f"a prior {name} is used only when identifying m, c, k")
            given = {n: 1.0 for n in priors} | {name: value}  # check this one alone
            _wrap(f"prior_{name}", check_prior, given["mass"], given["damping"], given["stiffness"])

    def _check_probe(self) -> None:
        if not (np.isfinite(self.probe_rms) and 0 <= self.probe_rms <= MAX_VALUE):
            raise SettingError(
                "probe_rms", f"the probe RMS must be a finite length from 0 to {MAX_VALUE:g} m, got {self.probe_rms}"
            )
        if self.probe_rms == 0:  # no probe: a band of its own is a mistake, as a prior without identify
            for name in ("probe_min_hz", "probe_max_hz"):
                if getattr(self, name) != _PROBE_BAND[name]:
                    raise SettingError(name, "a probe band is used only with a probe (probe_rms > 0)")
            return
        for name in ("probe_min_hz", "probe_max_hz"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise SettingError(name, f"the probe band's ends must be finite frequencies > 0 Hz, got {value}")
        if not self.probe_min_hz < self.probe_max_hz:
            raise SettingError(
                "probe_max_hz", f"the probe band must go up: {self.probe_min_hz} Hz to {self.probe_max_hz} Hz"
            )

    def probe(self) -> Multisine | None:
        """The probing signal added to the reference, or None without one (``probe_rms`` 0)."""
        if self.probe_rms == 0:
            return None
        return Multisine(self.probe_rms, self.probe_min_hz, self.probe_max_hz)

    def reference_trajectory(self):
        """The reference x*(t) of the run: the named ``reference`` plus the probe, if any."""
        return make_reference(self.reference, self.probe())

    def _check_general(self) -> None:
        if self.quadrature != "exact-zoh":
            raise SettingError(
                "quadrature",
                f"the '{GENERAL}' estimator integrates through the plant's exact "
                f"zero-order hold: quadrature {self.quadrature!r} applies to the slider's equation "
                "sets only",
            )
        if self.identify:
            raise SettingError(
                "identify",
                f"the identification of m, c, k runs with the slider's equation sets "
                f"{list(EQUATION_SETS)}, not '{GENERAL}'",
            )
        if self.eps is not None and self.t_max is not None:
            _wrap("windows", self.general_config)  # the windows' stagger against eps

    def prior(self, params: PlantParams) -> tuple[float, float, float]:
        """The prior (m, c, k) of the self-tuning estimator: the given values, else the plant's own."""
        return (
            params.mass if self.prior_mass is None else self.prior_mass,
            params.damping if self.prior_damping is None else self.prior_damping,
            params.stiffness if self.prior_stiffness is None else self.prior_stiffness,
        )

    def estimator_config(self) -> EstimatorConfig:
        """The slider estimator's settings (not for ``equations="general"``: see :meth:`general_config`)."""
        if self.equations == GENERAL:
            raise ValueError(f"equations '{GENERAL}' has no slider estimator settings: use general_config()")
        return EstimatorConfig(
            eps=self.eps,
            t_max=self.t_max,
            equations=EQUATION_SETS[self.equations],
            quadrature=self.quadrature,
            windows=self.windows,
            max_std=self.estimator.max_std,
        )

    def general_config(self, bias: bool = False) -> GeneralEstimatorConfig:
        """The general estimator's settings for ``equations="general"``: eps, t_max and windows as given
        (not chosen by conditioning: see :func:`~accfb_mujoco.simulation.estimators.estimator_config`),
        estimating a bias per accelerometer if ``bias``."""
        if self.eps is None or self.t_max is None:
            raise ValueError(
                "eps and t_max are chosen by conditioning for a plant: see simulation.estimators.estimator_config"
            )
        return GeneralEstimatorConfig(
            eps=self.eps, t_max=self.t_max, windows=self.windows, bias=bias, max_std=self.estimator.max_std
        )

    def as_dict(self) -> dict:
        """The flat settings (the estimator's among them), as a recording's configuration keeps them:
        ``Scenario(**scenario.as_dict())`` is the scenario again."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "estimator"}
        return out | asdict(self.estimator)


_OWN_DEFAULTS = {f.name: f.default for f in fields(Scenario) if f.name != "estimator"}


def setting_defaults() -> dict:
    """Every setting of a scenario by its flat name, with its default: the single source of every
    command's defaults."""
    return _OWN_DEFAULTS | {f.name: f.default for f in fields(EstimatorSettings)}


def setting_hints() -> dict:
    """Every setting of a scenario by its flat name, with its type."""
    own = {k: v for k, v in typing.get_type_hints(Scenario).items() if k != "estimator"}
    return own | typing.get_type_hints(EstimatorSettings)


def _wrap(field: str, check, *args):
    try:
        return check(*args)
    except SettingError:
        raise
    except ValueError as exc:
        raise SettingError(field, str(exc)) from None


def control_steps(scenario: Scenario, timestep: float) -> tuple[int, int, float]:
    """(physics steps per control period, number of control intervals, control period in s).

    Refuses (:class:`SettingError`) a period that is not a whole multiple of the timestep, a
    duration that is not a whole number of periods, and a run of more than ``MAX_PHYSICS_STEPS``.
    """
    if not (np.isfinite(timestep) and timestep > 0):
        raise ValueError(f"the model timestep must be a finite time > 0 s, got {timestep}")
    period = scenario.control_period or timestep
    ratio = period / timestep
    if not ratio <= MAX_PHYSICS_STEPS:
        raise SettingError(
            "control_period",
            f"control period {period:g} s is more than {MAX_PHYSICS_STEPS:g} model timesteps of {timestep:g} s",
        )
    nstep = round(ratio)
    if nstep < 1 or abs(nstep * timestep - period) > 1e-9 * period:
        raise SettingError(
            "control_period", f"control period {period} s is not a whole multiple of the model timestep {timestep} s"
        )
    period = nstep * timestep
    count = scenario.duration / period
    if not count * nstep <= MAX_PHYSICS_STEPS:
        raise SettingError(
            "duration",
            f"duration {scenario.duration:g} s is {count * nstep:.3g} physics steps of {timestep:g} s; a run may "
            f"have at most {MAX_PHYSICS_STEPS:g}, so at most {MAX_PHYSICS_STEPS * timestep:.6g} s at this timestep",
        )
    n = round(count)
    if n < 1 or abs(n * period - scenario.duration) > 1e-9 * scenario.duration:
        raise SettingError(
            "duration", f"duration {scenario.duration} s is not a whole number of control periods {period} s"
        )
    return nstep, n, period


def check_scenario(scenario: Scenario, params: PlantParams) -> tuple[int, int, float]:
    """Check the settings that depend on the plant; return :func:`control_steps`.

    Besides the control grid: eps must span at least one control period (the first estimate
    needs a sample interval), the windows' stagger t_max/N too (each window starts on its own
    sample), and the initial state must be one MuJoCo keeps (see ``plant.initial_state_problem``).
    """
    nstep, n, period = control_steps(scenario, params.timestep)
    if scenario.eps is None or scenario.t_max is None:
        raise SettingError("eps", "the slider loop needs eps and t_max: only a chain's are chosen by conditioning")
    if scenario.eps < period * (1 - 1e-9):
        raise SettingError("eps", f"eps = {scenario.eps:g} s must be at least one control period, {period:g} s")
    if scenario.t_max / scenario.windows < period * (1 - 1e-9):
        raise SettingError(
            "windows",
            f"{scenario.windows} windows start t_max/N = {scenario.t_max / scenario.windows:g} s apart, less than "
            f"one control period {period:g} s: at most {int(scenario.t_max / period)} windows for t_max = "
            f"{scenario.t_max:g} s",
        )
    nyquist = 0.5 / period
    if scenario.probe_rms > 0 and not scenario.probe_max_hz < nyquist:
        raise SettingError(
            "probe_max_hz",
            f"the probe's top frequency {scenario.probe_max_hz:g} Hz must be below half the control rate, "
            f"{nyquist:g} Hz, or the samples alias it",
        )
    x0 = params.x0 if scenario.x0 is None else scenario.x0
    xdot0 = params.xdot0 if scenario.xdot0 is None else scenario.xdot0
    problem = initial_state_problem(params, x0, xdot0)
    if problem:
        raise SettingError("xdot0" if problem.startswith("xdot0") else "x0", problem)
    if scenario.identify:
        for name, value in zip(("mass", "damping", "stiffness"), scenario.prior(params), strict=True):
            if getattr(scenario, f"prior_{name}") is None:  # the plant's own value as the prior: it must be one
                given = {"mass": 1.0, "damping": 1.0, "stiffness": 1.0} | {name: value}  # this one alone
                try:
                    check_prior(given["mass"], given["damping"], given["stiffness"])
                except ValueError as exc:
                    raise SettingError(f"prior_{name}", f"the model's own {name} cannot be the prior: {exc}") from None
    return nstep, n, period
