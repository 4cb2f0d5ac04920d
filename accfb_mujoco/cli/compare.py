"""``accfb-compare``: the algebraic estimator against double integration, an observer and a Kalman filter.

Run:  accfb-compare --noise-snr 25 --seed 1 --out recordings/compare.rrd
      accfb-compare --mismatch 0.2 --accel-bias 0.2 --closed-loop-each --out recordings/hard.rrd

By default one closed loop is driven by the algebraic estimator and every estimator is fed the
same samples and forces, so that all see identical data. With ``--closed-loop-each`` each
estimator drives a loop of its own. ``--mismatch FRAC`` makes every estimator's c and k wrong by
that fraction while the MuJoCo plant keeps the true values. It compares estimators of the single
slider: a model that is not one (a chain of carts) is refused in one line that names the commands
that take it (accfb-sim, accfb-mc).
"""

from __future__ import annotations

import argparse
import inspect
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from .. import recording
from ..numerics.baselines import LuenbergerObserver
from ..numerics.equations import EQUATION_SETS
from ..numerics.metrics import RMS_LABEL, X_HAT
from ..recording.axes import data_range
from ..simulation import messages
from ..simulation.compare import (
    COLORS,
    ESTIMATORS,
    KF_P0,
    KF_Q,
    QUANTITIES,
    STD_QUANTITIES,
    WITH_STD,
    Errors,
    compare,
    error_bar_table,
    error_bars,
    metrics_table,
    rms,
    slug,
)
from ..simulation.compare import fmt as _fmt
from ..simulation.plant import TIMESTEP_RESOLUTION, conditioning, fastest_rate, load_plant
from ..simulation.scenario import control_steps
from . import options
from .common import (
    Parser,
    UsageError,
    check_memory_compare,
    check_not_inputs,
    check_scenarios,
    check_writable,
    finite,
    run_command,
)
from .inputs import check_out_name, check_runs, scenario, whole
from .mc import MAX_RUNS
from .progress import ProgressBar

PROG = "accfb-compare"
OBSERVER_POLES = inspect.signature(LuenbergerObserver).parameters["poles"].default  # 1/s, the observer's own


def mismatch_limit(a: float, b: float, period: float) -> float:
    """The largest --mismatch whose scaled plant (c, k times 1 + mismatch) the control period still resolves.

    The same rule as the model's timestep: the fastest mode's rate times the period at most
    ``TIMESTEP_RESOLUTION``. Found by bisection on log(1 + mismatch); the rate grows with it.
    """
    ok = lambda s: fastest_rate(a * s, b * s) * period <= TIMESTEP_RESOLUTION  # noqa: E731
    lo, hi = 0.0, 700.0  # log(1 + mismatch): 1 .. e^700
    if not ok(1.0):
        return 0.0
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(float(np.exp(mid))) else (lo, mid)
    return float(np.exp(lo)) - 1


# the error bars tab: per estimator with its own sigma, the colours of its predicted and its actual sigma
BAR_COLORS = {
    "algebraic": ((214, 39, 40), (227, 119, 194)),
    "algebraic, bias-aware": ((148, 103, 189), (188, 189, 34)),
    "algebraic, self-tuning": ((140, 86, 75), (255, 127, 14)),
    "Kalman": ((31, 119, 180), (23, 190, 207)),
}
GREY = (127, 127, 127)
NOISY_ROW_SNR_DB = 25.0  # the metrics table's noisy row (simulation.compare.metrics_table)


def bar_views(bars: dict, t: np.ndarray, n_runs: int) -> list:
    """The views of the tab "Error bars: predicted vs actual" (``recording.write_comparison``):
    log10 of each estimator's predicted and actual sigma (they fall by decades), and the coverage."""
    views = []
    for q in STD_QUANTITIES:
        quantity, unit = QUANTITIES[q].removesuffix(")").rsplit(" (", 1)
        lines = {}
        for e in WITH_STD:
            predicted, actual = BAR_COLORS[e]
            with np.errstate(divide="ignore", invalid="ignore"):
                logs = {kind: np.log10(bars[e][q][kind]) for kind in ("predicted", "actual")}
            lines[f"{slug(e)}_predicted"] = (t, logs["predicted"], f"{e} predicted σ", predicted, 4.0)
            lines[f"{slug(e)}_actual"] = (t, logs["actual"], f"{e} actual σ", actual, 1.5)
        values = np.concatenate([v[np.isfinite(v)] for _, v, *_ in lines.values()])
        title = f"log10 σ of {quantity} (log10 {unit}): predicted, actual over {n_runs} seeds"
        views.append((f"error_bars/{q}", title, data_range(values, 1.0, rows=3), lines))
    lines = {
        f"{slug(e)}_{q}": (t, bars[e][q]["coverage"], f"{e} {q.removesuffix('_err')}", BAR_COLORS[e][i], 2.0)
        for e in WITH_STD
        for i, q in enumerate(STD_QUANTITIES)
    }
    shown = np.isfinite(bars["algebraic"]["x_err"]["coverage"])
    lines["nominal"] = (t, np.where(shown, 0.9545, np.nan), "95.45 %", GREY, 1.0)
    views.append(("error_bars/coverage", "Seeds inside their own ±2σ (fraction)", (0.8, 1.05), lines))
    return views


def write(errors: Errors, path: Path, table: str, config: dict, views: list | None = None) -> Path:
    """Each estimator's errors (run 0), overlaid per quantity, with the table and configuration
    (and the error bars' ``views``, :func:`bar_views`)."""
    series = {(q, slug(name)): (errors.t, errors.err[name][q][0]) for name in ESTIMATORS for q in QUANTITIES}
    styles = {slug(name): (name, color) for name, color in zip(ESTIMATORS, COLORS, strict=True)}
    return recording.write_comparison(series, styles, QUANTITIES, path, table, config, error_bars=views)


def parser() -> argparse.ArgumentParser:
    p = Parser(
        prog="accfb-compare",
        description="Compare the algebraic estimator (with the model, bias-aware, and self-tuning: m, c, k "
        "identified from the samples, starting from the --mismatch model) with double integration (from the "
        "true and from a zero "
        f"initial state), a Luenberger observer (poles at {' and '.join(f'{p:g}' for p in OBSERVER_POLES)} 1/s) "
        "and a Kalman filter (R from the noise, "
        f"Q = {KF_Q} (m/s^2)^2 Gamma Gamma^T, P0 = diag{KF_P0}) on the same data. Records every estimator's "
        "errors and prints a metrics table under stated conditions. --equations is the set of the algebraic "
        "estimator that drives the loop; a bias-aware one always follows.",
    )
    add = p.add_argument
    options.add(p, "--noise-snr", absent="noise-free")
    options.add(p, "--noise-std", absent="noise-free")
    options.add(p, "--seed")
    options.add(p, "--accel-bias")
    add(
        "--mismatch",
        metavar="FRAC",
        type=finite("--mismatch"),
        default=0.0,
        help="relative error of c and k in every estimator's model (the self-tuning one's prior), e.g. 0.2 for "
        "+20 %%: above -1, and small "
        "enough that the control period still resolves the estimators' plant",
    )
    options.add(p, "--equations", choices=list(EQUATION_SETS))
    options.add(p, "--eps")
    options.add(p, "--max-std", absent="none: the fixed --eps")
    add("--closed-loop-each", action="store_true", help="let each estimator drive its own closed loop")
    add(
        "--seeds",
        metavar="N",
        type=whole("--seeds", 1, MAX_RUNS),
        default=200,
        help="seeds behind the table's noisy row: 1 to N, whatever --seed (which is the recorded run's)",
    )
    options.add_model(p)
    add("--out", metavar="FILE.rrd", default="recordings/compare.rrd", help="the recording to write")
    options.add_memory_budget(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    messages.install(PROG)

    def body() -> str:
        if not load_plant(args.model).scalar:
            raise UsageError(
                f"{args.model} is not a single slider: accfb-compare's estimators (double integration, Luenberger, "
                "Kalman, the slider's equation sets) model one slider only; for a chain of carts use accfb-sim "
                f"or accfb-mc --model {args.model}"
            )
        if not args.mismatch > -1:
            raise UsageError(f"--mismatch must be greater than -1 (c and k stay positive), got {args.mismatch}")
        options.check_eps(args)
        sc = scenario(
            noise_snr_db=args.noise_snr,
            noise_std=args.noise_std,
            seed=args.seed,
            accel_bias=args.accel_bias,
            equations=args.equations,
            eps=args.eps,
            max_std=args.max_std,
        )
        plant = check_runs(PROG, [sc], args.model)
        check_scenarios([sc], args.model)
        p = plant.params
        check_memory_compare(sc, args.seeds, p.timestep, args.memory_budget)
        _, _, period = control_steps(sc, p.timestep)
        top = mismatch_limit(p.a, p.b, period)
        if not args.mismatch <= top:
            raise UsageError(
                f"--mismatch must be above -1 and at most {top:.4g}: beyond, the estimators' plant "
                f"(c, k times 1 + mismatch) is too fast for the control period {period:g} s, got {args.mismatch:g}"
            )
        if args.mismatch:
            scaled = p.with_coefficients(
                damping=p.damping * (1 + args.mismatch), stiffness=p.stiffness * (1 + args.mismatch)
            )
            c = conditioning(scaled, sc)
            if c.warning:
                print(f"{PROG}: warning: the estimators' model: {c.warning}", file=sys.stderr)
        out = Path(args.out)
        check_out_name(out)
        check_writable(out)
        check_not_inputs({"--out": out}, {"--model": args.model})
        errors = compare(sc, [args.seed], args.model, args.mismatch, args.closed_loop_each)
        recorded = {n: rms(errors, n)[0] for n in ESTIMATORS}
        lost = [n for n in ESTIMATORS if np.isinf(recorded[n])]
        if lost:
            print(
                f"{PROG}: note: {len(lost)} of {len(ESTIMATORS)} estimators lost the recorded run (its loop "
                f"diverged or they did): {'; '.join(lost)}; marked 'unstable' in the table",
                file=sys.stderr,
            )
        cells = " | ".join(_fmt(recorded[n]) for n in ESTIMATORS)
        this_run = "\n".join(
            [
                "| recorded run | " + " | ".join(ESTIMATORS) + " |",
                "|---|" + "---:|" * len(ESTIMATORS),
                f"| RMS x − {X_HAT}, {RMS_LABEL} (m) | {cells} |",
            ]
        )
        bar = ProgressBar("metrics table")
        summary = metrics_table(args.closed_loop_each, args.model, args.seeds, progress=bar) + "\n\n" + this_run
        bar.close()
        # the estimators' own error bars over the seeds, at the run's noise (noise-free: the table's 25 dB)
        noise_free = sc.noise_snr_db is None and not sc.noise_std
        noisy = replace(sc, noise_snr_db=NOISY_ROW_SNR_DB, noise_std=None) if noise_free else sc
        seeds = np.arange(1, args.seeds + 1)
        bars = error_bars(compare(noisy, seeds, args.model, args.mismatch)) if noisy.error_bars else None
        views = None
        if bars is not None:
            if noisy.noise_std is not None:
                condition = f"σ = {noisy.noise_std:g} m/s², "
            else:
                condition = f"{noisy.noise_snr_db:g} dB, "
            summary += "\n\n" + error_bar_table(bars, errors.t, seeds.size, condition)
            views = bar_views(bars, errors.t, seeds.size)
        config = {
            "scenario": sc.as_dict(),
            "mismatch": args.mismatch,
            "closed_loop_each": args.closed_loop_each,
            "estimators": list(ESTIMATORS),
            "kalman": {"q": KF_Q, "P0": KF_P0},
            "observer_poles": list(OBSERVER_POLES),
            "mujoco_warnings": messages.count(),  # every run of this command, the table's included
        }
        write(errors, out, summary, config, views)
        return f"wrote {out}\n\n{summary}"

    return run_command(PROG, body)


if __name__ == "__main__":
    sys.exit(main())
