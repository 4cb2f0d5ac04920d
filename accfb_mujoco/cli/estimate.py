"""``accfb-estimate``: the algebraic estimator on your own log of acceleration and force.

Run:  accfb-estimate docs/example/slider_log.csv --mass 1 --damping 2 --stiffness 4 --out-csv est.csv
      accfb-estimate docs/example/slider_log.csv --model slider --out recordings/est.rrd
      accfb-estimate docs/example/chain2_log.csv --model chain2 --out-csv chain2_est.csv
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from ..numerics.api import estimate
from ..numerics.equations import EQUATION_SETS
from ..numerics.estimator import AlgebraicEstimator, EstimatorConfig
from ..numerics.logdata import LogError, integral_of_position, read_log, write_csv_atomically
from ..recording.writer import OutputError
from ..simulation.budget import budget_bytes
from . import options
from .common import HelpFormatter, Parser, UsageError, check_not_inputs, checked, finite, run_command

PROG = "accfb-estimate"
DEFAULTS = EstimatorConfig.recommended()

DESCRIPTION = """\
Estimate the position x, the velocity xdot, the integral of x and the initial state of a
mass-spring-damper m xddot + c xdot + k x = u from a log of its acceleration and the known force u,
with the algebraic estimator of Delpoux, Sira-Ramirez and Floquet (CDC 2013). Give the plant as
--mass, --damping and --stiffness, or as an MJCF model with --model. A chain of carts (--model
chain2, or any model of several carts or accelerometers) is estimated cart by cart by the
general estimator, from one acceleration column per accelerometer (see chains below).
"""

EPILOG = """\
input: a CSV file with a header line naming the columns t (s), acceleration (m/s^2) and force (N),
in any order, or an NPZ file with 1-D arrays of those names. Optional columns position (m) and
velocity (m/s) are the true state: with them, the estimation errors are printed and recorded.
A header may give the unit in brackets, as in "t (s)"; another unit is refused. Other columns,
and lines starting with #, are ignored.

pairing (zero-order hold): row k holds t_k, the acceleration read at t_k, and the force applied
from t_k until t_(k+1). The acceleration of row k was therefore read under the force of row k-1,
and that of row 0 under zero force. Time must increase; irregular steps are allowed. An empty or
nan acceleration cell is a dropped sample.

output: --out-csv writes the columns t, x_int (m*s), x (m), xdot (m/s), x0 (m), xdot0 (m/s), and
bias (m/s^2) for the integral-bias set, then the standard deviation of each, x_int_std ...
xdot0_std (and bias_std), and cov_x_xdot (m^2/s), with empty cells where no estimate exists
(before eps). The standard deviations are exact for white accelerometer noise of the sigma
--noise-std gives, or (by default) of the sigma estimated from the log; the command says which.
--out writes a Rerun recording with the figure's panels that the log allows. Files are written
whole or not at all. Exit status 2 on a mistake in the input or the options; 1 when an output
cannot be written (then neither is). A plant nearly unobservable from acceleration (its
estimate far more sensitive to noise than the shipped plant's) gets a warning, as in accfb-sim.

chains: with a model of several carts or accelerometers, the log has the columns t (s), force (N)
and acceleration:<sensor> (m/s^2) for every accelerometer of the model, named as in the MJCF file
(chain2: acceleration:accel2; chain3: acceleration:accel3), and optionally the truth
position:<joint> (m) and velocity:<joint> (m/s) for any of its joints (chain2: slide1, slide2).
Time may be irregular, as for the slider. --out-csv writes t, then x_int:<joint>, x:<joint>, xdot:<joint>,
x0:<joint>, xdot0:<joint> for every joint in turn (and bias:<sensor> with --equations
integral-bias), then their standard deviations x_int_std:<joint> ... xdot0_std:<joint> (and
bias_std:<sensor>) and cov_x_xdot:<joint> (m^2/s); --noise-std takes one sigma for every
accelerometer or one per accelerometer, comma-separated in the model's order (chain2 has one,
accel2), else each is estimated from its column of the log. --out a recording with the chain
recording's entity paths, state/<joint>/...
eps and t_max are chosen by conditioning for the model at the log's sample period, as in
accfb-sim; of the estimator options only --equations integral-bias (also estimate each
accelerometer's bias) applies, and --eps auto with --max-std M (the largest position std over the
carts).
"""


def _noise_values(text: str) -> tuple[float, ...]:
    """--noise-std: one number, or several separated by commas (one per accelerometer of a chain)."""
    parse = finite("--noise-std")
    return tuple(parse(part.strip()) for part in text.split(","))


def _noise_std(args, p: int):
    """--noise-std for p accelerometers: None, a float (one value), or a (p,) array; one-line errors."""
    given = args.noise_std
    if given is None:
        return None
    bad = [v for v in given if v < 0]
    if bad:
        raise UsageError(f"--noise-std must be a standard deviation >= 0 m/s^2, got {bad[0]:g}")
    if len(given) == 1:
        return given[0]
    if len(given) != p:
        name = args.model or "the plant"
        which = f"{name} has one accelerometer: give one value" if p == 1 else f"{name} has {p}: give one or {p}"
        raise UsageError(f"--noise-std: {which}, got {len(given)}")
    return np.array(given)


def build_parser() -> argparse.ArgumentParser:
    p = Parser(
        prog=PROG,
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=_Formatter,
    )
    add = p.add_argument
    add("data", metavar="DATA", help="the log: a CSV or NPZ file (see input below)")
    plant = p.add_argument_group("plant (either all three of --mass, --damping, --stiffness, or --model)")
    plant.add_argument("--mass", metavar="KG", type=finite("--mass"), help="m in kg, > 0")
    plant.add_argument("--damping", metavar="N_S_PER_M", type=finite("--damping"), help="c in N*s/m, >= 0")
    plant.add_argument("--stiffness", metavar="N_PER_M", type=finite("--stiffness"), help="k in N/m, > 0")
    options.add_model(plant, absent=None)
    out = p.add_argument_group("output (at least one)")
    out.add_argument("--out-csv", metavar="FILE.csv", help="write the estimates to this CSV file")
    out.add_argument("--out", metavar="FILE.rrd", help="write a Rerun recording of the estimates to this file")
    e = p.add_argument_group("estimator (defaults: the recommended configuration)")
    options.add_estimator(e, equations=EQUATION_SETS)
    e.add_argument(
        "--noise-std",
        metavar="M_PER_S2",
        type=_noise_values,
        default=None,
        help="the accelerometer's white-noise standard deviation in m/s^2 (>= 0), for the estimates' "
        "standard deviations (default: estimated from the log); for a chain one value, or one per "
        "accelerometer separated by commas (0.05,0.02)",
    )
    options.add_memory_budget(p)
    return p


class _Formatter(argparse.RawDescriptionHelpFormatter, HelpFormatter):
    """Defaults shown (as in every command), and the epilog's paragraphs kept as written."""


def _plant(args) -> tuple[float, float, float, str]:
    """(m, c, k, source) from --model or from the three physical options."""
    physical = {"--mass": args.mass, "--damping": args.damping, "--stiffness": args.stiffness}
    given = [name for name, value in physical.items() if value is not None]
    if args.model is not None:  # a one-cart model (_chain_plant has refused --model with m, c or k)
        from ..simulation.plant import load_plant  # MuJoCo, only when a model is asked for

        params = load_plant(args.model).params
        return params.mass, params.damping, params.stiffness, str(args.model)
    if not given:
        raise UsageError("no plant: give --mass, --damping and --stiffness, or --model PATH")
    missing = [name for name, value in physical.items() if value is None]
    if missing:
        raise UsageError(f"missing {', '.join(missing)}: give all three of --mass, --damping, --stiffness")
    checked(AlgebraicEstimator.from_physical, args.mass, args.damping, args.stiffness)
    if args.damping < 0:
        raise UsageError(f"--damping must be >= 0 N*s/m (a damper dissipates energy), got {args.damping:g}")
    if args.stiffness < 0:
        raise UsageError(f"--stiffness must be > 0 N/m (a spring pulls the mass back), got {args.stiffness:g}")
    return args.mass, args.damping, args.stiffness, "options"


def _conditioning_warning(m: float, c: float, k: float, model, config: EstimatorConfig, duration: float) -> str | None:
    """The warning every command gives for a nearly unobservable plant (cond P far above the shipped one), or None."""
    from ..simulation.plant import conditioning, load_plant

    params = load_plant(model).params.with_coefficients(mass=m, damping=c, stiffness=k)
    run = SimpleNamespace(
        equations=config.equations.name, eps=config.eps, t_max=config.t_max, windows=config.windows, duration=duration
    )
    return conditioning(params, run).warning


def _check_output(option: str, path: Path, suffix: str, data: Path) -> None:
    try:
        _check_output_path(option, path, suffix, data)
    except OSError as exc:  # a name too long, a loop of links, ...
        raise UsageError(f"{option}: cannot write {exc.filename or path}: {exc.strerror or exc}") from None


def _check_output_path(option: str, path: Path, suffix: str, data: Path) -> None:
    if path.suffix.lower() != suffix:
        raise UsageError(f"{option} must name a {suffix} file, got {path}")
    if path.is_dir():
        raise UsageError(f"{option}: {path} is a directory")
    if path.exists() and data.exists() and os.path.samefile(path, data):
        raise UsageError(f"{option} {path} is the input file: it would be overwritten")
    folder = path.parent
    while not folder.exists():  # the folder is created only when the file is written
        folder = folder.parent
    if not folder.is_dir() or not os.access(folder, os.W_OK | os.X_OK):
        raise UsageError(f"{option}: cannot write to {folder}")


def _missing_folders(paths: list[Path]) -> list[Path]:
    """The folders that writing ``paths`` will create, deepest first."""
    missing: list[Path] = []
    for path in paths:
        folder = path.parent
        while not folder.exists() and folder not in missing:
            missing.append(folder)
            folder = folder.parent
    return sorted(missing, key=lambda f: len(f.parts), reverse=True)


def _figures(log, result) -> list[tuple[str, float, float, str]]:
    """(quantity, max |error|, RMS error, unit) for each quantity the log has the truth of."""
    truth = []
    if log.position is not None:
        truth += [("∫x", integral_of_position(log.t, log.position, log.velocity), result.x_int, "m·s")]
        truth += [("x", log.position, result.x, "m"), ("x(0)", log.position[0], result.x0, "m")]
    if log.velocity is not None:
        truth += [("ẋ", log.velocity, result.xdot, "m/s"), ("ẋ(0)", log.velocity[0], result.xdot0, "m/s")]
    rows = []
    for label, true, est, unit in truth:
        e = (true - est)[result.valid & np.isfinite(true)]
        if e.size:
            rows.append((label, float(np.max(np.abs(e))), float(np.sqrt(np.mean(e**2))), unit))
    return rows


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def body() -> str:
        data = Path(args.data)
        if args.out_csv is None and args.out is None:
            raise UsageError("nothing to write: give --out-csv FILE.csv and/or --out FILE.rrd")
        for option, path, suffix in (("--out-csv", args.out_csv, ".csv"), ("--out", args.out, ".rrd")):
            if path is not None:
                _check_output(option, Path(path), suffix, data)
        check_not_inputs({"--out-csv": args.out_csv, "--out": args.out}, {"DATA": data, "--model": args.model})
        options.check_eps(args)
        config = checked(
            EstimatorConfig.recommended,
            equations=EQUATION_SETS[args.equations],
            eps=args.eps,
            max_std=args.max_std,
            t_max=args.t_max,
            windows=args.windows,
            quadrature=args.quadrature,
        )
        chain = _chain_plant(args)
        if chain is not None:
            return _estimate_chain(args, data, chain)
        m, c, k, source = _plant(args)
        try:
            log = read_log(data, max_bytes=checked(budget_bytes, args.memory_budget)[0])
        except LogError as exc:
            raise UsageError(str(exc)) from None
        duration = float(log.t[-1] - log.t[0])
        if duration < config.eps:
            raise UsageError(
                f"{data}: the log lasts {duration:g} s, shorter than eps = {config.eps:g} s: no estimate would exist"
            )
        warning = _conditioning_warning(m, c, k, args.model, config, duration)
        if warning:
            print(f"{PROG}: warning: {warning}", file=sys.stderr)
        noise_std = _noise_std(args, 1)
        result = checked(
            estimate,
            log.t,
            log.acceleration,
            log.force,
            mass=m,
            damping=c,
            stiffness=k,
            config=config,
            noise_std=noise_std,
        )

        if result.warning:  # eps auto: the estimate never reached --max-std
            print(f"{PROG}: warning: {result.warning}", file=sys.stderr)
        lines = [_describe(data, log), _noise_line(noise_std, result.noise_std)]
        figures = _figures(log, result)
        summary = _table(figures)
        run_config = {
            "command": PROG,
            "input": str(data),
            "rows": len(log),
            "dropped_samples": int(result.dropped.sum()),
            "truth": [c for c in ("position", "velocity") if getattr(log, c) is not None],
            "plant": {"mass": m, "damping": c, "stiffness": k, "source": source},
            "estimator": {
                "equations": config.equations.name,
                "eps": config.eps,
                "t_max": config.t_max,
                "windows": config.windows,
                "quadrature": config.quadrature,
                **({"eps_auto_max_std": config.max_std} if config.auto else {}),
            },
            "errors": {label: {"max": mx, "rms": rms, "unit": unit} for label, mx, rms, unit in figures},
        }
        out_csv = Path(args.out_csv) if args.out_csv is not None else None
        out_rrd = Path(args.out) if args.out is not None else None

        def write_rrd() -> None:
            from ..recording.estimate import series_of_estimate, write_estimate  # Rerun, only when asked for

            write_estimate(out_rrd, series_of_estimate(log, result), run_config, summary)

        _write(out_csv, out_rrd, result.columns(), write_rrd)
        lines += [f"wrote {p}" for p in (out_csv, out_rrd) if p is not None]
        if summary:
            lines += ["", summary]
        return "\n".join(lines)

    return run_command(PROG, body)


def _noise_line(given, used, sensors=None) -> str:
    """Which sigma the standard deviations use, in one line; ``used`` a float, or (p,) with ``sensors``."""
    if sensors is None:
        text = f"sigma = {used:.4g} m/s^2"
    else:
        text = "sigma = " + ", ".join(f"{v:.4g} m/s^2 ({name})" for name, v in zip(sensors, used, strict=True))
    if given is not None:
        return f"standard deviations for the given accelerometer noise {text}"
    if not np.isfinite(used).all():
        which = ""
        if sensors is not None and len(sensors) > 1:  # name the accelerometers with too few read samples
            short = [name for name, v in zip(sensors, np.atleast_1d(used), strict=True) if not np.isfinite(v)]
            which = f" of {', '.join(short)}"
        return f"standard deviations: none (too few samples to estimate the noise sigma{which}; give --noise-std)"
    return f"standard deviations for the accelerometer noise {text}, estimated from the log"


def _write(out_csv: Path | None, out_rrd: Path | None, columns: dict, write_rrd) -> None:
    """Write the CSV and the recording all or nothing: the CSV's temporary file is renamed only once the
    recording is written, and folders created for the outputs are removed again if the write fails."""
    created = _missing_folders([p for p in (out_csv, out_rrd) if p is not None])
    try:
        if out_csv is not None:
            write_csv_atomically(out_csv, columns, before_rename=write_rrd if out_rrd else None)
        else:
            write_rrd()
    except BaseException as exc:
        for folder in created:
            with contextlib.suppress(OSError):
                folder.rmdir()  # only if still empty
        if not isinstance(exc, OSError) or isinstance(exc, OutputError):
            raise  # OutputError: exit status 1, its message once, as accfb-sim
        where = exc.filename or out_csv
        raise OutputError(f"cannot write {where}: {exc.strerror or exc}") from None


def _chain_plant(args):
    """The plant of --model when it is a chain (several carts or accelerometers), else None (the slider's path)."""
    if args.model is None:
        return None
    given = [f"--{name}" for name in ("mass", "damping", "stiffness") if getattr(args, name) is not None]
    if given:
        raise UsageError(f"--model and {', '.join(given)} are alternatives: give the model or m, c, k, not both")
    from ..simulation.plant import load_plant  # MuJoCo, only when a model is asked for

    plant = load_plant(args.model)
    return None if plant.scalar else plant


BIAS_SET = "integral-bias"  # the --equations value that makes the chain's estimator estimate each accelerometer's bias


def _chain_config(args, plant, h: float, duration: float):
    """The general estimator's tunables for a chain log: chosen by conditioning at the log's period ``h`` in s."""
    from ..numerics.general_estimator import choose_config
    from ..simulation import budget

    defaults = build_parser().parse_args([args.data])
    changed = [
        f
        for f in options.ESTIMATOR
        if getattr(args, f[2:].replace("-", "_")) != getattr(defaults, f[2:].replace("-", "_"))
    ]
    changed = [f for f in changed if not (f == "--equations" and args.equations == BIAS_SET)]
    auto = args.eps == "auto"
    if auto or args.max_std is not None:
        options.check_eps(args)  # --eps auto with --max-std M, or neither
        changed = [f for f in changed if f not in ("--eps", "--max-std")]
    if changed:
        raise UsageError(
            f"{args.model} is a chain: eps and t_max are chosen by conditioning, and of the estimator options only "
            f"--equations {BIAS_SET} applies; {', '.join(changed)} does not (--eps auto with --max-std M does)"
        )
    bias = args.equations == BIAS_SET
    s = plant.system
    probe = budget.general_table_bytes(s.n + (s.p if bias else 0), s.c, s.p, 0.0, h)
    budget.check(probe, args.memory_budget, f"choosing eps by conditioning at {h:g} s per sample", "resample the log")
    try:
        config, warning = choose_config(s, h, bias=bias)
    except ValueError as exc:
        raise UsageError(f"{args.model}: {exc} at the log's {h:g} s per sample") from None
    warning = warning or plant.observability.warning
    if warning:
        print(f"{PROG}: warning: {args.model}: {warning}", file=sys.stderr)
    tables = budget.general_table_bytes(s.n + (s.p if bias else 0), s.c, s.p, config.t_max, h, probe=False)
    budget.check(tables, args.memory_budget, f"the estimator's tables at {h:g} s per sample", "resample the log")
    if auto:  # eps by the variance (from its guard on), t_max and the windows by conditioning
        return replace(config, eps="auto", max_std=args.max_std)
    if duration < config.eps:
        raise UsageError(
            f"{args.data}: the log lasts {duration:g} s, shorter than eps = {config.eps:g} s (chosen by "
            f"conditioning for {args.model} at {h:g} s per sample): no estimate would exist"
        )
    return config


def _estimate_chain(args, data: Path, plant) -> str:
    """accfb-estimate on a chain's log: read it by the model's sensor and joint names, estimate, write, summarise."""
    p = plant.params
    try:
        log = read_log(
            data,
            max_bytes=checked(budget_bytes, args.memory_budget)[0],
            sensors=p.sensor_names,
            joints=p.joint_names,
        )
    except LogError as exc:
        raise UsageError(str(exc)) from None
    duration = float(log.t[-1] - log.t[0])
    h = duration / (len(log) - 1)
    noise_std = _noise_std(args, plant.system.p)
    config = _chain_config(args, plant, h, duration)
    result = checked(
        estimate, log.t, log.acceleration, log.force, system=plant.system, config=config, noise_std=noise_std
    )
    if result.warning:  # eps auto: the estimate never reached --max-std, or was given up
        print(f"{PROG}: warning: {result.warning}", file=sys.stderr)
    figures = _chain_figures(log, result)
    summary = _table(figures)
    run_config = {
        "command": PROG,
        "input": str(data),
        "rows": len(log),
        "dropped_samples": int(result.dropped.sum()),
        "truth": [
            f"{q}:{j}"
            for q in ("position", "velocity")
            for k, j in enumerate(p.joint_names)
            if getattr(log, q) is not None and np.isfinite(getattr(log, q)[:, k]).any()
        ],
        "plant": {"model": str(args.model), "joints": list(p.joint_names), "sensors": list(p.sensor_names)},
        "estimator": {
            "eps": config.eps,
            "t_max": config.t_max,
            "windows": config.windows,
            "weights": config.weights,
            "bias": config.bias,
            "chosen_by": "conditioning",
            **({"eps_auto_max_std": config.max_std} if config.auto else {}),
        },
        "errors": {label: {"max": mx, "rms": rms, "unit": unit} for label, mx, rms, unit in figures},
    }
    out_csv = Path(args.out_csv) if args.out_csv is not None else None
    out_rrd = Path(args.out) if args.out is not None else None

    def write_rrd() -> None:
        from ..recording.estimate import write_chain_estimate  # Rerun, only when asked for

        write_chain_estimate(out_rrd, log, result, run_config, summary)

    _write(out_csv, out_rrd, result.columns(), write_rrd)
    lines = [
        _describe(data, log),
        f"{args.model}: {len(p.joint_names)} carts ({', '.join(p.joint_names)}), accelerometers "
        f"{', '.join(p.sensor_names)}; "
        + (f"eps auto (max_std = {config.max_std:g} m)" if config.auto else f"eps = {config.eps:g} s")
        + f", t_max = {config.t_max:g} s (chosen by conditioning)",
        _noise_line(noise_std, result.noise_std, result.sensors),
    ]
    lines += [f"wrote {q}" for q in (out_csv, out_rrd) if q is not None]
    if summary:
        lines += ["", summary]
    return "\n".join(lines)


def _chain_figures(log, result) -> list[tuple[str, float, float, str]]:
    """(quantity and joint, max |error|, RMS error, unit) for each cart's quantity the log has the truth of."""
    rows = []
    for k, j in enumerate(result.joints):
        truth = []
        if log.position is not None and np.isfinite(log.position[:, k]).any():
            x = log.position[:, k]
            xdot = None if log.velocity is None else log.velocity[:, k]
            truth += [("∫x", integral_of_position(log.t, x, xdot), result.x_int[:, k], "m·s")]
            truth += [("x", x, result.x[:, k], "m"), ("x(0)", x[0], result.x0[:, k], "m")]
        if log.velocity is not None and np.isfinite(log.velocity[:, k]).any():
            v = log.velocity[:, k]
            truth += [("ẋ", v, result.xdot[:, k], "m/s"), ("ẋ(0)", v[0], result.xdot0[:, k], "m/s")]
        for label, true, est, unit in truth:
            e = (true - est)[result.valid & np.isfinite(true)]
            if e.size:
                rows.append((f"{label} {j}", float(np.max(np.abs(e))), float(np.sqrt(np.mean(e**2))), unit))
    return rows


def _describe(data: Path, log) -> str:
    h = np.diff(log.t)
    dropped = int(np.isnan(log.acceleration).sum())
    text = (
        f"read {len(log)} rows of {data}: t = {log.t[0]:g} to {log.t[-1]:g} s, "
        f"steps {h.min():.6g} to {h.max():.6g} s, {dropped} dropped sample{'s' if dropped != 1 else ''}"
    )
    if log.ignored:
        text += f"; ignored column{'s' if len(log.ignored) > 1 else ''} {', '.join(log.ignored)}"
    return text


def _table(figures: list[tuple[str, float, float, str]]) -> str:
    if not figures:
        return ""
    rows = ["| error (true − estimate) | max | RMS | unit |", "|---|---|---|---|"]
    rows += [f"| {label} | {mx:.3g} | {rms:.3g} | {unit} |" for label, mx, rms, unit in figures]
    return "\n".join(rows)


if __name__ == "__main__":
    sys.exit(main())
