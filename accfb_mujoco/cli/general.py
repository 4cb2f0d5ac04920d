"""``accfb-sim`` and ``accfb-mc`` on a model that is not a single slider: the general path (chains of carts).

``accfb-sim`` and ``accfb-mc`` load the model once and take this path for a plant that is not one
cart with one accelerometer (``Plant.scalar`` False). :func:`run_general` runs one closed loop of
:mod:`accfb_mujoco.simulation.chain_loop` and writes the chain recording; :func:`run_general_mc`
runs a Monte Carlo of :mod:`accfb_mujoco.simulation.montecarlo` and writes its recording.
Each honours the options that apply (``SIM_OPTIONS``, ``MC_OPTIONS``; ``--equations general``,
the estimator this path runs, is accepted too); any other option changed from its default is
refused in one line. eps and t_max are chosen by conditioning for the model (not options here);
with ``--accel-bias`` the estimator also estimates a bias per accelerometer.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..numerics.chain_signals import rms_table, rms_window
from ..numerics.general_estimator import GeneralEstimator, choose_config
from ..numerics.general_slider import GENERAL
from ..numerics.noise import check_seeds
from ..recording import chain as chain_recording
from ..recording import chain_montecarlo as chain_mc_recording
from ..simulation import budget
from ..simulation.chain_loop import run_chain, samples, summary
from ..simulation.estimators import estimator_config
from ..simulation.montecarlo import BLOCK_RUNS, run_monte_carlo
from ..simulation.plant import (
    TIMESTEP_RESOLUTION,
    ModelError,
    Plant,
)
from ..simulation.scenario import CHAIN_DURATION, Scenario, SettingError, control_steps
from .common import UsageError, check_not_inputs, check_writable
from .inputs import option_of, scenario
from .progress import ProgressBar

SIM_OPTIONS = (
    "model",
    "out",
    "out_dir",
    "duration",
    "noise_snr",
    "seed",
    "accel_bias",
    "drop_rate",
    "control_period",
    "spawn",
    "memory_budget",
)
MC_OPTIONS = (
    "model",
    "out",
    "runs",
    "seed",
    "noise_snr",
    "duration",
    "accel_bias",
    "drop_rate",
    "keep_runs",
    "memory_budget",
)


def _refuse_others(args, parser, honoured: tuple[str, ...]) -> None:
    defaults = parser.parse_args([])
    changed = [k for k, v in vars(args).items() if k not in honoured and v != getattr(defaults, k)]
    if getattr(args, "equations", None) == GENERAL and "equations" in changed:
        changed.remove("equations")  # the general estimator is what this path runs
    if changed:
        refused = ", ".join("--" + k.replace("_", "-") for k in changed)
        raise UsageError(f"{args.model} is not a single slider: the general path does not honour {refused}")


def _duration(parser, argv) -> float | None:
    """The --duration typed on the command line (abbreviated or not), or None: the chains' default then differs."""
    default = parser.get_default("duration")
    parser.set_defaults(duration=None)
    try:
        return parser.parse_args(argv).duration
    finally:
        parser.set_defaults(duration=default)


def _scenario(prog: str, args, parser, argv, plant: Plant, nstep: int = 1) -> Scenario:
    """The chain scenario of the options, every value checked against the model before anything runs."""
    h = nstep * plant.params.timestep
    typed = _duration(parser, argv)
    duration = CHAIN_DURATION if typed is None else typed
    # the library's checks of every setting, as for the slider (a refusal names its option)
    sc = scenario(
        duration=duration,
        control_period=None if nstep == 1 else h,
        noise_snr_db=args.noise_snr,
        accel_bias=args.accel_bias,
        drop_rate=args.drop_rate,
        seed=args.seed,
        equations=GENERAL,
        eps=None,
        t_max=None,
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
    if not duration > cfg.eps:
        raise UsageError(
            f"--duration must exceed eps = {cfg.eps:g} s (chosen by conditioning for {args.model}, "
            f"at {h:g} s per sample), got {duration:g}"
        )
    return replace(sc, eps=cfg.eps, t_max=cfg.t_max, windows=cfg.windows)


def _period(plant: Plant, sc: Scenario) -> float:
    return control_steps(sc, plant.params.timestep)[2]


def _build_estimator(args, plant: Plant, sc: Scenario) -> None:
    """Build (and keep, for the run) the estimator's tables once the budget allows them; refuse an unobservable bias."""
    try:
        GeneralEstimator(plant.system, _period(plant, sc), estimator_config(plant, sc), 1)
    except ValueError as exc:
        raise ModelError(f"{args.model}: {exc}") from None


def _tables(plant: Plant, sc: Scenario) -> int:
    s, cfg = plant.system, estimator_config(plant, sc)
    states = s.n + (s.p if cfg.bias else 0)
    return budget.general_table_bytes(states, s.c, s.p, cfg.t_max, _period(plant, sc))


def _bias_line(est_bias: np.ndarray, valid: np.ndarray, true: float) -> str | None:
    if not np.any(np.isfinite(est_bias[valid])):
        return None
    return (
        f"estimated accelerometer bias at the end: {', '.join(f'{b:.6g}' for b in est_bias[-1])} m/s^2 (true {true:g})"
    )


def run_general(args, parser, argv, plant: Plant) -> tuple[Path, str, bool]:
    """Run and record one closed loop on the general path; return (output path, figures text, diverged).

    ``argv`` is the command line that gave ``args`` (an unset --duration means the chains' 6 s).
    """
    _refuse_others(args, parser, SIM_OPTIONS)
    h = plant.params.timestep
    nstep = 1
    if args.control_period is not None:
        nstep = int(round(args.control_period / h)) if 0 < args.control_period / h < 2**62 else 0
        if nstep < 1 or abs(nstep * h - args.control_period) > 1e-9 * max(h, 1.0):
            raise UsageError(
                f"--control-period must be a whole multiple of the model's timestep {h:g} s, "
                f"got {args.control_period:g}"
            )
        rate = float(np.max(np.abs(np.linalg.eigvals(plant.system.A))))
        if rate * nstep * h > TIMESTEP_RESOLUTION:  # the model timestep's own rule (plant)
            raise UsageError(
                f"--control-period {args.control_period:g} s is too long for the plant: its fastest "
                f"mode (|s| = {rate:.3g} 1/s) needs a period of at most "
                f"{TIMESTEP_RESOLUTION / rate:.3g} s"
            )
    sc = _scenario("accfb-sim", args, parser, argv, plant, nstep)
    n_samples = samples(plant, sc)
    need = budget.chain_sim_bytes(n_samples, plant.system.n, plant.system.p, sc.windows, _tables(plant, sc))
    budget.check(
        need,
        args.memory_budget,
        f"a run of {n_samples:,} control instants",
        f"shorten --duration or lengthen --control-period ({nstep * h:g} s)",
    )
    _build_estimator(args, plant, sc)
    out = Path(args.out) if args.out else Path(args.out_dir) / f"{Path(args.model).stem}.rrd"
    check_writable(out)
    check_not_inputs({"--out": out}, {"--model": args.model})
    tr = run_chain(plant, sc)
    chain_recording.write(tr, out)
    s = summary(tr)
    cfg = estimator_config(plant, sc)
    lo, hi = rms_window(sc.duration)
    sel = (tr.t >= max(lo, cfg.eps) - 1e-12) & tr.est_valid
    rms = np.sqrt(np.mean((tr.x[0, sel] - tr.est_x[0, sel]) ** 2, axis=0))
    lines = [
        f"wrote {out}",
        f"eps = {cfg.eps:g} s, t_max = {cfg.t_max:g} s (chosen by conditioning)",
        f"max position error over t >= eps: {s['position_max_m'][0]:.3g} m",
        f"max velocity error over t >= eps: {s['velocity_max_m_s'][0]:.3g} m/s",
        f"RMS position error over {lo:g}-{hi:g} s: "
        + ", ".join(f"{j} {v:.3g} m" for j, v in zip(tr.config["joints"], rms, strict=True)),
        f"tracking error of {tr.config['joints'][tr.controlled]} at {tr.t[-1]:g} s: {s['tracking_end_m'][0]:+.3g} m",
    ]
    if sc.drop_rate:
        lines.append(f"dropped samples: {tr.config['dropped_samples'][0]} of {tr.t.size}")
    bias = _bias_line(tr.est_bias[0], tr.est_valid, sc.accel_bias)
    if bias:
        lines.append(bias)
    diverged = bool(tr.config["diverged_runs"]) or not (np.all(np.isfinite(tr.x)) and np.all(np.isfinite(tr.xdot)))
    if diverged:
        lost = np.flatnonzero(~np.isfinite(tr.u[0]))
        when = f" at t = {tr.t[lost[0]]:.6g} s" if lost.size else ""
        print(
            f"accfb-sim: warning: run general (seed {sc.seed}) diverged{when}: the commanded force left "
            "MuJoCo's range; the recording is written, exit status 3",
            file=sys.stderr,
        )
    return out, "\n".join(lines), diverged


def run_general_mc(args, parser, argv, plant: Plant) -> str:
    """accfb-mc on the general path: a batched Monte Carlo of the chain, its recording; returns the text."""
    _refuse_others(args, parser, MC_OPTIONS)
    try:
        check_seeds(args.seed, args.runs)
    except ValueError as exc:
        raise UsageError(f"--seed: {exc}") from None
    sc = _scenario("accfb-mc", args, parser, argv, plant)
    n_samples = samples(plant, sc)
    need = budget.chain_mc_bytes(
        args.runs, n_samples, plant.system.n, plant.system.p, BLOCK_RUNS, _tables(plant, sc), args.keep_runs
    )
    reduce = "use fewer --runs or a shorter --duration" + (", or drop --keep-runs" if args.keep_runs else "")
    budget.check(need, args.memory_budget, f"{args.runs:,} runs of {n_samples:,} control instants", reduce)
    _build_estimator(args, plant, sc)
    out = Path(args.out)
    check_writable(out)
    check_not_inputs({"--out": out}, {"--model": args.model})
    bar = ProgressBar(f"{args.runs} runs")
    result, traces = run_monte_carlo(sc, args.runs, args.model, args.keep_runs, progress=bar)
    bar.close()
    unstable = result.config["unstable_runs"]
    if unstable:
        print(
            f"accfb-mc: warning: {unstable} of {args.runs} runs diverged (force out of range or a cart past "
            "100 m); they count in the table",
            file=sys.stderr,
        )
    label = (
        f"{GENERAL}, {args.noise_snr:g} dB"
        + (f", bias {sc.accel_bias:g} m/s²" if sc.accel_bias else "")
        + (f", drop rate {sc.drop_rate:g}" if sc.drop_rate else "")
    )
    table = rms_table(result, label)
    cfg = estimator_config(plant, sc)
    seeds = f"{args.runs} runs of {Path(args.model).name}, seeds {args.seed}–{args.seed + args.runs - 1}"
    head = f"{seeds}; eps = {cfg.eps:g} s, t_max = {cfg.t_max:g} s (chosen by conditioning)"
    chain_mc_recording.write(result, out, f"{head}\n\n{table}", traces)
    return f"wrote {out}\n{head}\n\n{table}"
