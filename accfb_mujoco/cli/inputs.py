"""The commands' inputs: option types with ranges, defaults from the dataclasses, checks naming the option.

Every numeric option has a validated range. What needs no model is refused by its argparse
type or by :class:`~accfb_mujoco.simulation.scenario.Scenario`; what depends on the model (the
timestep, the plant's coefficients) by :func:`check_runs`, before anything runs. A refusal is
one line naming the option, exit status 2 (see ``common.run_command``).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from dataclasses import replace

from ..numerics.general_estimator import GeneralEstimator, choose_config
from ..numerics.general_slider import GENERAL
from ..numerics.noise import check_seeds
from ..simulation import budget
from ..simulation.estimators import estimator_config
from ..simulation.plant import ModelError, Plant, conditioning, load_plant
from ..simulation.scenario import (
    CHAIN_DURATION,
    Scenario,
    SettingError,
    check_scenario,
    control_steps,
    setting_defaults,
)
from .common import UsageError

# The command-line option of each Scenario field (accfb-sweep names its SNR option --snr).
OPTION_OF = {
    "duration": "--duration",
    "control_period": "--control-period",
    "eps": "--eps",
    "max_std": "--max-std",
    "t_max": "--t-max",
    "windows": "--windows",
    "equations": "--equations",
    "quadrature": "--quadrature",
    "law": "--law",
    "reference": "--reference",
    "noise_snr_db": "--noise-snr",
    "noise_std": "--noise-std",
    "seed": "--seed",
    "accel_bias": "--accel-bias",
    "drop_rate": "--drop-rate",
    "x0": "--x0",
    "xdot0": "--v0",
    "poles": "poles",
    "identify": "--identify",
    "prior_mass": "--prior-mass",
    "prior_damping": "--prior-damping",
    "prior_stiffness": "--prior-stiffness",
    "probe_rms": "--probe-rms",
    "probe_min_hz": "--probe-min-hz",
    "probe_max_hz": "--probe-max-hz",
}


def default(field: str):
    """The default of a :class:`Scenario` field: the single source of every command's defaults."""
    return setting_defaults()[field]


def whole(option: str, low: int = 0, high: int | None = None) -> Callable[[str], int]:
    """An argparse type: a whole number in [low, high], or a one-line error naming ``option``."""

    def parse(text: str) -> int:
        shown = text if len(text) <= 40 else f"{text[:20]}…({len(text)} characters)"
        try:
            if "_" in text or not text.isascii():  # int() reads "1_0" as 10 and "２" as 2
                raise ValueError
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{option} must be a whole number in digits 0-9 (no _ between them), got {shown!r}"
            ) from None
        if value < low or (high is not None and value > high):
            allowed = f"from {low} to {high}" if high is not None else f"at least {low}"
            raise argparse.ArgumentTypeError(f"{option} must be a whole number {allowed}, got {shown}")
        return value

    return parse


def identification_fields(args) -> dict:
    """The Scenario fields of the identification options (:func:`.options.add_identification`)."""
    return dict(
        identify=args.identify,
        prior_mass=args.prior_mass,
        prior_damping=args.prior_damping,
        prior_stiffness=args.prior_stiffness,
        probe_rms=args.probe_rms,
        probe_min_hz=args.probe_min_hz,
        probe_max_hz=args.probe_max_hz,
    )


def scenario(options: dict[str, str] | None = None, **fields) -> Scenario:
    """A :class:`Scenario`; a refused setting becomes a UsageError naming its option."""
    try:
        return Scenario(**fields)
    except SettingError as exc:
        raise UsageError(f"{option_of(exc.field, options)}: {exc}") from None
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def option_of(field: str, options: dict[str, str] | None = None) -> str:
    """The command-line option of a Scenario setting (``options`` overriding a command's own names)."""
    return (options or {}).get(field, OPTION_OF.get(field, field))


def check_seed_range(seed: int, n_runs: int, option: str = "--seed") -> None:
    """Refuse a first seed whose run seeds seed, ..., seed + n_runs - 1 leave the generator's range."""
    try:
        check_seeds(seed, n_runs)
    except ValueError as exc:
        raise UsageError(f"{option}: {exc}") from None


def check_out_name(path) -> None:
    """Refuse an output path the recorder cannot be given: it must be valid UTF-8 (Rerun takes a str)."""
    try:
        str(path).encode("utf-8")
    except UnicodeEncodeError:
        raise UsageError(f"--out path is not valid UTF-8, which the recorder needs: {str(path)!r}") from None


def check_runs(prog: str, scenarios: list[Scenario], model, options: dict[str, str] | None = None) -> Plant:
    """Load and check the model, check every scenario against it, warn of poor conditioning.

    Returns the plant. Warnings (one line each, on stderr) do not stop the run.
    """
    plant = load_plant(model)
    for sc in scenarios:
        try:
            check_scenario(sc, plant.params)
        except SettingError as exc:
            raise UsageError(f"{option_of(exc.field, options)}: {exc}") from None
    seen = set()
    for sc in scenarios:
        key = (sc.equations, sc.eps, sc.t_max, sc.windows, min(sc.duration, sc.t_max))
        if key in seen:
            continue
        seen.add(key)
        c = conditioning(plant.params, sc)
        if c.warning:
            print(f"{prog}: warning: {c.warning}", file=sys.stderr)
    return plant


def model_facts() -> dict[str, str]:
    """The shipped model's timestep and initial state, as help-text suffixes (empty if it cannot load)."""
    try:
        p = load_plant().params
    except Exception:  # a broken installation must still print --help
        return {"timestep": "", "x0": "", "xdot0": ""}
    return {
        "timestep": f", {p.timestep:g} s in the shipped model",
        "x0": f", {p.x0:g} m in the shipped model",
        "xdot0": f", {p.xdot0:g} m/s in the shipped model",
    }


# --- a model that is not a single slider (a chain of carts): accfb-sim's and accfb-mc's shared inputs ---


def refuse_unhonoured(args, parser, honoured: tuple[str, ...]) -> None:
    """Refuse every option changed from its default that a chain's run does not honour (``honoured``).

    ``--equations general``, the estimator a chain runs, is accepted too.
    """
    defaults = parser.parse_args([])
    changed = [k for k, v in vars(args).items() if k not in honoured and v != getattr(defaults, k)]
    if getattr(args, "equations", None) == GENERAL and "equations" in changed:
        changed.remove("equations")  # the general estimator is what this path runs
    if changed:
        refused = ", ".join("--" + k.replace("_", "-") for k in changed)
        raise UsageError(f"{args.model} is not a single slider: the general path does not honour {refused}")


def _typed_duration(parser, argv) -> float | None:
    """The --duration typed on the command line (abbreviated or not), or None: the chains' default then differs."""
    default = parser.get_default("duration")
    parser.set_defaults(duration=None)
    try:
        return parser.parse_args(argv).duration
    finally:
        parser.set_defaults(duration=default)


def noise_fields(args, parser=None, argv=None, std_given: bool | None = None) -> dict:
    """The Scenario's ``noise_snr_db`` and ``noise_std`` of --noise-snr and --noise-std.

    Where --noise-snr has a default (accfb-mc, accfb-sweep: 25 dB), a standard deviation (--noise-std,
    or ``std_given``: a sweep's axis of noise_std) replaces it unless --noise-snr was typed too (both:
    the Scenario refuses them in one line).
    """
    snr, std = args.noise_snr, getattr(args, "noise_std", None)
    given = std is not None if std_given is None else std_given
    if given and snr is not None and parser is not None and parser.get_default("noise_snr") is not None:
        default = parser.get_default("noise_snr")
        parser.set_defaults(noise_snr=None)
        try:
            snr = parser.parse_args(argv).noise_snr  # as typed (abbreviated or not), or None
        finally:
            parser.set_defaults(noise_snr=default)
    return {"noise_snr_db": snr, "noise_std": std}


def noise_label(sc: Scenario) -> str:
    """The noise of a run as a table's label names it: "25 dB", "σ = 0.1 m/s²" or "noise-free"."""
    if sc.noise_std is not None:
        return f"σ = {sc.noise_std:g} m/s²"
    return "noise-free" if sc.noise_snr_db is None else f"{sc.noise_snr_db:g} dB"


def chain_scenario(prog: str, args, parser, argv, plant: Plant, nstep: int = 1) -> Scenario:
    """The chain scenario of the options, every value checked against the model before anything runs."""
    h = nstep * plant.params.timestep
    typed = _typed_duration(parser, argv)
    duration = CHAIN_DURATION if typed is None else typed
    auto = chain_eps(args, parser)
    # the library's checks of every setting, as for the slider (a refusal names its option)
    sc = scenario(
        duration=duration,
        control_period=None if nstep == 1 else h,
        **noise_fields(args, parser, argv),
        accel_bias=args.accel_bias,
        drop_rate=args.drop_rate,
        seed=args.seed,
        equations=GENERAL,
        eps=None,
        t_max=None,
        error_bars=getattr(args, "no_error_bars", True),  # --no-error-bars (store_false), where a command has it
    )
    try:
        control_steps(sc, plant.params.timestep)
    except SettingError as exc:
        raise UsageError(f"{option_of(exc.field)}: {exc}") from None
    s = plant.system
    probe = budget.general_table_bytes(s.n + (s.p if args.accel_bias else 0), s.c, s.p, 0.0, h)
    budget.check(
        probe, args.memory_budget, f"choosing eps by conditioning at {h:g} s per sample", "lengthen --control-period"
    )
    try:
        cfg, warning = choose_config(plant.system, h, bias=bool(args.accel_bias))
    except ValueError as exc:
        why = f" at --control-period {h:g} s (a shorter period samples more)" if nstep > 1 else ""
        raise ModelError(f"{args.model}: {exc}{why}") from None
    warning = warning or plant.observability.warning  # one line: the conditioning's, which says more
    if warning:
        print(f"{prog}: warning: {args.model}: {warning}", file=sys.stderr)
    if auto:  # t_max and the windows chosen by conditioning, eps by the variance (from the guard on)
        return replace(sc, eps="auto", max_std=args.max_std, t_max=cfg.t_max, windows=cfg.windows)
    if not duration > cfg.eps:
        raise UsageError(
            f"--duration must exceed eps = {cfg.eps:g} s (chosen by conditioning for {args.model}, "
            f"at {h:g} s per sample), got {duration:g}"
        )
    return replace(sc, eps=cfg.eps, t_max=cfg.t_max, windows=cfg.windows)


def chain_eps(args, parser) -> bool:
    """Whether a chain's run has --eps auto (with --max-std, checked as the slider's): a chain's eps is
    chosen by conditioning, so of --eps only 'auto' is honoured (a number is refused in one line)."""
    from .options import check_eps  # (options imports this module)

    eps = getattr(args, "eps", None)
    if eps is None:
        return False
    check_eps(args)
    if eps != "auto" and eps != parser.get_default("eps"):
        raise UsageError(
            f"{args.model} is not a single slider: the general path does not honour --eps {eps:g} (its eps is "
            "chosen by conditioning; --eps auto with --max-std M is honoured)"
        )
    return eps == "auto"


def _chain_period(plant: Plant, sc: Scenario) -> float:
    return control_steps(sc, plant.params.timestep)[2]


def build_chain_estimator(args, plant: Plant, sc: Scenario) -> None:
    """Build (and keep, for the run) the estimator's tables once the budget allows them; refuse an unobservable bias."""
    try:
        cfg = estimator_config(plant, sc)
        GeneralEstimator(plant.system, _chain_period(plant, sc), replace(cfg, max_std=None) if cfg.auto else cfg, 1)
    except ValueError as exc:
        raise ModelError(f"{args.model}: {exc}") from None


def chain_table_bytes(plant: Plant, sc: Scenario) -> int:
    """Bytes of the general estimator's tables of a chain's run (its memory budget)."""
    s, cfg = plant.system, estimator_config(plant, sc)
    states = s.n + (s.p if cfg.bias else 0)
    return budget.general_table_bytes(states, s.c, s.p, cfg.t_max, _chain_period(plant, sc))
