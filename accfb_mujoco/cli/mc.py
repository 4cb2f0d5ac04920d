"""``accfb-mc`` and ``accfb-sweep``: Monte Carlo statistics of the closed loop over noise draws.

Run:  accfb-mc --runs 1000 --noise-snr 25 --seed 1 --out recordings/mc.rrd
      accfb-sweep --snr 10 15 20 25 30 40 --runs 200 --equations paper integral
      rerun --bind 127.0.0.1 recordings/mc.rrd

All N runs of ``accfb-mc`` step together in one MuJoCo model holding N sliders, generated from
the MJCF file with MjSpec; run k uses seed S + k and equals the single run with that seed.
"""

from __future__ import annotations

import argparse
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from .. import recording
from ..numerics.controller import LAWS
from ..numerics.equations import EQUATION_SETS
from ..numerics.quadrature import QUADRATURES
from ..numerics.statistics import SIGNALS, rms_table
from ..simulation.montecarlo import run_monte_carlo
from ..simulation.scenario import Scenario
from ..simulation.sweep import sweep_setting, sweep_table
from .common import Parser, UsageError, check_scenarios, check_writable, checked, finite, run_command
from .progress import ProgressBar

MAX_RUNS = 100_000


def _common(p: argparse.ArgumentParser, runs: int, sweep: bool = False) -> None:
    add = p.add_argument
    add("--runs", metavar="N", type=int, default=runs, help="number of runs, each with its own noise stream")
    add("--seed", metavar="S", type=int, default=1, help="seed of run 0; run k uses S + k")
    if sweep:
        add(
            "--equations",
            choices=sorted(EQUATION_SETS),
            nargs="+",
            default=["paper", "integral"],
            help="equation sets to compare",
        )
    else:
        add("--equations", choices=sorted(EQUATION_SETS), default=Scenario.equations, help="equation set")
    add("--law", choices=LAWS, default="exact", help="control law: 'exact' pre-compensation or 'paper' (eq. (13))")
    add("--quadrature", choices=QUADRATURES, default="exact-zoh", help="integration of the samples")
    add("--windows", metavar="N", type=int, default=2, help="staggered estimation windows (1: the paper's)")
    add("--duration", metavar="S", type=finite("--duration"), default=2.0, help="run length in s")
    add("--eps", metavar="S", type=finite("--eps"), default=0.05, help="epsilon in s")
    add("--t-max", metavar="S", type=finite("--t-max"), default=2.0, help="window length in s")
    add(
        "--accel-bias",
        metavar="M_PER_S2",
        type=finite("--accel-bias"),
        default=0.0,
        help="constant accelerometer offset in m/s^2, unknown to the estimator",
    )
    add(
        "--drop-rate",
        metavar="P",
        type=finite("--drop-rate"),
        default=0.0,
        help="probability in [0, 1) that a sample is dropped",
    )
    add("--model", metavar="PATH", default=None, help="MJCF model of the plant (default: the shipped slider)")


def _scenario(args, **overrides) -> Scenario:
    fields = dict(duration=args.duration, eps=args.eps, t_max=args.t_max, windows=args.windows,
                  equations=args.equations, quadrature=args.quadrature, law=args.law, seed=args.seed,
                  accel_bias=args.accel_bias, drop_rate=args.drop_rate)  # fmt: skip
    fields.update(overrides)
    return checked(Scenario, **fields)


def _check_runs(n: int) -> None:
    if not 1 <= n <= MAX_RUNS:
        raise UsageError(f"--runs must be a whole number from 1 to {MAX_RUNS}, got {n}")


def mc_parser() -> argparse.ArgumentParser:
    p = Parser(
        prog="accfb-mc",
        description="Run N noisy closed loops in one batched MuJoCo simulation and record the distribution "
        "of the estimation and tracking errors over time (mean, p5, p50, p95) and of their per-run RMS "
        "over 0.5-2 s. Memory grows with N + T unless --keep-runs keeps every trace.",
    )
    p.add_argument("--noise-snr", metavar="DB", type=finite("--noise-snr"), default=25.0,
                   help="accelerometer noise SNR in dB, against the noise-free run's signal")  # fmt: skip
    _common(p, runs=1000)
    p.add_argument(
        "--keep-runs",
        action="store_true",
        help="also keep every run's trace in memory (N x T) and record each run's position estimation error",
    )
    p.add_argument("--out", metavar="FILE.rrd", default="recordings/mc.rrd", help="the recording to write")
    return p


def mc_main(argv: list[str] | None = None) -> int:
    args = mc_parser().parse_args(argv)

    def body() -> str:
        _check_runs(args.runs)
        sc = _scenario(args, noise_snr_db=args.noise_snr)
        check_scenarios([sc], args.model)  # a bad model or duration is reported before anything runs
        out = Path(args.out)
        check_writable(out)
        bar = ProgressBar(f"{args.runs} runs")
        result, traces = run_monte_carlo(sc, args.runs, args.model, args.keep_runs, progress=bar)
        bar.close()
        table = rms_table({f"{args.equations}, {args.noise_snr:g} dB": result})
        seeds = f"{args.runs} runs, seeds {args.seed}–{args.seed + args.runs - 1}"
        recording.write_mc(result, out, SIGNALS, f"{seeds}\n\n{table}", traces)
        return f"wrote {out}\n\n{table}"

    return run_command("accfb-mc", body)


def sweep_parser() -> argparse.ArgumentParser:
    p = Parser(
        prog="accfb-sweep",
        description="Monte Carlo at several SNRs and equation sets: the median and p95 of the per-run RMS "
        "errors over 0.5-2 s for each setting, printed and recorded as plots against the SNR. "
        "Independent settings run in parallel processes.",
    )
    p.add_argument("--snr", metavar="DB", type=finite("--snr"), nargs="+", default=[10, 15, 20, 25, 30, 40],
                   help="SNRs in whole dB")  # fmt: skip
    _common(p, runs=200, sweep=True)
    p.add_argument("--jobs", metavar="J", type=int, default=2, help="worker processes (this machine has 2 cores)")
    p.add_argument("--out", metavar="FILE.rrd", default="recordings/sweep.rrd", help="the recording to write")
    return p


def sweep_main(argv: list[str] | None = None) -> int:
    args = sweep_parser().parse_args(argv)

    def body() -> str:
        _check_runs(args.runs)
        if any(snr != math.floor(snr) for snr in args.snr):
            raise UsageError("--snr values must be whole dB (they index the plot's axis)")
        if args.jobs < 1:
            raise UsageError(f"--jobs must be at least 1, got {args.jobs}")
        settings = [_scenario(args, equations=eq, noise_snr_db=float(snr)) for eq in args.equations for snr in args.snr]
        check_scenarios(settings, args.model)
        out = Path(args.out)
        check_writable(out)
        tasks = [(sc.as_dict(), args.runs, args.model) for sc in settings]
        bar = ProgressBar(f"{len(tasks)} settings")
        rows = []
        with ProcessPoolExecutor(max_workers=min(args.jobs, len(tasks))) as pool:
            for row in pool.map(sweep_setting, tasks):
                rows.append(row)
                bar(len(rows) / len(tasks))
        bar.close()
        table = sweep_table(rows)
        config = {"runs": args.runs, "seed": args.seed, "snr_db": args.snr, "equations": args.equations,
                  "scenario": settings[0].as_dict()}  # fmt: skip
        recording.write_sweep(rows, out, SIGNALS, table, config)
        return f"wrote {out}\n\n{table}"

    return run_command("accfb-sweep", body)


if __name__ == "__main__":
    sys.exit(mc_main())
