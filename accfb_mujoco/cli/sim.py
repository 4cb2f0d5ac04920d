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

import numpy as np

from .. import recording
from ..numerics import metrics
from ..numerics.chain_signals import rms_window
from ..numerics.reference import REFERENCES
from ..recording import chain as chain_recording
from ..simulation import budget, messages
from ..simulation.estimators import estimator_config
from ..simulation.figures import FIG3_SEED, FIG3_SNR_DB, FIGURES
from ..simulation.loop import Scenario, control_steps, samples, simulate, simulate_trace
from ..simulation.plant import TIMESTEP_RESOLUTION, Plant, load_plant
from ..simulation.trace import summary
from . import options, realtime
from .common import (
    EXIT_DIVERGED,
    EXIT_DONE,
    EXIT_USAGE,
    Parser,
    UsageError,
    check_memory_sim,
    check_not_inputs,
    check_scenarios,
    check_writable,
    finite,
    run_command,
)
from .inputs import (
    build_chain_estimator,
    chain_scenario,
    chain_table_bytes,
    check_out_name,
    check_runs,
    default,
    identification_fields,
    model_facts,
    noise_fields,
    refuse_unhonoured,
    scenario,
)
from .progress import ProgressBar

PROG = "accfb-sim"
FIGURES_OPTIONS = ("out", "out_dir", "noise_snr", "noise_std", "spawn")  # the only options figures mode honours
PROGRESS_FROM_STEPS = 20_000  # control steps: shorter runs take well under a second
# the options a chain's run honours (any other changed from its default is refused in one line)
CHAIN_OPTIONS = (
    "eps",  # "auto" only, with --max-std (cli/inputs.chain_scenario refuses a number)
    "max_std",
    "model",
    "out",
    "out_dir",
    "duration",
    "noise_snr",
    "noise_std",
    "seed",
    "accel_bias",
    "drop_rate",
    "no_error_bars",
    "control_period",
    "spawn",
    "memory_budget",
    "realtime",
    "connect",
)


def build_parser() -> argparse.ArgumentParser:
    facts = model_facts()
    p = Parser(
        prog=PROG,
        description=(
            "Simulate the slider of Delpoux, Sira-Ramirez and Floquet (CDC 2013) in MuJoCo: the "
            "algebraic estimator recovers x, xdot, the integral of x and the initial state from the "
            "accelerometer alone, and a PID tracks the reference on those estimates. Writes Rerun "
            "recordings (.rrd) and prints their error figures. With none of --out, --noise-snr, --noise-std it "
            "reproduces the paper's figures into --out-dir: Fig. 2 (noise-free, both control laws), "
            f"Fig. 3 ({FIG3_SNR_DB:g} dB, seed {FIG3_SEED}) with the paper's equations and single window, "
            "and Fig. 3 again with the integral set; that mode takes no other option. Open them with: "
            "rerun --bind 127.0.0.1 recordings/*.rrd. A model that is not a single slider (--model "
            "chain2: a chain of carts) takes the general path: one 6 s closed loop with eps and t_max "
            "chosen by conditioning, honouring --out, --out-dir, --duration, --noise-snr, --noise-std, --seed, "
            "--accel-bias "
            "(then estimated), --drop-rate, --no-error-bars, --control-period, --realtime, --spawn, "
            "--memory-budget and --eps auto with --max-std (the largest position std over the carts). Exit status: "
            f"{EXIT_DONE} done, {EXIT_USAGE} a bad input, {EXIT_DIVERGED} the closed loop diverged (the recording "
            "is still written)."
        ),
    )
    add = p.add_argument
    add(
        "--out",
        metavar="FILE.rrd",
        help="write one run to this recording (default: with --noise-snr or --noise-std, run.rrd in --out-dir; "
        "with a chain "
        "model, MODEL.rrd there, e.g. chain2.rrd; otherwise the figures)",
    )
    add("--out-dir", metavar="DIR", default="recordings", help="folder for the figures' recordings")
    options.add(p, "--noise-snr", absent="noise-free")
    options.add(p, "--noise-std", absent="noise-free")
    options.add(p, "--seed")
    options.add(p, "--duration")
    options.add_control_period(p)
    options.add_model(p)
    add(
        "--x0",
        metavar="M",
        type=finite("--x0"),
        default=default("x0"),
        help=f"initial position in m (default: the model's keyframe 'initial'{facts['x0']})",
    )
    add(
        "--v0",
        metavar="M_PER_S",
        type=finite("--v0"),
        default=default("xdot0"),
        help=f"initial velocity in m/s (default: the model's keyframe 'initial'{facts['xdot0']})",
    )
    options.add_estimator(p)
    options.add(p, "--law")
    add(
        "--reference",
        choices=REFERENCES,
        default=default("reference"),
        help="'step': a quintic move from 0 and then a hold; 'periodic': out and back, repeated (docs/estimator.md)",
    )
    options.add(p, "--accel-bias")
    options.add(p, "--drop-rate")
    options.add(p, "--no-error-bars")
    options.add_identification(p)
    add(
        "--spawn",
        action="store_true",
        help="open the recording(s) in one Rerun viewer, listening on 127.0.0.1 only, when done (needs a display)",
    )
    options.add_memory_budget(p)
    realtime.add_options(add)
    return p


def _scenario(args, **overrides) -> Scenario:
    fields = options.scenario_fields(args) | dict(
        control_period=args.control_period,
        reference=args.reference,
        **noise_fields(args),
        x0=args.x0,
        xdot0=args.v0,
        **identification_fields(args),
    )
    return scenario(**(fields | overrides))


def _figures_mode_refusals(args, parser: argparse.ArgumentParser) -> list[str]:
    """The options changed from their defaults that figures mode would not honour."""
    defaults = parser.parse_args([])
    return [
        "--" + name.replace("_", "-")
        for name, value in vars(args).items()
        if name not in FIGURES_OPTIONS and value != getattr(defaults, name)
    ]


def _jobs(args, parser) -> list[tuple[str, Path, Scenario]]:
    """(label, output path, scenario) for every run asked for."""
    if args.out is not None or args.noise_snr is not None or args.noise_std is not None:
        out = Path(args.out) if args.out else Path(args.out_dir) / "run.rrd"
        return [(out.stem, out, _scenario(args))]
    refused = _figures_mode_refusals(args, parser)
    if refused:
        raise UsageError(
            f"the figures (no --out, --noise-snr or --noise-std) use the paper's fixed settings and do not honour "
            f"{', '.join(refused)}: add --out FILE.rrd to run with them"
        )
    folder = Path(args.out_dir)
    return [(label, folder / f"{label}.rrd", sc) for label, sc in FIGURES.items()]


def divergence_line(label: str, trace) -> str | None:
    """The warning for a diverged run, or None.

    A run diverged when its commanded force left MuJoCo's range (``diverged_runs``), or when MuJoCo
    itself warned during it: with the model check passed, its only run-time warnings are the
    "huge value" ones, after which it has reset the state.
    """
    seed = trace.config.get("seed")
    if trace.config.get("diverged_runs"):
        lost = np.flatnonzero(~np.isfinite(trace.u))
        when = f" at t = {trace.t[lost[0]]:.6g} s" if lost.size else ""
        why = "the commanded force left MuJoCo's range"
    elif trace.config.get("mujoco_warnings"):
        when, why = "", f"MuJoCo warned {trace.config['mujoco_warnings']} time(s) and reset the state"
    else:
        return None
    tail = f"the recording is written, exit status {EXIT_DIVERGED}"
    return f"{PROG}: warning: run {label} (seed {seed}) diverged{when}: {why}; {tail}"


def identification_line(label: str, trace) -> str | None:
    """The warning for an --identify run whose identification was never trusted, or None."""
    info = trace.config.get("identification")
    if info is None or info.get("excited_runs"):
        return None
    return (
        f"{PROG}: warning: run {label}: the identification of m, c, k was never trusted (not excited enough): "
        "the estimator kept its prior throughout"
    )


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    messages.install(PROG)
    jobs: list = []
    diverged: list[str] = []

    def body() -> str:
        plant = load_plant(args.model)  # compiled once for the command (plant.compiled_model)
        realtime.check_options(args)
        if not plant.scalar:  # not one cart with one accelerometer: chains of carts take the general path
            if args.spawn:
                _check_display()
            out, text, lost = run_chain_sim(args, parser, argv, plant)
            jobs.append(("general", out, None))
            if lost:
                diverged.append("general")
            return text
        # everything is checked before anything is simulated or written
        if args.spawn:
            _check_display()
        if args.realtime:  # one run, paced to the wall clock and streamed (cli/realtime.py)
            jobs.append(("realtime", realtime.default_out(args), _scenario(args)))
        else:
            jobs.extend(_jobs(args, parser))
        plant = check_runs(PROG, [sc for _, _, sc in jobs], args.model)
        timestep = check_scenarios([sc for _, _, sc in jobs], args.model)
        check_memory_sim([sc for _, _, sc in jobs], timestep, args.memory_budget)
        for _, out, _ in jobs:
            check_out_name(out)
            check_writable(out)
        outs = {("--out" if len(jobs) == 1 else f"--out-dir file {out.name}"): out for _, out, _ in jobs}
        check_not_inputs(outs, {"--model": args.model})
        if args.realtime:
            text, lost = realtime.run(PROG, args, plant, jobs[0][2], jobs[0][1])
            diverged.extend(["realtime"] if lost else [])
            return text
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
            untrusted = identification_line(label, trace)
            if untrusted:
                print(untrusted, file=sys.stderr)
            if trace.config.get("eps_auto_warning"):  # eps auto: the estimate never reached --max-std
                print(f"{PROG}: warning: run {label}: {trace.config['eps_auto_warning']}", file=sys.stderr)
            line = divergence_line(label, trace)
            if line:
                print(line, file=sys.stderr)
                diverged.append(label)
        return "\n" + metrics.markdown_table(results)

    code = run_command(PROG, body)
    if code == 0 and args.spawn and not args.realtime:  # --realtime streamed to its own viewer
        try:
            recording.open_viewer([out for _, out, _ in jobs])  # one viewer for every recording
        except recording.ViewerError as exc:
            print(f"{PROG}: error: {exc}", file=sys.stderr)
            return EXIT_USAGE
    return EXIT_DIVERGED if code == 0 and diverged else code


def _bias_line(est_bias: np.ndarray, valid: np.ndarray, true: float) -> str | None:
    if not np.any(np.isfinite(est_bias[valid])):
        return None
    return (
        f"estimated accelerometer bias at the end: {', '.join(f'{b:.6g}' for b in est_bias[-1])} m/s^2 (true {true:g})"
    )


def run_chain_sim(args, parser, argv, plant: Plant) -> tuple[Path, str, bool]:
    """A model that is not a single slider (a chain of carts): run and record one closed loop; return
    (output path, figures text, diverged).

    ``argv`` is the command line that gave ``args`` (an unset --duration means the chains' 6 s).
    """
    refuse_unhonoured(args, parser, CHAIN_OPTIONS)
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
    sc = chain_scenario(PROG, args, parser, argv, plant, nstep)
    n_samples = samples(plant, sc)
    need = budget.chain_sim_bytes(n_samples, plant.system.n, plant.system.p, sc.windows, chain_table_bytes(plant, sc))
    budget.check(
        need,
        args.memory_budget,
        f"a run of {n_samples:,} control instants",
        f"shorten --duration or lengthen --control-period ({nstep * h:g} s)",
    )
    build_chain_estimator(args, plant, sc)
    out = Path(args.out) if args.out else Path(args.out_dir) / f"{Path(args.model).stem}.rrd"
    check_writable(out)
    check_not_inputs({"--out": out}, {"--model": args.model})
    live_lines = []
    if args.realtime:  # paced to the wall clock and streamed (cli/realtime.py)
        tr, live_lines = realtime.run_chain(PROG, args, plant, sc, out)
    else:
        tr = simulate_trace(plant, sc)
    chain_recording.write(tr, out)
    s = summary(tr)
    cfg = estimator_config(plant, sc)
    lo, hi = rms_window(sc.duration)
    sel = (tr.t >= max(lo, cfg.eps) - 1e-12) & tr.est_valid
    if sel.any():
        rms = np.sqrt(np.mean((tr.x[0, sel] - tr.est_x[0, sel]) ** 2, axis=0))
    if cfg.auto:  # eps chosen by the variance: from the first estimate used
        used = np.flatnonzero(tr.est_valid)
        first = f"first used at {tr.t[used[0]]:g} s" if used.size else "none used"
        eps_line = f"eps auto (max_std = {cfg.max_std:g} m): {first}, t_max = {cfg.t_max:g} s (chosen by conditioning)"
        over = "of the used estimates"
    else:
        eps_line, over = f"eps = {cfg.eps:g} s, t_max = {cfg.t_max:g} s (chosen by conditioning)", "over t >= eps"
    lines = [f"wrote {out}", eps_line]
    if tr.est_valid.any():
        lines += [
            f"max position error {over}: {s['position_max_m'][0]:.3g} m",
            f"max velocity error {over}: {s['velocity_max_m_s'][0]:.3g} m/s",
        ]
    else:  # eps auto that never reached --max-std: no figure, not a NaN
        lines.append("max position and velocity errors: none (no estimate was used)")
    if sel.any():
        lines.append(
            f"RMS position error over {lo:g}-{hi:g} s: "
            + ", ".join(f"{j} {v:.3g} m" for j, v in zip(tr.config["joints"], rms, strict=True))
        )
    else:
        lines.append(f"RMS position error over {lo:g}-{hi:g} s: none (no estimate used there)")
    lines.append(
        f"tracking error of {tr.config['joints'][tr.controlled]} at {tr.t[-1]:g} s: {s['tracking_end_m'][0]:+.3g} m"
    )
    lines += live_lines
    if sc.drop_rate:
        lines.append(f"dropped samples: {tr.config['dropped_samples'][0]} of {tr.t.size}")
    bias = _bias_line(tr.est_bias[0], tr.est_valid, sc.accel_bias)
    if bias:
        lines.append(bias)
    if tr.config.get("eps_auto_warning"):  # eps auto: the estimate never reached --max-std, or was given up
        print(f"{PROG}: warning: {tr.config['eps_auto_warning']}", file=sys.stderr)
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


def _check_display() -> None:
    try:
        recording.check_display()
    except recording.ViewerError as exc:
        raise UsageError(f"--spawn: {exc}") from None


if __name__ == "__main__":
    sys.exit(main())
