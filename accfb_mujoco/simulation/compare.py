"""The algebraic estimator against double integration, an observer and a Kalman filter, on the same data.

By default one closed loop is driven by the algebraic estimator and every estimator is fed the
same samples and forces, so that all see identical data. With ``closed_loop_each`` each
estimator drives a loop of its own. ``mismatch`` makes every estimator's c and k wrong by that
fraction while the MuJoCo plant keeps the true values.

Error bars: in the shared loop of a noisy scenario the algebraic estimators (the plain, the
bias-aware and the self-tuning one) carry their predicted standard deviations
(``Scenario.error_bars``) and the Kalman filter its own covariance P; all are kept per run and
instant (:attr:`Errors.std`), and :func:`error_bars` sets them against the errors' actual spread
over the seeds: which of them is honest.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..numerics.baselines import DoubleIntegrator, KalmanFilter, LuenbergerObserver
from ..numerics.estimator import AlgebraicEstimator
from ..numerics.metrics import RMS_LABEL, SETTLE_LABEL, X_HAT, X_INT_HAT, XDOT_HAT, estimation_errors, in_rms_window
from ..numerics.metrics import settle_time as _settle_time
from ..numerics.selftuning import NormalisedInput, SelfTuningConfig, SelfTuningEstimator
from ..numerics.statistics import RATIO_AT, ratio_instant
from .estimators import error_bar_sigma
from .loop import PerStep, noise_sigma, run_batch
from .plant import load_plant
from .scenario import Scenario, control_steps

ESTIMATORS = (
    "algebraic",
    "algebraic, bias-aware",
    "algebraic, self-tuning",
    "double integration (true x(0))",
    "double integration (from 0)",
    "Luenberger",
    "Kalman",
)
AVAILABLE = {  # integral of x, initial state: what each estimator gives, and how
    "algebraic": ("yes (estimated)", "yes (estimated)"),
    "algebraic, bias-aware": ("yes (estimated)", "yes (estimated)"),
    "algebraic, self-tuning": ("yes (estimated)", "yes (estimated)"),
    "double integration (true x(0))": ("yes (integrated)", "no: it must be given"),
    "double integration (from 0)": ("yes (integrated)", "no: assumed 0"),
    "Luenberger": ("yes (its estimate integrated)", "no"),
    "Kalman": ("yes (its estimate integrated)", "no"),
}
COLORS = [(214, 39, 40), (227, 119, 194), (140, 86, 75), (44, 160, 44), (152, 223, 138), (255, 127, 14), (31, 119, 180)]
QUANTITIES = {"x_err": f"x − {X_HAT} (m)", "xdot_err": f"ẋ − {XDOT_HAT} (m/s)", "x_int_err": f"∫x − {X_INT_HAT} (m·s)"}
KF_Q = 0.01  # (m/s^2)^2: the Kalman filter's process noise, an unmodelled force of 0.1 m/s^2 rms
KF_P0 = (0.25, 1.0)  # m^2, (m/s)^2: its initial covariance, around a zero initial guess
WITH_STD = ("algebraic", "algebraic, bias-aware", "algebraic, self-tuning", "Kalman")  # those that predict their std
STD_QUANTITIES = ("x_err", "xdot_err")  # what both predict: the Kalman filter's state is (x, xdot)
NOMINAL_COVERAGE = 0.9545  # of ±2 sigma for a Gaussian error


def make_estimators(plant, sc: Scenario, n_runs: int, sigma: float, mismatch: float) -> dict:
    """Every estimator, for the plant's model with c and k scaled by (1 + mismatch).

    The self-tuning one starts from that model as its prior and identifies m, c, k (dropped
    samples are bridged by its repair, as the plain estimator's).
    """
    p = plant.params
    a = -p.damping * (1 + mismatch) / p.mass
    b = -p.stiffness * (1 + mismatch) / p.mass
    _, _, h = control_steps(sc, p.timestep)
    x0 = p.x0 if sc.x0 is None else sc.x0
    xdot0 = p.xdot0 if sc.xdot0 is None else sc.xdot0
    bias_aware = replace(sc, equations="integral-bias").estimator_config()
    auto = sc.estimator_config().auto  # eps "auto": the algebraic estimators (the self-tuning one too) are given sigma
    noise_std = float(sigma) if auto else None
    bars = error_bar_sigma(sc, sigma)  # their error bars' sigma (None: none)
    return {
        "algebraic": AlgebraicEstimator.normalised(
            a,
            b,
            sc.estimator_config(),
            n_runs=n_runs,
            noise_std=noise_std if noise_std is not None else bars,
        ),
        "algebraic, bias-aware": AlgebraicEstimator.normalised(
            a, b, bias_aware, n_runs=n_runs, noise_std=noise_std if noise_std is not None else bars
        ),
        "algebraic, self-tuning": NormalisedInput(
            SelfTuningEstimator(
                p.mass,
                p.damping * (1 + mismatch),
                p.stiffness * (1 + mismatch),
                SelfTuningConfig(estimator=sc.estimator_config()),
                n_runs=n_runs,
                noise_std=noise_std if noise_std is not None else bars,
            ),
            p.mass,
        ),
        "double integration (true x(0))": DoubleIntegrator.normalised(a, b, x0, xdot0, n_runs, sc.quadrature),
        "double integration (from 0)": DoubleIntegrator.normalised(a, b, 0.0, 0.0, n_runs, sc.quadrature),
        "Luenberger": LuenbergerObserver.normalised(a, b, h, n_runs=n_runs),
        "Kalman": KalmanFilter.normalised(a, b, h, sigma=sigma, q=KF_Q, P0=KF_P0, n_runs=n_runs),
    }


def slug(name: str) -> str:
    """The entity-path name of an estimator: "double integration (true x(0))" -> "double_integration_true_x_0"."""
    return "_".join("".join(c if c.isalnum() else " " for c in name.lower()).split())


class Errors:
    """Collects each estimator's errors per run and time: ``err[name][quantity]``, (n_runs, T) arrays."""

    def __init__(self, names, n_runs: int, n: int) -> None:
        self.t = np.zeros(n)
        self._all = {e: np.full((len(QUANTITIES), n_runs, n), np.nan) for e in names}  # x, xdot, int x
        self.err = {e: dict(zip(QUANTITIES, a, strict=True)) for e, a in self._all.items()}
        # the predicted standard deviations of x and xdot (the algebraic ones: their own; Kalman: sqrt
        # of P's diagonal), (n_runs, T) each, NaN where none (closed_loop_each, a noise-free run)
        self.std = {e: {q: np.full((n_runs, n), np.nan) for q in STD_QUANTITIES} for e in WITH_STD}
        self._truth: tuple | None = None  # (step, k, its x, xdot, int x with NaN where the loop is lost)
        self.lost = np.zeros(n_runs, dtype=bool)  # runs whose loop went unstable

    def put(self, name: str, step, est) -> None:
        """Take an estimator's estimate (one cart's, arrays (n_runs,) or (n_runs, 1)) at a loop's step."""
        self.t[step.k] = step.t
        if est is None:
            return
        if self._truth is None or self._truth[0] is not step or self._truth[1] != step.k:  # once per step of a loop
            truth = (step.x[:, 0], step.xdot[:, 0], step.x_int[:, 0])  # the slider's one cart
            lost = ~np.isfinite(step.u)  # an unstable loop (see run_batch): its errors are no longer errors
            if lost.any():
                truth = tuple(np.where(lost, np.nan, v) for v in truth)
                self.lost |= lost
            self._truth = (step, step.k, *truth)
        errors = estimation_errors(*self._truth[2:], *(np.reshape(v, -1) for v in (est.x, est.xdot, est.x_int)))
        now = self._all[name][:, :, step.k]
        now[0], now[1], now[2] = errors["x_err"], errors["xdot_err"], errors["x_int_err"]


def compare(sc: Scenario, seeds, model=None, mismatch: float = 0.0, closed_loop_each: bool = False) -> Errors:
    """Run the comparison for every seed (one batch) and return every estimator's errors."""
    single = load_plant(model)
    sigma = float(noise_sigma(single, sc)[0])  # the slider's one accelerometer
    seeds = np.atleast_1d(seeds)
    plant = single if seeds.size == 1 else load_plant(model, n_runs=seeds.size)
    _, n, _ = control_steps(sc, plant.params.timestep)
    errors = Errors(ESTIMATORS, seeds.size, n + 1)
    if not closed_loop_each:
        ests = make_estimators(plant, sc, seeds.size, sigma, mismatch)
        followers = {k: e for k, e in ests.items() if k != "algebraic"}
        held = {"v": np.zeros(seeds.size)}

        kalman = ests["Kalman"]
        kalman_std = errors.std["Kalman"]

        carried = {name for name in WITH_STD if name in followers and name != "Kalman"}  # their own std

        def on_step(step) -> None:
            errors.put("algebraic", step, step.est)
            for name, est in followers.items():  # the same sample, with the same held force
                e = est.update(step.t, step.y_meas[:, 0], held["v"])
                errors.put(name, step, e)
                if e is not None and name in carried and (s := est.std) is not None:  # made with a sigma
                    std = errors.std[name]
                    std["x_err"][:, step.k], std["xdot_err"][:, step.k] = s.x, s.xdot
            held["v"] = step.u_applied / plant.params.mass  # what the plant got, finite even if diverged
            if sigma > 0:  # its covariance after this sample (the same for every run)
                kalman_std["x_err"][:, step.k] = np.sqrt(kalman.P[0, 0])
                kalman_std["xdot_err"][:, step.k] = np.sqrt(kalman.P[1, 1])

        run_batch(plant, sc, seeds, sigma, _WithStd(on_step, errors.std["algebraic"]), estimator=ests["algebraic"])
        return errors
    for name in ESTIMATORS:
        est = make_estimators(plant, sc, seeds.size, sigma, mismatch)[name]
        run_batch(plant, sc, seeds, sigma, lambda step, name=name: errors.put(name, step, step.est), estimator=est)
    return errors


class _WithStd:
    """The shared loop's observer: every step to ``on_step``, and the algebraic estimator's
    standard deviations of x and xdot from the loop's blocks into ``std`` (when they carry them)."""

    def __init__(self, on_step, std: dict[str, np.ndarray]) -> None:
        self._steps, self._std = PerStep(on_step).take_block, std

    def take_block(self, block) -> None:
        if block.error_bars:
            at = slice(block.k0, block.k0 + block.t.size)
            self._std["x_err"][:, at] = block.column("est_x_std").T
            self._std["xdot_err"][:, at] = block.column("est_xdot_std").T
        self._steps(block)


def error_bars(errors: Errors) -> dict | None:
    """The algebraic estimator's and the Kalman filter's predicted sigma against their errors over
    the runs: per estimator of :data:`WITH_STD` and quantity of :data:`STD_QUANTITIES`, (T,) arrays
    ``predicted`` (the mean over the runs), ``actual`` (the errors' standard deviation over the
    runs, ddof 1) and ``coverage`` (the fraction of runs within their ±2 predicted sigma), NaN
    before the algebraic estimate (the span both are judged on); None without the algebraic's.
    """
    algebraic = errors.std["algebraic"]["x_err"]
    span = np.isfinite(algebraic).all(axis=0)
    if not span.any():
        return None
    out = {}
    for name in WITH_STD:
        out[name] = {}
        for q in STD_QUANTITIES:
            err, std = errors.err[name][q], errors.std[name][q]
            with np.errstate(invalid="ignore"):
                inside = (np.abs(err) <= 2.0 * std).mean(axis=0)
            actual = err.std(axis=0, ddof=1) if err.shape[0] > 1 else np.full(err.shape[1], np.nan)
            predicted = std.mean(axis=0)
            if np.isnan(err[:, span]).any():  # eps "auto": a run without an estimate there is left out there
                predicted, actual, inside = _over_runs_with_estimate(err, std)
            out[name][q] = {
                "predicted": np.where(span, predicted, np.nan),
                "actual": np.where(span, actual, np.nan),
                "coverage": np.where(span, inside, np.nan),
            }
    return out


def _over_runs_with_estimate(err: np.ndarray, std: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(predicted, actual, coverage) per instant over the runs that have an estimate and a std there (NaN
    where none; actual where two or more)."""
    have = np.isfinite(err) & np.isfinite(std)
    n = have.sum(axis=0)
    e, s = np.where(have, err, 0.0), np.where(have, std, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        predicted = np.where(n > 0, s.sum(axis=0) / n, np.nan)
        mean = e.sum(axis=0) / n
        actual = np.where(n > 1, np.sqrt((np.where(have, e - mean, 0.0) ** 2).sum(axis=0) / (n - 1)), np.nan)
        inside = np.where(n > 0, ((np.abs(e) <= 2.0 * s) & have).sum(axis=0) / n, np.nan)
    return predicted, actual, inside


def _mean_of_known(values: np.ndarray) -> float:
    """The mean of the values that are not NaN (an estimator with no estimate at an instant), NaN if none."""
    known = values[~np.isnan(values)]
    return float(np.mean(known)) if known.size else float("nan")


def _cell(value: float, fmt: str) -> str:
    return fmt.format(value) if np.isfinite(value) else "—"


def error_bar_table(bars: dict, t: np.ndarray, n_runs: int, condition: str = "") -> str:
    """Markdown: per estimator of :data:`WITH_STD`, the % of (run, instant) pairs inside ±2 predicted
    sigma from the algebraic estimate's start to the end, and actual / predicted sigma at RATIO_AT s."""
    span = np.isfinite(bars["algebraic"]["x_err"]["coverage"])
    k = ratio_instant(t, span, RATIO_AT)
    start, end = float(t[span][0]), float(t[span][-1])
    head = f"| own ±2σ, {condition}{n_runs} seeds, {start:g}–{end:g} s | " + " | ".join(WITH_STD) + " |"
    lines = [head, "|---|" + "---:|" * len(WITH_STD)]
    for q in STD_QUANTITIES:
        label = QUANTITIES[q].rsplit(" (", 1)[0]
        cells = [_cell(100 * _mean_of_known(bars[e][q]["coverage"][span]), "{:.1f} %") for e in WITH_STD]
        lines.append(f"| {label} inside ±2σ (nominal 95.4 %) | " + " | ".join(cells) + " |")
        cells = [_cell(bars[e][q]["actual"][k] / bars[e][q]["predicted"][k], "{:.2f}") for e in WITH_STD]
        lines.append(f"| {label}: actual / predicted σ at {t[k]:g} s | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def rms(errors: Errors, name: str, quantity: str = "x_err") -> np.ndarray:
    """Per-run RMS over the RMS window; inf for a run whose loop went unstable (or whose estimate did:
    an infinite value). With eps "auto" a run's RMS is over the instants it has an estimate (NaN: none)."""
    sel = in_rms_window(errors.t)
    e = errors.err[name][quantity][:, sel]
    with np.errstate(over="ignore", invalid="ignore"):
        out = np.sqrt(np.mean(e**2, axis=1))
    bad = ~np.isfinite(out)
    if not bad.any():
        return out
    unstable = errors.lost | np.isinf(e).any(axis=1)
    have = np.isfinite(e)
    n = have.sum(axis=1)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        own = np.sqrt((np.where(have, e, 0.0) ** 2).sum(axis=1) / n)  # NaN where no estimate at all
    return np.where(~bad, out, np.where(unstable, np.inf, own))


def fmt(value: float) -> str:
    """An RMS: its value, "unstable" (inf) or "none" (NaN: no estimate in the window)."""
    if np.isnan(value):
        return "none"
    return f"{value:.1e}" if np.isfinite(value) else "unstable"


def over_runs(values: np.ndarray) -> np.ndarray:
    """The per-run RMS of the runs that have one (NaN: no estimate in the window, eps "auto"); unstable ones kept."""
    keep = ~np.isnan(values)
    return values if keep.all() else values[keep]


def convergence_time(errors: Errors, name: str) -> float:
    """Time in s from which |x - x_hat| stays below the settling band (run 0); inf if it never does.

    NaN (no estimate yet) counts as not converged."""
    return _settle_time(errors.t, errors.err[name]["x_err"][0])


def _median_p95(values: np.ndarray) -> str:
    if values.size == 0:
        return "none"
    return f"{fmt(np.median(values))} / {fmt(np.percentile(values, 95))}"


def _unstable(values: np.ndarray) -> str:
    """ " (K of N unstable)" for the runs whose loop diverged (RMS inf), or ""."""
    k = int(np.sum(np.isinf(values)))
    return f" ({k} of {values.size} unstable)" if k else ""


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
        (
            f"convergence time: abs(x − {X_HAT}) < {SETTLE_LABEL} from t = (s), noise-free",
            [f"{convergence_time(clean, n):.3f}" for n in ESTIMATORS],
        ),
        (
            f"RMS x − {X_HAT}, {RMS_LABEL} (m), 25 dB, {seeds} seeds: median / p95",
            [_median_p95(over_runs(rms(noisy, n))) + _unstable(rms(noisy, n)) for n in ESTIMATORS],
        ),
        (
            f"RMS x − {X_HAT}, {RMS_LABEL} (m), noise-free, c and k +20 % in the estimators",
            [fmt(rms(plus, n)[0]) for n in ESTIMATORS],
        ),
        (f"RMS x − {X_HAT}, {RMS_LABEL} (m), noise-free, c and k −20 %", [fmt(rms(minus, n)[0]) for n in ESTIMATORS]),
        (
            f"RMS x − {X_HAT}, {RMS_LABEL} (m), noise-free, accelerometer bias 0.2 m/s²",
            [fmt(rms(bias, n)[0]) for n in ESTIMATORS],
        ),
        ("∫x available", [AVAILABLE[n][0] for n in ESTIMATORS]),
        ("x(0), ẋ(0) available", [AVAILABLE[n][1] for n in ESTIMATORS]),
    ]
    lines = ["| figure | " + " | ".join(ESTIMATORS) + " |", "|---|" + "---:|" * len(ESTIMATORS)]
    lines += [f"| {label} | " + " | ".join(cells) + " |" for label, cells in rows]
    mode = "each estimator drives its own loop" if closed_loop_each else "the algebraic estimator drives the loop"
    return "\n".join(lines) + f"\n\nIntegral equation set for the algebraic estimator; {mode}."
