"""``accfb-sweep``: a parameter study, a Monte Carlo per point of a grid of settings, on Dask.

Run:  accfb-sweep --grid noise_snr_db=10,20,30 eps=0.02,0.05,0.1 equations=paper,integral \\
                  --runs 500 --results sweep.parquet --out sweep.rrd
      accfb-sweep --snr 10 20 30 --equations paper integral --scheduler tcp://127.0.0.1:8786
      rerun --bind 127.0.0.1 sweep.rrd

Every setting runs ``--runs`` closed loops with seeds S, S + 1, ... as ``accfb-mc`` does; the
per-run figures of a setting are summarised exactly (median, p5, p95, mean), so the table is
the same bits whether it ran in process, on a local cluster of any size or on a remote one.
A chain model (``--model chain2``) runs ``accfb-mc --model``'s Monte Carlo at each setting, with
per-cart figures (``<joint>/<figure>``); the options a chain does not honour are refused.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
from pathlib import Path

import numpy as np

from .. import __version__, recording
from ..model_files import model_file
from ..numerics.general_estimator import choose_config
from ..numerics.metrics import RMS_WINDOW, rms_window_note
from ..numerics.noise import check_seeds
from ..numerics.statistics import SIGNALS, rms_label
from ..simulation import budget, messages
from ..simulation.loop import samples as chain_samples
from ..simulation.montecarlo import blocks
from ..simulation.plant import load_plant
from ..simulation.scenario import control_steps
from ..sweeps import grid as grid_
from ..sweeps.engine import EngineError, Job, open_engine
from ..sweeps.results import ResultsError, ResultsTable
from ..sweeps.results import owned as owned_results
from ..sweeps.tasks import BLOCK_RUNS, DIVERGED, FIGURES, STATISTICS, block_runs, chain_fields, model_kind
from . import options
from .common import (
    EXIT_SOME_FAILED,
    Parser,
    UsageError,
    check_connect_timeout,
    check_memory_sweep,
    check_not_inputs,
    check_workers,
    check_writable,
    finite,
    run_command,
)
from .inputs import (
    OPTION_OF,
    _typed_duration,
    chain_eps,
    chain_table_bytes,
    check_out_name,
    check_runs,
    default,
    identification_fields,
    noise_fields,
    refuse_unhonoured,
    whole,
)
from .mc import CHAIN_OPTIONS, NOISE_SNR_DB, WORKERS, _common
from .progress import ProgressBar

SWEEP_EQUATIONS = ("paper", "integral")  # the default grid: the paper's set against the recommended one
SWEEP_SNR_DB = (10.0, 15.0, 20.0, 25.0, 30.0, 40.0)
RMS_SPAN = f"{RMS_WINDOW[0]:g}-{RMS_WINDOW[1]:g} s"
# the options a chain's sweep honours: accfb-mc's for a chain, and the sweep's own
CHAIN_SWEEP_OPTIONS = (
    *CHAIN_OPTIONS,
    "grid",
    "snr",
    "scheduler",
    "connect_timeout",
    "workers",
    "dashboard",
    "runs_per_task",
    "results",
    "resume",
)


def sweep_parser() -> argparse.ArgumentParser:
    fields = ", ".join(sorted(grid_.KINDS))
    p = Parser(
        prog="accfb-sweep",
        description="A Monte Carlo at every point of a grid of settings: the median, p5, p95 and mean of each "
        f"run's RMS errors over {RMS_SPAN} (and of whether it diverged), printed as a table, stored as a tidy "
        "Parquet table and recorded as plots against each swept field. The tasks (a setting x a block of "
        "seeds) run on a Dask cluster: by default a local one on this machine's cores. --equations and --snr "
        "take several values, each an axis of the grid (as --grid equations=... noise_snr_db=...); a swept "
        "field replaces its single-valued option, such as --noise-snr, in every setting. A chain model (--model "
        "chain2) runs accfb-mc --model chain2's Monte Carlo at each setting: figures per cart (<joint>/<figure>), "
        "RMS over the second half of each run, eps and t_max chosen by conditioning; it sweeps duration, "
        "noise_snr_db, accel_bias, drop_rate and seed.",
        epilog=f"Exit status {EXIT_SOME_FAILED}: some settings were refused or failed (one line each on stderr); "
        "the others' results were written.",
    )
    add = p.add_argument
    add(
        "--grid",
        metavar="FIELD=V1,V2",
        nargs="+",
        action="extend",
        default=None,
        help=f"axes of the grid, first axis slowest; FIELD is one of {fields}; numbers in SI units, none for "
        "an unset value (noise-free, the model's own), true/false, poles as a:b:c (default, without "
        "--grid, --snr or --equations: equations="
        + ",".join(SWEEP_EQUATIONS)
        + " noise_snr_db="
        + ",".join(f"{v:g}" for v in SWEEP_SNR_DB)
        + ")",
    )
    add(
        "--snr",
        metavar="DB",
        type=finite("--snr"),
        nargs="+",
        default=None,
        help="SNRs in dB to sweep: the same as --grid noise_snr_db=...",
    )
    options.add(p, "--noise-snr", default=NOISE_SNR_DB)  # of every setting, unless noise_snr_db is swept
    _common(p, runs=200, sweep=True)
    options.add_identification(p)
    add(
        "--scheduler",
        metavar="ADDRESS",
        default="local",
        help="where the tasks run: local (a cluster started and stopped by the command, on 127.0.0.1), "
        "tcp://HOST:PORT for a running Dask scheduler, or none for this process",
    )
    options.add_connect_timeout(p)
    options.add(p, "--workers", absent=WORKERS)
    add(
        "--dashboard",
        metavar="PORT",
        type=whole("--dashboard", 1, 65535),
        default=None,
        help="serve the local cluster's dashboard on 127.0.0.1:PORT (needs bokeh; default: no dashboard)",
    )
    add(
        "--runs-per-task",
        metavar="N",
        type=whole("--runs-per-task", 1, BLOCK_RUNS),
        default=None,
        help="runs simulated together in one task (default: about a second and a half of work, "
        f"at most {BLOCK_RUNS}); the results do not depend on it",
    )
    add(
        "--results",
        metavar="FILE.parquet",
        default=None,
        help="write the tidy table (one row per setting and figure) here, as settings finish",
    )
    add("--resume", action="store_true", help="skip the settings already in --results, keep them in it")
    add("--out", metavar="FILE.rrd", default="recordings/sweep.rrd", help="the recording to write")
    return p


def _chain_models(args, axes: list[grid_.Axis]) -> str | None:
    """The models as typed if every model of the sweep (--model or --grid model=...) is a chain, else None."""
    models = next((a.values for a in axes if a.field == grid_.MODEL), (args.model,))
    try:
        chains = all(m is not None and model_kind(model_file(m)) == "chain" for m in models)
    except ValueError:  # a name no shipped model has: the grid's checks report it
        return None
    return ", ".join(models) if chains else None


def _axes(args, chain: bool = False) -> tuple[list[grid_.Axis], list[str]]:
    """The axes of --grid, --equations and --snr (default: equations x SNR; SNR for a chain), and one line
    per bad value."""
    axes, lines = grid_.read_grid(args.grid or [])
    for option, field, values in (("--equations", "equations", args.equations), ("--snr", "noise_snr_db", args.snr)):
        if values is None:
            continue
        if any(a.field == field for a in axes):
            lines.append(f"{option} and --grid {field}=... sweep the same field: give one")
            continue
        twice = sorted({grid_.format_value(field, v) for v in values if values.count(v) > 1})
        if twice:
            lines.append(f"{option} lists {', '.join(twice)} more than once: each setting once")
        axes.append(grid_.Axis(field, tuple(dict.fromkeys(values)), option))
    # the SNR's default axis, unless a standard deviation sets the noise (--noise-snr then None)
    snr = [] if args.noise_snr is None else [grid_.Axis("noise_snr_db", SWEEP_SNR_DB)]
    if chain and not any(a.field != grid_.MODEL for a in axes) and not lines:
        axes += snr  # a chain runs one estimator
    if not axes and not lines:
        axes = [grid_.Axis("equations", SWEEP_EQUATIONS), *snr]
    for a in axes:
        if a.field == "seed":
            lines += [f"{a.where(s)}: {e}" for s in a.values if (e := _seed_problem(s, args.runs))]
    return axes, lines


def _seed_problem(seed: int, runs: int) -> str | None:
    try:
        check_seeds(seed, runs)
    except ValueError as exc:
        return str(exc)
    return None


# the shared options every setting reads into its Scenario: a slider run's (as accfb-sim and accfb-mc) and
# --noise-snr, --noise-std; --equations, which takes several values here, is an axis
SETTING = (*options.RUN, "--noise-snr", "--noise-std")


def _base(args, axes, duration: float | None = None, chain: bool = False) -> dict:
    """The Scenario fields of the options, for every setting; the swept ones are replaced per setting.

    A chain's: the fields it honours (:func:`~accfb_mujoco.sweeps.tasks.chain_fields`), ``duration``
    as typed (None: the chains' default).
    """
    fields = options.scenario_fields(args, SETTING) | identification_fields(args)
    fields["equations"] = default("equations")  # several values here: an axis (each setting's own)
    swept = {a.field for a in axes}
    if "seed" not in swept and (problem := _seed_problem(args.seed, args.runs)):
        raise UsageError(f"--seed: {problem}")
    return chain_fields(fields | {"duration": duration}) if chain else fields


def _meta(base: dict, axes, model, runs: int) -> dict:
    swept = {a.field for a in axes}
    shared = {k: v for k, v in base.items() if k not in swept}
    meta = {"fields": shared, "runs": runs, "accfb_mujoco": __version__, "axes": [a.field for a in axes]}
    if grid_.MODEL not in swept:
        meta["model"] = None if model is None else str(Path(model).absolute())
    return json.loads(json.dumps(meta))  # tuples as lists: as the file gives them back


def markdown(axes: list[grid_.Axis], table: ResultsTable) -> str:
    """One row per finished setting (grid order): swept values, median / p95 of each RMS, diverged runs.

    The RMS columns are the settings' figures: the slider's :data:`FIGURES`, or a chain's per cart.
    """
    rms = [f for f in _figures(table) if f != DIVERGED]
    head = [a.field for a in axes] + [f"{f} median / p95" for f in rms] + ["diverged runs"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(axes) + "---:|" * (len(rms) + 1)]
    for values in table.settings():
        entry = table.rows[values]
        cells = [grid_.format_value(a.field, v) for a, v in zip(axes, values, strict=True)]
        figs = entry["figures"]
        cells += [_cell(figs[f], entry) if f in figs else "–" for f in rms]  # – : not its carts
        cells.append(str(_diverged(entry)))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _no_estimate_note(table: ResultsTable, auto: bool) -> str | None:
    """eps "auto": one line counting the runs without an estimate in the RMS window (their std never at
    most --max-std there), over every setting of the table, those read back by --resume too; the
    settings of an older results file, which kept no count, are named as not counted. None: nothing to say."""
    blind = [e["no_estimate"] for e in table.rows.values() if e.get("no_estimate")]
    unknown = sum(e.get("no_estimate", 0) is None for e in table.rows.values())
    if not blind and not (auto and unknown):
        return None
    old = (
        f"{unknown} setting{'s' if unknown > 1 else ''} read from a results file older than this count "
        f"{'are' if unknown > 1 else 'is'} not counted"
    )
    if not blind:
        return f"eps auto: {old}"
    line = (
        f"eps auto: {sum(blind)} runs in {len(blind)} setting{'s' if len(blind) > 1 else ''} had no estimate in the "
        "RMS window (their std never at most --max-std there); each figure is over the runs that have one"
    )
    return f"{line}; {old}" if unknown else line


def _diverged(entry: dict) -> int:
    """A finished setting's diverged runs: the mean of its 0/1 figure times its runs."""
    return round(entry["figures"][DIVERGED][3] * entry["runs"])


def _cell(statistics: tuple, entry: dict) -> str:
    """median / p95 of one figure; "none" where no run has it (eps "auto": no run of the setting had an
    estimate in the RMS window)."""
    median, _, p95, _ = statistics
    if np.isnan(median) and not _diverged(entry):  # from the figures alone: an older results file has no count
        return "none"
    return f"{median:.2e} / {p95:.2e}"


def _figures(table: ResultsTable) -> list[str]:
    """The figures of the table's settings in order of appearance (one kind of model per sweep; chains of
    different carts in one grid have different figures)."""
    names = dict.fromkeys(f for entry in table.rows.values() for f in entry["figures"])
    return list(names) if names else list(FIGURES)


def _record(axes: list[grid_.Axis], table: ResultsTable, out: Path, text: str, config: dict) -> None:
    """The recording of the finished settings: each figure against each swept field."""
    fields = []
    for a in axes:
        numbers = tuple(a.values) if a.numeric else None
        labels = tuple(grid_.format_value(a.field, v) for v in a.values)
        fields.append(recording.SweptField(a.field, grid_.UNITS.get(a.field, ""), labels, numbers))
    index = [{v: i for i, v in enumerate(a.values)} for a in axes]
    missing = dict.fromkeys(_figures(table), (np.nan,) * len(STATISTICS))  # a chain's figure of carts it lacks
    settings = [
        (tuple(index[i][v] for i, v in enumerate(values)), missing | table.rows[values]["figures"])
        for values in table.settings()
        if all(v in index[i] for i, v in enumerate(values))
    ]
    panels = []
    for figure in _figures(table):
        if figure == DIVERGED:
            continue
        joint, rest = ("", figure) if figure in FIGURES else figure.split("/", 1)  # a chain's <joint>/<figure>
        name = FIGURES[rest]
        title = f"{rms_label(name)}: RMS (log10 {SIGNALS[name][1]})"
        panels.append(
            recording.SweepPanel(
                f"{joint}/{name}" if joint else name, figure, f"{joint}: {title}" if joint else title, True
            )
        )
    panels.append(recording.SweepPanel("diverged", DIVERGED, "share of the setting's runs that diverged (mean)", False))
    recording.write_sweep(fields, settings, panels, out, text, config)


def _check_engine_options(args) -> None:
    if args.resume and args.results is None:
        raise UsageError("--resume needs --results FILE.parquet: the file whose settings are skipped")
    if args.scheduler != "local" and (args.workers is not None or args.dashboard is not None):
        raise UsageError("--workers and --dashboard set up the local cluster: not with --scheduler")
    check_connect_timeout(args.connect_timeout)
    if args.scheduler == "local":
        check_workers(args.workers)
    if args.dashboard is not None:
        try:
            import bokeh  # noqa: F401  (Dask's dashboard is drawn with it)
        except ImportError:
            raise UsageError("--dashboard needs bokeh, which is not installed: pip install bokeh") from None
    if args.scheduler not in ("local", "none"):
        from ..sweeps.engine import check_address

        try:
            check_address(args.scheduler)
        except EngineError as exc:
            raise UsageError(str(exc)) from None


def _auto_axes(args, axes: list[grid_.Axis]):
    """``args`` for a grid over max_std or eps against --eps auto, refused in one line where incoherent.

    max_std swept is --eps auto's M per setting: with --eps auto it needs no --max-std (each setting's
    replaces it, as any swept field its option); without it, refused as --max-std is. A swept eps is a
    fixed eps: not with --eps auto (whose eps is the variance's)."""
    max_std = next((a for a in axes if a.field == "max_std"), None)
    eps = next((a for a in axes if a.field == "eps"), None)
    if eps is not None and args.eps == "auto":
        raise UsageError("--grid eps=... sweeps a fixed eps: not with --eps auto, whose eps is chosen by the variance")
    if max_std is None:
        return args
    if args.eps != "auto":
        raise UsageError(
            f"--grid max_std=... is used with --eps auto only (--eps {args.eps:g} is a fixed eps): "
            "give --eps auto to sweep its M"
        )
    if args.max_std is not None:
        return args
    # the base setting's M, replaced in every setting (whose checks name a bad value of the axis)
    good = next((v for v in max_std.values if v is not None and v > 0), 1.0)
    return argparse.Namespace(**(vars(args) | {"max_std": good}))


def _plan(args, parser=None, argv=None):
    """The axes, the settings to run and those refused, and the runs per task of each; every check first."""
    args = _auto_axes(args, grid_.read_grid(args.grid or [])[0])
    chain = _chain_models(args, grid_.read_grid(args.grid or [])[0])
    if chain is not None:  # the options a chain's Monte Carlo does not honour: one line, as accfb-mc
        named = argparse.Namespace(**(vars(args) | {"model": chain}))
        refuse_unhonoured(named, parser, CHAIN_SWEEP_OPTIONS)
        chain_eps(named, parser)  # of --eps only 'auto' (with --max-std)
    # --noise-std replaces --noise-snr's default (not a typed --noise-snr: the settings refuse both)
    std = args.noise_std is not None or any(a.field == "noise_std" for a in grid_.read_grid(args.grid or [])[0])
    snr = noise_fields(args, parser, argv, std_given=std)["noise_snr_db"]
    args = argparse.Namespace(**(vars(args) | {"noise_snr": snr}))
    axes, lines = _axes(args, chain is not None)
    base = _base(args, axes, _typed_duration(parser, argv) if chain else None, chain is not None)
    settings = refused = []
    try:
        settings, refused = grid_.expand(axes, base, args.model, OPTION_OF)
    except grid_.GridError as exc:  # every bad value at once: those of the parsing, then of the settings
        named = {line.split(": ", 1)[0] for line in lines}
        lines += [line for line in exc.lines if line.split(": ", 1)[0] not in named]  # one line per value
    if lines:
        raise UsageError("\n".join(lines))
    by_model: dict = {}
    for s in settings:
        by_model.setdefault(s.model, []).append(s.scenario)
    if chain is not None:
        return axes, base, settings, refused, _chain_sizes(args, settings)
    timesteps = {m: check_runs("accfb-sweep", scs, m).params.timestep for m, scs in by_model.items()}
    sizes = {s.index: args.runs_per_task or block_runs(s.scenario, timesteps[s.model], args.runs) for s in settings}
    if args.scheduler in ("local", "none") and settings:  # the tasks run on this machine: its memory
        big = max(settings, key=lambda s: sizes[s.index])
        parallel = 1 if args.scheduler == "none" else (args.workers or len(os.sched_getaffinity(0)))
        workers = 0 if args.scheduler == "none" else parallel
        check_memory_sweep(big.scenario, sizes[big.index], timesteps[big.model], args.memory_budget, parallel, workers)
    return axes, base, settings, refused, sizes


def _chain_sizes(args, settings) -> dict[int, int]:
    """A chain sweep's runs per task of each setting, within the memory budget of the tasks run at once here."""
    sizes, warned = {}, set()
    for s in settings:
        plant = load_plant(s.model)
        key = (s.model, control_steps(s.scenario, plant.params.timestep)[2], bool(s.scenario.accel_bias))
        if key not in warned:  # the conditioning's warning, once a model and estimator, as accfb-mc gives it
            warned.add(key)
            warning = choose_config(plant.system, key[1], bias=key[2])[1] or plant.observability.warning
            if warning:
                print(f"accfb-sweep: warning: {s.model}: {warning}", file=sys.stderr)
        sizes[s.index] = args.runs_per_task or block_runs(s.scenario, plant.params.timestep, args.runs, s.model)
    if args.scheduler in ("local", "none") and settings:  # the tasks run on this machine: its memory
        parallel = 1 if args.scheduler == "none" else (args.workers or len(os.sched_getaffinity(0)))
        for s in settings:
            plant, size = load_plant(s.model), sizes[s.index]
            n_samples = chain_samples(plant, s.scenario)
            one = budget.chain_mc_bytes(
                size, n_samples, plant.system.n, plant.system.p, size, chain_table_bytes(plant, s.scenario)
            )
            what = f"{parallel} tasks of {size:,} runs of {n_samples:,} control instants at once"
            budget.check(parallel * one, args.memory_budget, what, "use a smaller --runs-per-task or fewer --workers")
    return sizes


def _run(args, jobs: list[Job], axes, table: ResultsTable, failed: list[str]) -> None:
    """Run the jobs on the engine of --scheduler, adding each finished setting to ``table`` as it comes."""
    total, todo = sum(len(j.blocks) for j in jobs), len(jobs)
    bar = ProgressBar(f"{total} tasks")
    done = {"tasks": 0, "settings": 0}

    def draw() -> None:
        bar(done["tasks"] / max(total, 1), f"{done['settings']}/{todo} settings")

    def on_task() -> None:
        done["tasks"] += 1
        draw()

    def on_outcome(outcome) -> None:
        done["settings"] += 1
        if outcome.error is not None:
            line = f"accfb-sweep: setting {outcome.setting.label(axes)} failed: {outcome.error}"
            failed.append(line)
            bar.note(line)
        else:
            table.add(outcome.setting.values, outcome.summary)
            table.flush(force=False)
        draw()

    try:
        with open_engine(args.scheduler, args.workers, args.dashboard, args.connect_timeout) as engine:
            bar(0.0, f"0/{todo} settings on {engine.description}")
            engine.run(iter(jobs), on_outcome, on_task)
    except EngineError as exc:
        raise UsageError(str(exc)) from None
    except BaseException:
        table.flush()  # what finished stays (Ctrl-C, a signal, an error)
        if table.path is not None and table.rows:
            bar.note(f"accfb-sweep: {len(table.rows)} finished settings are in {table.path}; --resume continues")
        raise
    finally:
        bar.close()
    table.flush()


def sweep_main(argv: list[str] | None = None) -> int:
    parser = sweep_parser()
    args = parser.parse_args(argv)
    messages.install("accfb-sweep")
    failed: list[str] = []

    def body() -> str:
        _check_engine_options(args)
        axes, base, settings, refused, sizes = _plan(args, parser, argv)
        out = Path(args.out)
        check_out_name(out)
        check_writable(out)
        results_path = None if args.results is None else Path(args.results)
        if results_path is not None:
            check_writable(results_path, ".parquet", "--results")
        models = {"--model": args.model} | {
            f"--grid model={s.model}": s.model for s in settings if s.model != args.model
        }
        check_not_inputs({"--out": out, "--results": results_path}, models)
        with contextlib.ExitStack() as stack:
            try:
                stack.enter_context(owned_results(results_path))  # a second sweep on the same file: one line
            except ResultsError as exc:
                raise UsageError(str(exc)) from None
            return _sweep(args, axes, base, settings, refused, sizes, out, results_path, failed)

    code = run_command("accfb-sweep", body)
    return EXIT_SOME_FAILED if code == 0 and failed else code


def _sweep(args, axes, base, settings, refused, sizes, out: Path, results_path: Path | None, failed) -> str:
    """Run the sweep with its results file owned (:func:`~accfb_mujoco.sweeps.results.owned`); the text to print."""
    order = {s.values: s.index for s in settings}
    table = ResultsTable(results_path, axes, _meta(base, axes, args.model, args.runs), order)
    if args.resume:
        try:
            kept = table.load()
        except ResultsError as exc:
            raise UsageError(str(exc)) from None
        if kept:
            print(f"accfb-sweep: --resume: {kept} settings already in {results_path}, skipped", file=sys.stderr)
    for s, message in refused:
        failed.append(f"accfb-sweep: setting {s.label(axes)} refused: {message}")
        print(failed[-1], file=sys.stderr)
    jobs = [Job(s, blocks(args.runs, sizes[s.index])) for s in settings if s.values not in table]
    if jobs:
        _run(args, jobs, axes, table, failed)
    if not table.rows:
        raise UsageError("no setting finished: nothing to record")
    diverged = sum(_diverged(e) for e in table.rows.values())
    if diverged:
        print(f"accfb-sweep: warning: {diverged} runs diverged (column 'diverged runs')", file=sys.stderr)
    if (note := _no_estimate_note(table, args.eps == "auto")) is not None:
        print(f"accfb-sweep: warning: {note}", file=sys.stderr)
    text = markdown(axes, table)
    config = {
        "runs": args.runs,
        "axes": {a.field: [grid_.format_value(a.field, v) for v in a.values] for a in axes},
        "shared": table.meta["fields"],
        "model": table.meta.get("model"),
        "diverged_runs": diverged,
        "failed_settings": len(failed),
    }
    _record(axes, table, out, text, config)
    wrote = f"wrote {out}" + (f" and {results_path}" if results_path is not None else "")
    chain = any(f != DIVERGED and "/" in f for f in _figures(table))  # a chain's RMS window is its second half
    for duration in [] if chain else sorted({s.scenario.duration for s in settings}):  # after the run: errors first
        if (note := rms_window_note(duration)) is not None:
            print(f"accfb-sweep: warning: {note}", file=sys.stderr)
    return f"{wrote}\n\n{text}"


if __name__ == "__main__":
    sys.exit(sweep_main())
