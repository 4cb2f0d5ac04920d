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
from dataclasses import replace
from pathlib import Path

import numpy as np

from . import recording
from .baselines import DoubleIntegrator, KalmanFilter, LuenbergerObserver
from .commandline import Parser, UsageError, check_scenarios, check_writable, checked, finite, run_command
from .estimator import AlgebraicEstimator
from .loop import Scenario, control_steps, noise_sigma, run_batch
from .metrics import RMS_WINDOW, SETTLE_BAND
from .plant import load_plant
from .progress import ProgressBar

ESTIMATORS = ("algebraic", "algebraic, bias-aware", "double integration (true x(0))", "double integration (from 0)",
              "Luenberger", "Kalman")  # fmt: skip
AVAILABLE = {  # integral of x, initial state: what each estimator gives, and how
    "algebraic": ("yes (estimated)", "yes (estimated)"),
    "algebraic, bias-aware": ("yes (estimated)", "yes (estimated)"),
    "double integration (true x(0))": ("yes (integrated)", "no: it must be given"),
    "double integration (from 0)": ("yes (integrated)", "no: assumed 0"),
    "Luenberger": ("yes (its estimate integrated)", "no"),
    "Kalman": ("yes (its estimate integrated)", "no"),
}
COLORS = [(214, 39, 40), (227, 119, 194), (44, 160, 44), (152, 223, 138), (255, 127, 14), (31, 119, 180)]
QUANTITIES = {"x_err": "x − x̂ (m)", "xdot_err": "ẋ − x̂̇ (m/s)", "x_int_err": "∫x − ∫x̂ (m·s)"}
KF_Q = 0.01  # (m/s^2)^2: the Kalman filter's process noise, an unmodelled force of 0.1 m/s^2 rms
KF_P0 = (0.25, 1.0)  # m^2, (m/s)^2: its initial covariance, around a zero initial guess


def make_estimators(plant, sc: Scenario, n_runs: int, sigma: float, mismatch: float) -> dict:
    """Every estimator, for the plant's model with c and k scaled by (1 + mismatch)."""
    p = plant.params
    a = -p.damping * (1 + mismatch) / p.mass
    b = -p.stiffness * (1 + mismatch) / p.mass
    _, _, h = control_steps(sc, p.timestep)
    x0 = p.x0 if sc.x0 is None else sc.x0
    xdot0 = p.xdot0 if sc.xdot0 is None else sc.xdot0
    bias_aware = replace(sc, equations="integral-bias").estimator_config()
    return {
        "algebraic": AlgebraicEstimator(a, b, sc.estimator_config(), n_runs=n_runs),
        "algebraic, bias-aware": AlgebraicEstimator(a, b, bias_aware, n_runs=n_runs),
        "double integration (true x(0))": DoubleIntegrator(a, b, x0, xdot0, n_runs, sc.quadrature),
        "double integration (from 0)": DoubleIntegrator(a, b, 0.0, 0.0, n_runs, sc.quadrature),
        "Luenberger": LuenbergerObserver(a, b, h, n_runs=n_runs),
        "Kalman": KalmanFilter(a, b, h, sigma=sigma, q=KF_Q, P0=KF_P0, n_runs=n_runs),
    }


def slug(name: str) -> str:
    """The entity-path name of an estimator: "double integration (true x(0))" -> "double_integration_true_x_0"."""
    return "_".join("".join(c if c.isalnum() else " " for c in name.lower()).split())


class _Errors:
    """Collects each estimator's errors per run and time: (n_runs, T) arrays."""

    def __init__(self, names, n_runs: int, n: int) -> None:
        self.t = np.zeros(n)
        self.err = {e: {q: np.full((n_runs, n), np.nan) for q in QUANTITIES} for e in names}

    def put(self, name: str, step, est) -> None:
        self.t[step.k] = step.t
        if est is None:
            return
        e = self.err[name]
        lost = ~np.isfinite(step.u)  # an unstable loop (see run_batch): its errors are no longer errors
        e["x_err"][:, step.k] = np.where(lost, np.nan, step.x - est.x)
        e["xdot_err"][:, step.k] = np.where(lost, np.nan, step.xdot - est.xdot)
        e["x_int_err"][:, step.k] = np.where(lost, np.nan, step.x_int - est.x_int)


def compare(sc: Scenario, seeds, model=None, mismatch: float = 0.0, closed_loop_each: bool = False) -> _Errors:
    """Run the comparison for every seed (one batch) and return every estimator's errors."""
    single = load_plant(model)
    sigma = noise_sigma(single, sc)
    seeds = np.atleast_1d(seeds)
    plant = single if seeds.size == 1 else load_plant(model, n_sliders=seeds.size)
    _, n, _ = control_steps(sc, plant.params.timestep)
    errors = _Errors(ESTIMATORS, seeds.size, n + 1)
    if not closed_loop_each:
        ests = make_estimators(plant, sc, seeds.size, sigma, mismatch)
        followers = {k: e for k, e in ests.items() if k != "algebraic"}
        held = {"v": np.zeros(seeds.size)}

        def on_step(step) -> None:
            errors.put("algebraic", step, step.est)
            for name, est in followers.items():  # the same sample, with the same held force
                errors.put(name, step, est.update(step.t, step.y_meas, held["v"]))
            held["v"] = step.u_applied / plant.params.mass  # what the plant got, finite even if diverged

        run_batch(plant, sc, seeds, sigma, on_step, estimator=ests["algebraic"])
        return errors
    for name in ESTIMATORS:
        est = make_estimators(plant, sc, seeds.size, sigma, mismatch)[name]
        run_batch(plant, sc, seeds, sigma, lambda step, name=name: errors.put(name, step, step.est), estimator=est)
    return errors


def rms(errors: _Errors, name: str, quantity: str = "x_err") -> np.ndarray:
    """Per-run RMS over 0.5-2 s; inf for a run whose loop went unstable (non-finite values)."""
    lo, hi = RMS_WINDOW
    sel = (errors.t >= lo - 1e-12) & (errors.t <= hi + 1e-12)
    e = errors.err[name][quantity][:, sel]
    with np.errstate(over="ignore", invalid="ignore"):
        out = np.sqrt(np.mean(e**2, axis=1))
    return np.where(np.isfinite(out), out, np.inf)


def _fmt(value: float) -> str:
    return f"{value:.1e}" if np.isfinite(value) else "unstable"


def convergence_time(errors: _Errors, name: str) -> float:
    """Time in s from which |x - x_hat| stays below 1 mm (run 0); inf if it never does."""
    e = np.abs(errors.err[name]["x_err"][0])
    bad = np.flatnonzero(~(e < SETTLE_BAND))  # NaN (no estimate yet) counts as not converged
    if bad.size == 0:
        return float(errors.t[0])
    return float(errors.t[bad[-1] + 1]) if bad[-1] + 1 < e.size else float("inf")


def metrics_table(closed_loop_each: bool = False, model=None, seeds: int = 200, progress=None) -> str:
    """The comparison's Markdown table; each row states its conditions (exact law, 1 kHz, 2 s)."""
    base = dict(equations="integral")
    cases = {
        "clean": (Scenario(**base), [1], 0.0),
        "noisy": (Scenario(noise_snr_db=25.0, **base), np.arange(1, seeds + 1), 0.0),
        "plus": (Scenario(**base), [1], 0.2),
        "minus": (Scenario(**base), [1], -0.2),
        "bias": (Scenario(accel_bias=0.2, **base), [1], 0.0),
    }
    done = {}
    for i, (name, (sc, run_seeds, mismatch)) in enumerate(cases.items()):
        done[name] = compare(sc, run_seeds, model, mismatch=mismatch, closed_loop_each=closed_loop_each)
        if progress is not None:
            progress((i + 1) / len(cases))
    clean, noisy, plus, minus, bias = (done[k] for k in cases)
    rows = [
        ("convergence time: abs(x − x̂) < 1 mm from t = (s), noise-free",
         [f"{convergence_time(clean, n):.3f}" for n in ESTIMATORS]),
        (f"RMS x − x̂, 0.5–2 s (m), 25 dB, {seeds} seeds: median / p95",
         [f"{_fmt(np.median(rms(noisy, n)))} / {_fmt(np.percentile(rms(noisy, n), 95))}" for n in ESTIMATORS]),
        ("RMS x − x̂ (m), noise-free, c and k +20 % in the estimators", [_fmt(rms(plus, n)[0]) for n in ESTIMATORS]),
        ("RMS x − x̂ (m), noise-free, c and k −20 %", [_fmt(rms(minus, n)[0]) for n in ESTIMATORS]),
        ("RMS x − x̂ (m), noise-free, accelerometer bias 0.2 m/s²", [_fmt(rms(bias, n)[0]) for n in ESTIMATORS]),
        ("∫x available", [AVAILABLE[n][0] for n in ESTIMATORS]),
        ("x(0), ẋ(0) available", [AVAILABLE[n][1] for n in ESTIMATORS]),
    ]  # fmt: skip
    lines = ["| figure | " + " | ".join(ESTIMATORS) + " |", "|---|" + "---:|" * len(ESTIMATORS)]
    lines += [f"| {label} | " + " | ".join(cells) + " |" for label, cells in rows]
    mode = "each estimator drives its own loop" if closed_loop_each else "the algebraic estimator drives the loop"
    return "\n".join(lines) + f"\n\nIntegral equation set for the algebraic estimator; {mode}."


def write(errors: _Errors, path: Path, table: str, config: dict) -> Path:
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
            f"| RMS x − x̂, 0.5–2 s (m) | {cells} |",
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
