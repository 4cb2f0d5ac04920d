"""``accfb-sim``: run the closed loop headless and record it for the Rerun viewer.

Run:  accfb-sim                      # Figs. 2 and 3 of the paper into recordings/
      accfb-sim --noise-snr 20 --seed 3 --out recordings/snr20.rrd
      rerun recordings/*.rrd
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path

from . import metrics, recording
from .controller import LAWS
from .equations import EQUATION_SETS
from .loop import Scenario, control_steps, simulate
from .plant import ModelError, load_plant

PROG = "accfb-sim"
FIG3_SNR_DB = 25.0
FIG3_SEED = 1


class UsageError(Exception):
    """A mistake in the user's input: reported in one line, exit status 2."""


def _finite(kind: str):
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{kind} must be a number, got {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{kind} must be finite, got {text!r}")
        return value

    return parse


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog=PROG,
        description=(
            "Simulate the slider of Delpoux, Sira-Ramirez and Floquet (CDC 2013) in MuJoCo: the "
            "algebraic estimator recovers x, xdot, the integral of x and the initial state from the "
            "accelerometer alone, and a PID tracks a 0 -> 1 m move on those estimates. Writes Rerun "
            "recordings (.rrd) and prints their error figures. With neither --out nor --noise-snr it "
            "reproduces the paper's figures into recordings/: Fig. 2 (noise-free, both control laws) "
            f"and Fig. 3 ({FIG3_SNR_DB:g} dB, seed {FIG3_SEED}). Open them with: rerun recordings/*.rrd"
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--out", metavar="FILE.rrd", help="write one run to this recording (default: the figures)")
    p.add_argument("--out-dir", metavar="DIR", default="recordings", help="folder for the figures' recordings")
    p.add_argument(
        "--noise-snr",
        metavar="DB",
        type=_finite("--noise-snr"),
        default=None,
        help="Gaussian accelerometer noise at this signal-to-noise ratio in dB (absent: noise-free)",
    )
    p.add_argument("--seed", metavar="N", type=int, default=FIG3_SEED, help="seed of the noise stream")
    p.add_argument("--duration", metavar="S", type=_finite("--duration"), default=2.0, help="run length in s")
    p.add_argument(
        "--control-period",
        metavar="S",
        type=_finite("--control-period"),
        default=None,
        help="sample and control period in s, a multiple of the model timestep (default: the timestep, 1 ms)",
    )
    p.add_argument(
        "--model", metavar="PATH", default=None, help="MJCF model of the plant (default: the shipped slider.xml)"
    )
    p.add_argument(
        "--x0",
        metavar="M",
        type=_finite("--x0"),
        default=None,
        help="initial position in m (default: the model's keyframe 'initial', 0.1 m)",
    )
    p.add_argument(
        "--v0",
        metavar="M_PER_S",
        type=_finite("--v0"),
        default=None,
        help="initial velocity in m/s (default: the model's keyframe 'initial', -0.4 m/s)",
    )
    p.add_argument(
        "--eps",
        metavar="S",
        type=_finite("--eps"),
        default=0.05,
        help="epsilon in s: window time from which estimates exist (0 < eps < t_max)",
    )
    p.add_argument(
        "--t-max",
        metavar="S",
        type=_finite("--t-max"),
        default=2.0,
        help="window length in s; the estimator restarts its window (time reset) at t_max",
    )
    p.add_argument(
        "--law",
        choices=LAWS,
        default="exact",
        help="control law: 'exact' pre-compensation, or 'paper' for eq. (13) as printed",
    )
    p.add_argument(
        "--equations",
        choices=sorted(EQUATION_SETS),
        default="paper",
        help="equation set of the estimator: the paper's eqs. (1)-(11), or the integral set of SPEC.md section 7",
    )
    p.add_argument("--spawn", action="store_true", help="open the Rerun viewer on the recording(s) when done")
    return p


def _check_writable(path: Path) -> None:
    """Refuse an output path that cannot be written, creating its folder if need be."""
    if path.suffix != ".rrd":
        raise UsageError(f"--out must name an .rrd file, got {path}")
    if path.is_dir():
        raise UsageError(f"output path is a directory: {path}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path.parent):
            pass
    except OSError as exc:
        raise UsageError(f"cannot write to {path.parent}: {exc.strerror or exc}") from None


def _scenario(args, **overrides) -> Scenario:
    fields = dict(
        duration=args.duration,
        control_period=args.control_period,
        eps=args.eps,
        t_max=args.t_max,
        equations=args.equations,
        law=args.law,
        noise_snr_db=args.noise_snr,
        seed=args.seed,
        x0=args.x0,
        xdot0=args.v0,
    )
    fields.update(overrides)
    try:
        return Scenario(**fields)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _jobs(args) -> list[tuple[str, Path, Scenario]]:
    """(label, output path, scenario) for every run asked for; checks settings, then the paths."""
    if args.out is not None or args.noise_snr is not None:
        out = Path(args.out) if args.out else Path(args.out_dir) / "run.rrd"
        jobs = [(out.stem, out, _scenario(args))]
    else:
        folder = Path(args.out_dir)
        jobs = [
            ("fig2_noise_free", folder / "fig2_noise_free.rrd", _scenario(args, law="exact")),
            ("fig2_paper_law", folder / "fig2_paper_law.rrd", _scenario(args, law="paper")),
            ("fig3_snr25", folder / "fig3_snr25.rrd", _scenario(args, law="exact", noise_snr_db=FIG3_SNR_DB)),
        ]
    return jobs


def _check_outputs(jobs) -> None:
    for _, out, _ in jobs:
        _check_writable(out)


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors take one line: no usage block."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        jobs = _jobs(args)
        plant = load_plant(args.model)
        for _, _, sc in jobs:
            try:
                control_steps(sc, plant.params.timestep)
            except ValueError as exc:
                raise UsageError(str(exc)) from None
        _check_outputs(jobs)
        results = {}
        for label, out, sc in jobs:
            trace = simulate(plant, sc)
            figures = metrics.error_figures(recording.series_of(trace))
            results[label] = figures
            recording.write(trace, out, summary=metrics.markdown_table({label: figures}))
            print(f"wrote {out}")
    except (UsageError, ModelError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted; no partial recording was left behind", file=sys.stderr)
        return 130
    print()
    print(metrics.markdown_table(results))
    if args.spawn:
        for _, out, _ in jobs:
            recording.open_viewer(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
