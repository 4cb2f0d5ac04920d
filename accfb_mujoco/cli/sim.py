"""``accfb-sim``: run the closed loop headless and record it for the Rerun viewer.

Run:  accfb-sim                      # Figs. 2 and 3 of the paper into recordings/
      accfb-sim --noise-snr 20 --seed 3 --out recordings/snr20.rrd
      accfb-sim --equations integral-bias --accel-bias 0.2 --out recordings/bias.rrd
      rerun --bind 127.0.0.1 recordings/*.rrd
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .. import recording
from ..numerics import metrics
from ..numerics.controller import LAWS
from ..numerics.equations import EQUATION_SETS
from ..numerics.quadrature import QUADRATURES
from ..numerics.reference import REFERENCES
from ..simulation.loop import Scenario, control_steps, simulate
from ..simulation.plant import load_plant
from .common import Parser, UsageError, check_scenarios, check_writable, checked, finite, run_command
from .progress import ProgressBar

PROG = "accfb-sim"
FIG3_SNR_DB = 25.0
FIG3_SEED = 1
PROGRESS_FROM_STEPS = 20_000  # control steps: shorter runs take well under a second


def build_parser() -> argparse.ArgumentParser:
    p = Parser(
        prog=PROG,
        description=(
            "Simulate the slider of Delpoux, Sira-Ramirez and Floquet (CDC 2013) in MuJoCo: the "
            "algebraic estimator recovers x, xdot, the integral of x and the initial state from the "
            "accelerometer alone, and a PID tracks the reference on those estimates. Writes Rerun "
            "recordings (.rrd) and prints their error figures. With neither --out nor --noise-snr it "
            "reproduces the paper's figures into recordings/: Fig. 2 (noise-free, both control laws), "
            f"Fig. 3 ({FIG3_SNR_DB:g} dB, seed {FIG3_SEED}) with the paper's equations and single window, "
            "and Fig. 3 again with the integral set. Open them with: rerun --bind 127.0.0.1 recordings/*.rrd"
        ),
    )
    add = p.add_argument
    add("--out", metavar="FILE.rrd", help="write one run to this recording (default: the figures)")
    add("--out-dir", metavar="DIR", default="recordings", help="folder for the figures' recordings")
    add(
        "--noise-snr",
        metavar="DB",
        type=finite("--noise-snr"),
        default=None,
        help="Gaussian accelerometer noise at this signal-to-noise ratio in dB, against the noise-free "
        "run's signal (absent: noise-free)",
    )
    add("--seed", metavar="N", type=int, default=FIG3_SEED, help="seed of the noise and dropout streams")
    add("--duration", metavar="S", type=finite("--duration"), default=2.0, help="run length in s")
    add(
        "--control-period",
        metavar="S",
        type=finite("--control-period"),
        default=None,
        help="sample and control period in s, a multiple of the model timestep (default: the timestep, 1 ms)",
    )
    add("--model", metavar="PATH", default=None, help="MJCF model of the plant (default: the shipped slider.xml)")
    add(
        "--x0",
        metavar="M",
        type=finite("--x0"),
        default=None,
        help="initial position in m (default: the model's keyframe 'initial', 0.1 m)",
    )
    add(
        "--v0",
        metavar="M_PER_S",
        type=finite("--v0"),
        default=None,
        help="initial velocity in m/s (default: the model's keyframe 'initial', -0.4 m/s)",
    )
    add(
        "--eps",
        metavar="S",
        type=finite("--eps"),
        default=0.05,
        help="epsilon in s: window time from which estimates exist (0 < eps < t_max)",
    )
    add(
        "--t-max",
        metavar="S",
        type=finite("--t-max"),
        default=2.0,
        help="window length in s: each estimation window restarts (time reset) at t_max; 2 s keeps the "
        "supplying window 1-2 s old, where P(t) is best conditioned for this plant (README)",
    )
    add(
        "--windows",
        metavar="N",
        type=int,
        default=2,
        help="staggered estimation windows, t_max/N apart: with N >= 2 a window older than eps always "
        "supplies the estimate, and hand-overs are cross-faded; N = 1 is the paper's single window, blind for eps "
        "after each reset (the paper's figures always use N = 1)",
    )
    add(
        "--equations",
        choices=sorted(EQUATION_SETS),
        default=Scenario.equations,
        help="equation set: 'paper' (eqs. (1)-(11)), 'integral' (y only inside integrals, noise-robust), "
        "'integral-bias' (also estimates a constant accelerometer bias)",
    )
    add(
        "--quadrature",
        choices=QUADRATURES,
        default="exact-zoh",
        help="integration of the samples over each interval: 'exact-zoh' interpolates by the plant's own "
        "motion under the held force (exact for the model), 'trapezoid' is model-free and O(h^2)",
    )
    add(
        "--law",
        choices=LAWS,
        default="exact",
        help="control law: 'exact' pre-compensation, or 'paper' for eq. (13) as printed",
    )
    add(
        "--reference",
        choices=REFERENCES,
        default="step",
        help="'step': 0 -> 1 m over 1 s, then hold; 'periodic': 0 -> 1 -> 0 m every 4 s",
    )
    add(
        "--accel-bias",
        metavar="M_PER_S2",
        type=finite("--accel-bias"),
        default=0.0,
        help="constant offset in m/s^2 added to the accelerometer, unknown to the estimator",
    )
    add(
        "--drop-rate",
        metavar="P",
        type=finite("--drop-rate"),
        default=0.0,
        help="probability in [0, 1) that a sample is dropped (read as NaN), drawn with --seed",
    )
    add(
        "--spawn",
        action="store_true",
        help="open the recording(s) in one Rerun viewer, listening on 127.0.0.1 only, when done (needs a display)",
    )
    return p  # fmt: skip


def _scenario(args, **overrides) -> Scenario:
    fields = dict(
        duration=args.duration, control_period=args.control_period, eps=args.eps, t_max=args.t_max,
        windows=args.windows, equations=args.equations, quadrature=args.quadrature, law=args.law,
        reference=args.reference, noise_snr_db=args.noise_snr, seed=args.seed, accel_bias=args.accel_bias,
        drop_rate=args.drop_rate, x0=args.x0, xdot0=args.v0,
    )  # fmt: skip
    fields.update(overrides)
    return checked(Scenario, **fields)


def _jobs(args) -> list[tuple[str, Path, Scenario]]:
    """(label, output path, scenario) for every run asked for."""
    if args.out is not None or args.noise_snr is not None:
        out = Path(args.out) if args.out else Path(args.out_dir) / "run.rrd"
        return [(out.stem, out, _scenario(args))]
    folder = Path(args.out_dir)
    fig3 = dict(law="exact", noise_snr_db=FIG3_SNR_DB)
    paper = dict(equations="paper", windows=1)  # the paper's formulation: its equations, one window
    return [
        ("fig2_noise_free", folder / "fig2_noise_free.rrd", _scenario(args, law="exact", **paper)),
        ("fig2_paper_law", folder / "fig2_paper_law.rrd", _scenario(args, law="paper", **paper)),
        ("fig3_snr25", folder / "fig3_snr25.rrd", _scenario(args, **paper, **fig3)),
        ("fig3_integral_snr25", folder / "fig3_integral_snr25.rrd", _scenario(args, equations="integral", **fig3)),
    ]


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    jobs: list = []

    def body() -> str:
        # everything is checked before anything is simulated or written
        if args.spawn:
            _check_display()
        jobs.extend(_jobs(args))
        check_scenarios([sc for _, _, sc in jobs], args.model)
        plant = load_plant(args.model)
        for _, out, _ in jobs:
            check_writable(out)
        results = {}
        for label, out, sc in jobs:
            _, steps, _ = control_steps(sc, plant.params.timestep)
            bar = ProgressBar(label, enabled=None if steps >= PROGRESS_FROM_STEPS else False)
            trace = simulate(plant, sc, progress=bar)
            bar.close()
            figures = metrics.error_figures(trace)
            results[label] = figures
            recording.write(trace, out, summary=metrics.markdown_table({label: figures}))
            print(f"wrote {out}")
        return "\n" + metrics.markdown_table(results)

    code = run_command(PROG, body)
    if code == 0 and args.spawn:
        try:
            recording.open_viewer([out for _, out, _ in jobs])  # one viewer for every recording
        except recording.ViewerError as exc:
            print(f"{PROG}: error: {exc}", file=sys.stderr)
            return 2
    return code


def _check_display() -> None:
    try:
        recording.check_display()
    except recording.ViewerError as exc:
        raise UsageError(f"--spawn: {exc}") from None


if __name__ == "__main__":
    sys.exit(main())
