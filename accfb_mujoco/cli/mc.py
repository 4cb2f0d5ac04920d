"""``accfb-mc``: Monte Carlo statistics of the closed loop over noise draws (``accfb-sweep``'s options too).

Run:  accfb-mc --runs 1000 --noise-snr 25 --seed 1 --out recordings/mc.rrd
      rerun --bind 127.0.0.1 recordings/mc.rrd

All N runs of ``accfb-mc`` step together in one MuJoCo model holding N sliders, generated from
the MJCF file with MjSpec; run k uses seed S + k and equals the single run with that seed. A model
that is not a single slider (a chain of carts) takes the general path (:func:`run_chain_mc`): N copies
of the chain in blocks, bands per cart.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from .. import recording
from ..numerics.chain_signals import rms_table as chain_rms_table
from ..numerics.general_slider import GENERAL
from ..numerics.metrics import RMS_WINDOW, rms_window_note
from ..numerics.noise import check_seeds
from ..numerics.statistics import SIGNALS, error_bar_table, rms_table
from ..recording import chain_montecarlo as chain_mc_recording
from ..simulation import budget, messages
from ..simulation.estimators import estimator_config
from ..simulation.figures import FIG3_SNR_DB
from ..simulation.loop import samples
from ..simulation.montecarlo import BLOCK_RUNS, run_monte_carlo
from ..simulation.plant import Plant, load_plant
from . import options
from .common import (
    Parser,
    UsageError,
    check_connect_timeout,
    check_memory_mc,
    check_memory_split_mc,
    check_not_inputs,
    check_scenarios,
    check_workers,
    check_writable,
    run_command,
)
from .inputs import (
    build_chain_estimator,
    chain_scenario,
    chain_table_bytes,
    check_out_name,
    check_runs,
    check_seed_range,
    identification_fields,
    noise_fields,
    noise_label,
    refuse_unhonoured,
    scenario,
    whole,
)
from .progress import ProgressBar

MAX_RUNS = 100_000  # in one process: the per-run RMS (and --keep-runs, --identify) keep N values
MAX_SPLIT_RUNS = 10**9  # accfb-mc --scheduler: statistics merged from histograms, memory bounded in N
RMS_SPAN = f"{RMS_WINDOW[0]:g}-{RMS_WINDOW[1]:g} s"
NOISE_SNR_DB = FIG3_SNR_DB  # accfb-mc and accfb-sweep: the noise of Fig. 3 unless told
WORKERS = "the cores this process may use"  # --workers absent
# the options a chain's Monte Carlo honours (any other changed from its default is refused in one line)
CHAIN_OPTIONS = (
    "eps",  # "auto" only, with --max-std (cli/inputs.chain_scenario refuses a number)
    "max_std",
    "model",
    "out",
    "runs",
    "seed",
    "noise_snr",
    "noise_std",
    "duration",
    "accel_bias",
    "drop_rate",
    "keep_runs",
    "memory_budget",
    "scheduler",
    "no_error_bars",
    "workers",
    "connect_timeout",
)


def _common(p: argparse.ArgumentParser, runs: int, sweep: bool = False) -> None:
    options.add(p, "--noise-std", absent="--noise-snr's noise")
    add = p.add_argument
    if sweep:
        add(
            "--runs",
            metavar="N",
            type=whole("--runs", 1, MAX_RUNS),
            default=runs,
            help=f"runs per setting (1 to {MAX_RUNS}), each with its own noise stream",
        )
    else:
        add(
            "--runs",
            metavar="N",
            type=whole("--runs", 1, MAX_SPLIT_RUNS),
            default=runs,
            help=f"number of runs, each with its own noise stream: 1 to {MAX_RUNS} in this process, up to "
            f"{MAX_SPLIT_RUNS:.0e} with --scheduler",
        )
    options.add(p, "--seed")
    # accfb-sweep: several equation sets are swept, as --grid equations=... (default: see SWEEP_EQUATIONS)
    options.add_estimator(p, **({"--equations": {"nargs": "+", "default": None}} if sweep else {}))
    options.add(p, "--law")
    options.add(p, "--duration")
    options.add(p, "--accel-bias")
    options.add(p, "--drop-rate")
    options.add(p, "--no-error-bars")
    options.add_model(p)
    options.add_memory_budget(p)


def _scenario(args, **overrides):
    return scenario(**(options.scenario_fields(args) | overrides))


def diverged_note(config: dict) -> str:
    """ ", K of N runs diverged" for a table label, or "" when none did."""
    k = int(config.get("diverged_runs", 0))
    return f", {k} of {config.get('n_runs', '?')} runs diverged" if k else ""


def mc_parser() -> argparse.ArgumentParser:
    p = Parser(
        prog="accfb-mc",
        description="Run N noisy closed loops in one batched MuJoCo simulation and record the distribution "
        "of the estimation and tracking errors over time (mean, p5, p50, p95) and of their per-run RMS "
        f"over {RMS_SPAN}. Memory grows with N + T unless --keep-runs keeps every trace. Runs whose loop "
        "diverged are counted on stderr and in the table's label. A model that is not a single slider "
        "(--model chain2) takes the general path: the same for every cart, RMS over the second "
        "half of the run (default 6 s), honouring --runs, --seed, --noise-snr, --noise-std, --duration, --accel-bias "
        "(then estimated), --drop-rate, --no-error-bars, --keep-runs, --memory-budget, --scheduler, --out and "
        "--eps auto with --max-std (the largest position std over the carts).",
    )
    options.add(p, "--noise-snr", default=NOISE_SNR_DB)
    _common(p, runs=1000)
    p.add_argument(
        "--keep-runs",
        action="store_true",
        help="also keep every run's trace in memory (N x T) and record each run's position estimation error",
    )
    options.add_identification(p)
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        default="none",
        help="run the blocks of runs as tasks on Dask, with memory bounded whatever --runs: local (a "
        "cluster on this machine's cores, on 127.0.0.1) or tcp://HOST:PORT; the percentiles then "
        "come from merged histograms, each with its error bound in the configuration",
    )
    options.add_connect_timeout(p)
    options.add(p, "--workers", absent=WORKERS)
    p.add_argument("--out", metavar="FILE.rrd", default="recordings/mc.rrd", help="the recording to write")
    return p


def _check_split(args, split: bool) -> None:
    """The options of accfb-mc --scheduler: N beyond one process' reach only there; no per-run data there."""
    if not split:
        if args.workers is not None:
            raise UsageError("--workers sets up --scheduler local's cluster: not without it")
        if args.runs > MAX_RUNS:
            raise UsageError(
                f"--runs: at most {MAX_RUNS:,} in this process (per-run data grow with N); up to "
                f"{MAX_SPLIT_RUNS:.0e} with --scheduler local or tcp://HOST:PORT"
            )
        return
    check_connect_timeout(args.connect_timeout)
    if args.scheduler == "local":
        check_workers(args.workers)
    if args.scheduler != "local":
        from ..sweeps.engine import EngineError, check_address

        try:
            check_address(args.scheduler)
        except EngineError as exc:
            raise UsageError(str(exc)) from None
        if args.workers is not None:
            raise UsageError("--workers sets up --scheduler local's cluster: not with an address")
    for option, given in (("--keep-runs", args.keep_runs), ("--identify", args.identify)):
        if given:
            raise UsageError(
                f"{option} keeps N values per run, against --scheduler's memory bounded in N: use one of the two"
            )


def mc_main(argv: list[str] | None = None) -> int:
    parser = mc_parser()
    args = parser.parse_args(argv)
    messages.install("accfb-mc")

    def body() -> str:
        split = args.scheduler != "none"
        plant = load_plant(args.model)  # compiled once for the command (plant.compiled_model)
        if not plant.scalar:  # not one cart with one accelerometer: chains take the general path
            return run_chain_mc(args, parser, argv, plant, split)
        _check_split(args, split)
        check_seed_range(args.seed, args.runs)
        sc = _scenario(args, **noise_fields(args, parser, argv), **identification_fields(args))
        check_runs("accfb-mc", [sc], args.model)  # a bad model or setting is reported before anything runs
        timestep = check_scenarios([sc], args.model)
        if split:
            workers = _local_workers(args)
            check_memory_split_mc(sc, timestep, args.memory_budget, workers, n_runs=args.runs)
        else:
            check_memory_mc(sc, args.runs, timestep, args.memory_budget, keep_runs=args.keep_runs)
        out = Path(args.out)
        check_out_name(out)
        check_writable(out)
        check_not_inputs({"--out": out}, {"--model": args.model})
        result, traces = _monte_carlo(args, sc, split)
        note = diverged_note(result.config)
        if note:
            print(f"accfb-mc: warning: {note[2:]}; their RMS is inf in the table", file=sys.stderr)
        if result.config.get("eps_auto_warning"):  # eps auto: some runs never reached --max-std
            print(f"accfb-mc: warning: {result.config['eps_auto_warning']}", file=sys.stderr)
        info = result.config.get("identification")
        if info is not None and info["excited_runs"] < args.runs:
            print(
                f"accfb-mc: warning: --identify: {args.runs - info['excited_runs']} of {args.runs} runs never "
                "trusted their identification of m, c, k and kept the prior",
                file=sys.stderr,
            )
        table = rms_table({f"{args.equations}, {noise_label(sc)}{note}": result})
        bars = error_bar_table(result)
        if bars is not None:
            table = f"{table}\n\n{bars}"
        _say_why_no_bars(result, bars, sc)
        seeds = f"{args.runs} runs, seeds {args.seed}–{args.seed + args.runs - 1}"
        recording.write_mc(result, out, SIGNALS, f"{seeds}\n\n{table}", traces)
        if (note := rms_window_note(sc.duration)) is not None:  # after the run: errors come first
            print(f"accfb-mc: warning: {note}", file=sys.stderr)
        return f"wrote {out}\n\n{table}"

    return run_command("accfb-mc", body)


def _local_workers(args) -> int:
    """The worker processes a local cluster starts (--workers, default the usable cores); 0 for a scheduler's."""
    return (args.workers or len(os.sched_getaffinity(0))) if args.scheduler == "local" else 0


def _monte_carlo(args, sc, split: bool):
    """The Monte Carlo of ``sc`` on --model, with a progress bar: in this process, or its blocks as tasks of
    --scheduler's engine when ``split`` (no per-run traces then); an engine's failure is a usage error."""
    bar = ProgressBar(f"{args.runs} runs")
    try:
        if not split:
            return run_monte_carlo(sc, args.runs, args.model, args.keep_runs, progress=bar)
        from ..sweeps.engine import EngineError, open_engine
        from ..sweeps.large_mc import run_split_monte_carlo

        try:
            with open_engine(args.scheduler, args.workers, connect_timeout=args.connect_timeout) as engine:
                return run_split_monte_carlo(engine, sc, args.runs, args.model, progress=bar), None
        except EngineError as exc:
            raise UsageError(str(exc)) from None
    finally:
        bar.close()


def _say_why_no_bars(result, bars: str | None, sc) -> None:
    """One line when the error bars were computed but no instant has a predicted σ in every run (the
    self-tuning estimator's while a sample dropped before a run's first estimate is still to be
    found): the ±2σ table and the coverage tab are left out, not silently. With eps auto the
    never-reached warning says it already."""
    if bars is None and result.coverage and sc.estimator.max_std is None:
        print(
            "accfb-mc: note: no instant has a predicted standard deviation in every run, so the ±2σ table "
            "and the coverage are left out (with --identify: samples dropped before a run's std was known)",
            file=sys.stderr,
        )


def run_chain_mc(args, parser, argv, plant: Plant, split: bool = False) -> str:
    """accfb-mc on a model that is not a single slider: a batched Monte Carlo of the chain (its blocks as
    tasks of --scheduler's engine when ``split``), its recording; returns the text."""
    refuse_unhonoured(args, parser, CHAIN_OPTIONS)
    _check_split(args, split)
    try:
        check_seeds(args.seed, args.runs)
    except ValueError as exc:
        raise UsageError(f"--seed: {exc}") from None
    sc = chain_scenario("accfb-mc", args, parser, argv, plant)
    n_samples = samples(plant, sc)
    n, p, tables = plant.system.n, plant.system.p, chain_table_bytes(plant, sc)
    if split:
        workers = _local_workers(args)
        budget.check_memory_split_chain_mc(args.runs, n_samples, n, p, tables, args.memory_budget, workers)
    else:
        need = budget.chain_mc_bytes(args.runs, n_samples, n, p, BLOCK_RUNS, tables, args.keep_runs)
        reduce = "use fewer --runs or a shorter --duration" + (", or drop --keep-runs" if args.keep_runs else "")
        budget.check(need, args.memory_budget, f"{args.runs:,} runs of {n_samples:,} control instants", reduce)
    build_chain_estimator(args, plant, sc)
    out = Path(args.out)
    check_writable(out)
    check_not_inputs({"--out": out}, {"--model": args.model})
    result, traces = _monte_carlo(args, sc, split)
    if result.config.get("eps_auto_warning"):  # eps auto: some runs never reached --max-std, or were given up
        print(f"accfb-mc: warning: {result.config['eps_auto_warning']}", file=sys.stderr)
    unstable = result.config["unstable_runs"]
    if unstable:
        print(
            f"accfb-mc: warning: {unstable} of {args.runs} runs diverged (force out of range or a cart past "
            "100 m); they count in the table",
            file=sys.stderr,
        )
    label = (
        f"{GENERAL}, {noise_label(sc)}"
        + (f", bias {sc.accel_bias:g} m/s²" if sc.accel_bias else "")
        + (f", drop rate {sc.drop_rate:g}" if sc.drop_rate else "")
    )
    table = chain_rms_table(result, label)
    # the ratio of the empirical to the predicted sigma at the start of the RMS window (after the move)
    bars = error_bar_table(result, ratio_at=result.config["rms_window_s"][0])
    if bars is not None:
        table = f"{table}\n\n{bars}"
    _say_why_no_bars(result, bars, sc)
    cfg = estimator_config(plant, sc)
    seeds = f"{args.runs} runs of {Path(args.model).name}, seeds {args.seed}–{args.seed + args.runs - 1}"
    eps = f"eps auto (max_std = {cfg.max_std:g} m)" if cfg.auto else f"eps = {cfg.eps:g} s"
    head = f"{seeds}; {eps}, t_max = {cfg.t_max:g} s (chosen by conditioning)"
    chain_mc_recording.write(result, out, f"{head}\n\n{table}", traces)
    return f"wrote {out}\n{head}\n\n{table}"


if __name__ == "__main__":
    sys.exit(mc_main())
