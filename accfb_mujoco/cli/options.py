"""The options several commands share, each defined once: its type, range, units and help text.

A command adds them with :func:`add` (or :func:`add_estimator` for the estimator's six,
:func:`add_model`, :func:`add_identification` for --identify and its prior and probe, and
:func:`add_memory_budget`); it may change an option's default or choices, never its help, so that ``accfb-sim --help``,
``accfb-mc --help``, ``accfb-sweep --help``, ``accfb-compare --help`` and ``accfb-estimate --help``
describe a shared option in the same words (a test checks it). A default is shown by the help
formatter after the text: the value, or for a default of None the ``absent`` phrase the command
gives (``noise-free``, ``the shipped slider.xml``). The defaults themselves come from
:class:`~accfb_mujoco.simulation.scenario.Scenario` (:func:`.inputs.default`), whose estimator
settings are :meth:`EstimatorConfig.recommended <accfb_mujoco.numerics.estimator.EstimatorConfig.recommended>`.
"""

from __future__ import annotations

import argparse

from ..model_files import shipped_models
from ..numerics.controller import LAWS
from ..numerics.equations import EQUATION_SETS
from ..numerics.general_slider import GENERAL
from ..numerics.noise import SEED_MAX, SNR_LIMIT_DB
from ..numerics.quadrature import QUADRATURES
from ..numerics.selftuning import MAX_PRIOR
from ..simulation.scenario import MAX_WINDOWS
from .common import UsageError, finite, model_option
from .inputs import default, model_facts, whole

SHIPPED_MODEL = (
    "slider, the shipped slider"  # what --model means when it is not given (the commands that run the slider)
)
ESTIMATOR = ("--equations", "--eps", "--t-max", "--windows", "--quadrature", "--max-std")


def eps_option(text: str):
    """An argparse type for ``--eps``: a finite time in s, or ``auto`` (chosen by the variance)."""
    if text == "auto":
        return "auto"
    try:
        return finite("--eps")(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(
            f"--eps must be a number in digits 0-9 (no _ between them), a time in s, or 'auto', got {text!r}"
        ) from None


# flag: (the Scenario field of its default or None, the add_argument keywords). No "default" here: see add().
SHARED: dict[str, tuple[str | None, dict]] = {
    "--model": (
        None,
        dict(
            metavar="MODEL",
            type=model_option,
            help=f"the plant's MJCF model: a shipped model's name ({', '.join(shipped_models())}) or a file's path; "
            "its masses in kg, damping in N*s/m, stiffness in N/m and timestep in s are read from it",
        ),
    ),
    "--equations": (
        "equations",
        dict(
            choices=[*EQUATION_SETS, GENERAL],
            help="equation set: 'paper' (eqs. (1)-(11)), 'integral' (y only inside integrals, noise-robust), "
            "'integral-bias' (also estimates a constant accelerometer bias in m/s^2) and, where listed, "
            "'general': the estimator of any linear plant (chains of carts), here on the slider (exact-zoh only)",
        ),
    ),
    "--eps": (
        "eps",
        dict(
            metavar="S",
            type=eps_option,
            help="epsilon in s: the window age from which estimates exist, at least one sample period and below "
            "--t-max; or 'auto' (with --max-std): each run's estimate is used from the first instant at which its "
            "predicted position standard deviation is at most --max-std m",
        ),
    ),
    "--max-std": (
        "max_std",
        dict(
            metavar="M",
            type=finite("--max-std"),
            help="with --eps auto: the largest predicted standard deviation in m of the position estimate that is "
            "used (> 0), from the accelerometer noise's sigma in m/s^2: the simulation's, or on a log --noise-std "
            "or the sigma estimated from the samples",
        ),
    ),
    "--t-max": (
        "t_max",
        dict(
            metavar="S",
            type=finite("--t-max"),
            help="window length in s: each estimation window restarts (time reset) at this age; the default keeps "
            "the supplying window at an age where P(t) is well conditioned for the shipped plant",
        ),
    ),
    "--windows": (
        "windows",
        dict(
            metavar="N",
            type=whole("--windows", 1, MAX_WINDOWS),
            help=f"staggered estimation windows (1 to {MAX_WINDOWS}), t_max/N s apart: with N >= 2 a window older "
            "than eps always supplies the estimate, and hand-overs are cross-faded; N = 1 is the paper's single "
            "window, blind for eps after each restart (the paper's figures use N = 1)",
        ),
    ),
    "--quadrature": (
        "quadrature",
        dict(
            choices=QUADRATURES,
            help="integration of the samples over each interval: 'exact-zoh' interpolates by the plant's own "
            "motion under the held force (exact for the model), 'trapezoid' is model-free and O(h^2)",
        ),
    ),
    "--noise-snr": (
        "noise_snr_db",
        dict(
            metavar="DB",
            type=finite("--noise-snr"),
            help="Gaussian accelerometer noise at this signal-to-noise ratio in dB, against the noise-free run's "
            f"signal, within ±{SNR_LIMIT_DB:.0f} dB",
        ),
    ),
    "--noise-std": (
        "noise_std",
        dict(
            metavar="M_PER_S2",
            type=finite("--noise-std"),
            help="instead of --noise-snr: Gaussian accelerometer noise of this standard deviation in m/s^2 "
            "(>= 0), the same for every accelerometer: a real sensor's noise does not scale with the signal",
        ),
    ),
    "--seed": (
        "seed",
        dict(
            metavar="S",
            type=whole("--seed", 0, SEED_MAX),
            help="seed of the noise and dropout streams; of run 0 when there are several runs (run k uses S + k)",
        ),
    ),
    "--duration": ("duration", dict(metavar="S", type=finite("--duration"), help="run length in s")),
    "--law": (
        "law",
        dict(choices=LAWS, help="control law: 'exact' pre-compensation, or 'paper' for eq. (13) as printed"),
    ),
    "--accel-bias": (
        "accel_bias",
        dict(
            metavar="M_PER_S2",
            type=finite("--accel-bias"),
            help="constant offset in m/s^2 added to the accelerometer, unknown to the estimators",
        ),
    ),
    "--drop-rate": (
        "drop_rate",
        dict(
            metavar="P",
            type=finite("--drop-rate"),
            help="probability in [0, 1) that a sample is lost (read as NaN; a rig does not send it), drawn with --seed",
        ),
    ),
    "--no-error-bars": (
        "error_bars",  # read as args.no_error_bars: True unless the flag is given (store_false)
        dict(
            action="store_false",
            help="do not compute the predicted standard deviation of every estimate (the ±2σ bands and "
            "their coverage). Their cost: about 4 %% of a noisy closed loop's step, and a process's first noisy "
            "run also builds their table, about as long as the run (20 s at 25 dB: 0.93 s of CPU against 0.41 s "
            "without); more with dropped samples. A noise-free run computes none anyway "
            "(default: computed)",
        ),
    ),
    "--workers": (
        None,
        dict(
            metavar="N",
            type=whole("--workers", 1, 1024),
            help="worker processes of the local Dask cluster (--scheduler local), at most the usable cores",
        ),
    ),
}


# the shared options every slider run reads into its Scenario (accfb-sim, accfb-mc)
RUN = ("--duration", *ESTIMATOR, "--law", "--seed", "--accel-bias", "--drop-rate", "--no-error-bars")


def scenario_fields(args, flags: tuple[str, ...] = RUN) -> dict:
    """The Scenario fields of the shared options ``flags``, read from the parsed ``args`` (field: value)."""
    if "--eps" in flags:
        check_eps(args)
    return {SHARED[flag][0]: getattr(args, flag[2:].replace("-", "_")) for flag in flags}


def check_eps(args) -> None:
    """Refuse --max-std without --eps auto, and --eps auto without --max-std, in one line."""
    auto, max_std = getattr(args, "eps", None) == "auto", getattr(args, "max_std", None)
    if max_std is not None and not auto:
        raise UsageError(f"--max-std {max_std:g} is used with --eps auto only (--eps {args.eps:g} is a fixed eps)")
    if auto and max_std is None:
        raise UsageError("--eps auto needs --max-std M: the largest predicted position standard deviation in m")
    if max_std is not None and not max_std > 0:
        raise UsageError(f"--max-std must be a standard deviation > 0 m, got {max_std:g}")


def add(parser, flag: str, *, absent: str | None = None, **changes) -> argparse.Action:
    """Add the shared option ``flag`` to ``parser`` (or an argument group).

    ``changes`` may set its ``default`` (else the Scenario field's), ``choices`` or ``nargs``; never
    its help. ``absent`` is what a default of None means, shown as the default in ``--help``.
    """
    if "help" in changes or set(changes) - {"default", "choices", "nargs"}:
        raise TypeError(f"{flag}: a shared option's help, type and metavar are the same in every command")
    field, keywords = SHARED[flag]
    changes.setdefault("default", default(field) if field else None)
    action = parser.add_argument(flag, **{**keywords, **changes})
    action.absent = absent
    return action


def add_estimator(parser, equations=None, **changes) -> None:
    """The estimator's options --equations, --eps, --t-max, --windows and --quadrature.

    ``equations``: the equation sets this command offers (default: all, 'general' too);
    ``changes``: per flag, the changes :func:`add` takes, as ``{"--equations": {"nargs": "+"}}``.
    """
    for flag in ESTIMATOR:
        extra = dict(changes.get(flag, {}))
        if flag == "--equations" and equations is not None:
            extra["choices"] = list(equations)
        if flag == "--max-std":
            extra.setdefault("absent", "none: the fixed --eps")
        add(parser, flag, **extra)


def add_model(parser, absent: str | None = SHIPPED_MODEL) -> argparse.Action:
    """``--model PATH``; ``absent``: the model a command runs without it (None: it needs one or --mass ...)."""
    return add(parser, "--model", absent=absent)


def add_control_period(parser) -> argparse.Action:
    """``--control-period S``: the sample and control period, its default the model's timestep (accfb-sim,
    accfb-control, accfb-rig: one help text)."""
    return parser.add_argument(
        "--control-period",
        metavar="S",
        type=finite("--control-period"),
        default=default("control_period"),
        help="sample and control period in s, a whole multiple of the model timestep "
        f"(default: the timestep{model_facts()['timestep']})",
    )


def add_connect_timeout(parser: argparse.ArgumentParser) -> None:
    """``--connect-timeout S``: how long an external Dask scheduler has to answer (accfb-sweep, accfb-mc)."""
    from ..sweeps.engine import CONNECT_TIMEOUT_S

    parser.add_argument(
        "--connect-timeout",
        metavar="S",
        type=finite("--connect-timeout"),
        default=CONNECT_TIMEOUT_S,
        help="with --scheduler tcp://HOST:PORT: seconds for the scheduler to answer as a Dask scheduler before "
        "the command gives up in one line (Ctrl-C and SIGTERM stop the wait at once)",
    )


def add_memory_budget(parser: argparse.ArgumentParser) -> None:
    """The ``--memory-budget`` option, shared by every command (see :mod:`accfb_mujoco.simulation.budget`)."""
    from ..simulation.budget import DEFAULT_FRACTION

    parser.add_argument(
        "--memory-budget",
        metavar="GIB",
        type=finite("--memory-budget"),
        default=None,
        help="refuse a run whose estimated memory exceeds this many GiB "
        f"(default: {100 * DEFAULT_FRACTION:.0f} %% of the memory available at start, from /proc/meminfo)",
    )


def add_identification(parser: argparse.ArgumentParser) -> None:
    """``--identify``, its prior (``--prior-mass``, ``--prior-damping``, ``--prior-stiffness``) and
    the probe that excites the plant for it (``--probe-rms``, ``--probe-min-hz``, ``--probe-max-hz``)."""
    add = parser.add_argument
    add(
        "--identify",
        action="store_true",
        help="identify m, c and k from the same samples and estimate the state with the identified model "
        "(self-tuning estimator: it keeps the prior until a trusted identification rejects it; dropped samples "
        "are joined over)",
    )
    for name, unit, metavar, low in (
        ("mass", "kg", "KG", "> 0"),
        ("damping", "N*s/m", "N_S_PER_M", ">= 0"),
        ("stiffness", "N/m", "N_PER_M", "> 0"),
    ):
        add(
            f"--prior-{name}",
            metavar=metavar,
            type=finite(f"--prior-{name}"),
            default=default(f"prior_{name}"),
            help=f"with --identify: the prior {name} in {unit}, {low} and at most {MAX_PRIOR:g} "
            "(default: the model's own)",
        )
    add(
        "--probe-rms",
        metavar="M",
        type=finite("--probe-rms"),
        default=default("probe_rms"),
        help="add a probing signal of this RMS in m to the reference: sinusoids over --probe-min-hz to "
        "--probe-max-hz that excite the plant, so that --identify learns m, c, k better (default: "
        "%(default)s, none)",
    )
    add(
        "--probe-min-hz",
        metavar="HZ",
        type=finite("--probe-min-hz"),
        default=default("probe_min_hz"),
        help="with --probe-rms: the probe's lowest frequency in Hz (default: %(default)s; choose the band from "
        "about half the plant's natural frequency sqrt(k/m)/2pi to ten times it)",
    )
    add(
        "--probe-max-hz",
        metavar="HZ",
        type=finite("--probe-max-hz"),
        default=default("probe_max_hz"),
        help="with --probe-rms: the probe's highest frequency in Hz, below half the control rate "
        "(default: %(default)s)",
    )
