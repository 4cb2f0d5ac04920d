"""``accfb-compare``: the algebraic estimator against double integration, an observer and a Kalman filter.

Run:  accfb-compare --noise-snr 25 --seed 1 --out recordings/compare.rrd
      accfb-compare --mismatch 0.2 --accel-bias 0.2 --closed-loop-each --out recordings/hard.rrd

By default one closed loop is driven by the algebraic estimator and every estimator is fed the
same samples and forces, so that all see identical data. With ``--closed-loop-each`` each
estimator drives a loop of its own. ``--mismatch FRAC`` makes every estimator's c and k wrong by
that fraction while the MuJoCo plant keeps the true values.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .. import recording
from ..numerics.metrics import RMS_LABEL, X_HAT
from ..simulation.compare import (
    COLORS,
    ESTIMATORS,
    KF_P0,
    KF_Q,
    QUANTITIES,
    Errors,
    compare,
    metrics_table,
    rms,
    slug,
)
from ..simulation.compare import fmt as _fmt
from ..simulation.scenario import Scenario
from .common import Parser, UsageError, check_scenarios, check_writable, checked, finite, run_command
from .progress import ProgressBar


def write(errors: Errors, path: Path, table: str, config: dict) -> Path:
    """Each estimator's errors (run 0), overlaid per quantity, with the table and configuration."""
    series = {
        (q, slug(name)): (errors.t, errors.err[name][q][0]) for name in ESTIMATORS for q in QUANTITIES
    }  # fmt: skip
    styles = {slug(name): (name, color) for name, color in zip(ESTIMATORS, COLORS, strict=True)}
    return recording.write_comparison(series, styles, QUANTITIES, path, table, config)


def parser() -> argparse.ArgumentParser:
    p = Parser(
        prog="accfb-compare",
        description="Compare the algebraic estimator with double integration (from the true and from a zero "
        "initial state), a Luenberger observer (poles at -20 and -24 1/s) and a Kalman filter (R from the noise, "
        f"Q = {KF_Q} (m/s^2)^2 Gamma Gamma^T, P0 = diag{KF_P0}) on the same data. Records every estimator's "
        "errors and prints a metrics table under stated conditions.",
    )
    add = p.add_argument
    add("--noise-snr", metavar="DB", type=finite("--noise-snr"), default=None, help="noise SNR in dB (absent: none)")
    add("--seed", metavar="S", type=int, default=1, help="seed of the noise stream")
    add(
        "--accel-bias",
        metavar="M_PER_S2",
        type=finite("--accel-bias"),
        default=0.0,
        help="constant accelerometer offset in m/s^2, unknown to the estimators",
    )
    add(
        "--mismatch",
        metavar="FRAC",
        type=finite("--mismatch"),
        default=0.0,
        help="relative error of c and k in every estimator's model, e.g. 0.2 for +20 %% (> -1)",
    )
    add(
        "--equations",
        default="integral",
        choices=("paper", "integral", "integral-bias"),
        help="the equation set of the algebraic estimator that drives the loop (a bias-aware one always follows)",
    )
    add("--closed-loop-each", action="store_true", help="let each estimator drive its own closed loop")
    add("--seeds", metavar="N", type=int, default=200, help="seeds behind the table's noisy row")
    add("--model", metavar="PATH", default=None, help="MJCF model (default: the shipped slider)")
    add("--out", metavar="FILE.rrd", default="recordings/compare.rrd", help="the recording to write")
    return p  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)

    def body() -> str:
        if not args.mismatch > -1:
            raise UsageError(f"--mismatch must be greater than -1 (c and k stay positive), got {args.mismatch}")
        if args.seeds < 1:
            raise UsageError(f"--seeds must be at least 1, got {args.seeds}")
        sc = checked(Scenario, noise_snr_db=args.noise_snr, seed=args.seed, accel_bias=args.accel_bias,
                     equations=args.equations)  # fmt: skip
        check_scenarios([sc], args.model)
        out = Path(args.out)
        check_writable(out)
        errors = compare(sc, [args.seed], args.model, args.mismatch, args.closed_loop_each)
        cells = " | ".join(_fmt(rms(errors, n)[0]) for n in ESTIMATORS)
        this_run = "\n".join([
            "| recorded run | " + " | ".join(ESTIMATORS) + " |",
            "|---|" + "---:|" * len(ESTIMATORS),
            f"| RMS x − {X_HAT}, {RMS_LABEL} (m) | {cells} |",
        ])  # fmt: skip
        bar = ProgressBar("metrics table")
        summary = metrics_table(args.closed_loop_each, args.model, args.seeds, progress=bar) + "\n\n" + this_run
        bar.close()
        config = {
            "scenario": sc.as_dict(), "mismatch": args.mismatch, "closed_loop_each": args.closed_loop_each,
            "estimators": list(ESTIMATORS), "kalman": {"q": KF_Q, "P0": KF_P0}, "observer_poles": [-20.0, -24.0],
        }  # fmt: skip
        write(errors, out, summary, config)
        return f"wrote {out}\n\n{summary}"

    return run_command("accfb-compare", body)


if __name__ == "__main__":
    sys.exit(main())
