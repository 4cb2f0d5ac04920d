"""Calibration of the estimates' standard deviations on four plants at 25 dB: one Markdown table per plant.

Run:  python scripts/calibration.py [--runs 1000] [--seed 1] [--plants slider soft stiff chain2]
      python scripts/calibration.py --write docs/calibration.md   # rewrite the page's tables in place
      python scripts/calibration.py --check docs/calibration.md   # exit 1 if a table there differs
      python scripts/calibration.py --repeat 10                   # a summary over the seeds 1 to 10

The plants, each sampled at 1 kHz, open loop, from the default slider's initial state, under a
stepped and sinusoidal force, with white noise of the sigma that gives 25 dB against the noise-free
samples (sigma_for_snr, as the closed loop sets it):

* slider: the default slider, m, c, k and the initial state read from models/slider.xml, 2 s;
* soft: m = 0.8 kg, c = 1.1 N s/m, k = 6 N/m (natural frequency 2.7 rad/s, damping ratio 0.25), 2 s;
* stiff: m = 0.5 kg, c = 0.1 N s/m, k = 50 N/m, lightly damped (natural frequency 10 rad/s, damping
  ratio 0.01), 2 s;
* chain2: models/chain2.xml (load_plant(...).system, one accelerometer on the second cart), 4 s,
  its figures per cart.

The one-cart samples are exact zero-order-hold samples (SciPy's matrix exponential, independent of
the package); so are chain2's. Each seeded run goes through estimate(), whole arrays, the runs in
batches, with sigma estimated from each run's own samples (noise_std=None); the standard deviations
for sigma given are those times sigma / sigma_hat (exact: every one is proportional to sigma). For
each equation set and each estimate:

* ratio: the empirical standard deviation of the error over the runs over the predicted one (RMS
  over the runs), at t = 0.1, 0.5, 1 and 2 s on the sliders; on chain2 at instants after its eps
  (CHAIN_TIMES below); sampling error about 1/sqrt(2 R): 2.2 % at R = 1000;
* within 2 sigma: the fraction of (run, instant) pairs from eps to the end with |error| <= 2
  predicted sigma (95.45 % for a Gaussian), sigma given; the lowest and highest single instant; and
  the fraction with sigma estimated;
* NEES of (x, xdot) (per cart on chain2): e^T Sigma^-1 e averaged over the runs at each instant, its
  mean over the instants (2 when calibrated), its range, and the fraction of instants inside the
  chi2(2R)/R 95 % band (exact for Gaussian errors of the predicted covariance: 95 % of instants on
  average, but neighbouring instants share their runs, so the fraction varies much from seed to seed).

The errors of the exact-ZOH estimators are pure noise (noise-free they are exact to rounding), and
they are linear in the noise whatever the force, so the same holds in the closed loop: the force
changes the signal, not the weights.
"""

from __future__ import annotations

import argparse
import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.linalg import expm
from scipy.stats import chi2

from accfb_mujoco import EstimatorConfig, estimate
from accfb_mujoco.model_files import model_file
from accfb_mujoco.numerics.equations import INTEGRAL_BIAS
from accfb_mujoco.numerics.general_estimator import recommended_config
from accfb_mujoco.numerics.noise import sigma_for_snr
from accfb_mujoco.simulation.plant import load_plant

SNR_DB = 25.0
BATCH = 250  # runs per call of estimate() (memory: chain2's result is about 1 MB per run)
SLIDER_TIMES = (0.1, 0.5, 1.0, 2.0)  # s
CHAIN_TIMES = {"general": (1.1, 2.0, 3.0, 4.0), "general-bias": (2.4, 3.0, 3.5, 4.0)}  # s, after each eps
ONE_CART = {"soft": (0.8, 1.1, 6.0), "stiff": (0.5, 0.1, 50.0)}  # (m kg, c N s/m, k N/m)
PLANTS = ("slider", "soft", "stiff", "chain2")
FIELDS = ("x_int", "x", "xdot", "x0", "xdot0")
MARK = re.compile(r"(<!-- calibration: (?P<name>[\w-]+) -->\n)(?P<body>.*?)(<!-- /calibration -->)", re.S)


@dataclass
class Plant:
    """One plant's noise-free log and how to estimate it."""

    name: str
    t: np.ndarray  # (n,) s
    acc: np.ndarray  # (n,) or (n, p) m/s^2, noise-free
    force: np.ndarray  # (n,) N, held from t_k
    truth: dict  # field -> (n,) or (n, c)
    sets: dict  # set name -> (config, ratio instants in s)
    kwargs: dict  # estimate()'s plant arguments
    carts: tuple = ()  # joint names of a chain
    sensors: tuple = ()  # its accelerometers' names
    noise_scale: float = 1.0  # the runs' noise over the sigma estimate() is given (1: calibrated; a test's lie)


def force_of(t: np.ndarray) -> np.ndarray:
    return np.where((t > 0.3) & (t < 1.2), 1.0, 0.0) + 0.5 * np.sin(3.0 * t)


def zoh(A: np.ndarray, B: np.ndarray, x0: np.ndarray, t: np.ndarray, u: np.ndarray):
    """Exact ZOH states (n, 2c) and position integrals (n, c) of x' = A x + B u, u[k] held on [t_k, t_k+1)."""
    n, c = A.shape[0], A.shape[0] // 2
    M = np.zeros((n + c + 1, n + c + 1))
    M[:n, :n], M[:n, -1], M[n : n + c, :c] = A, B, np.eye(c)
    E = expm(M * (t[1] - t[0]))
    s, out = np.concatenate([x0, np.zeros(c + 1)]), np.empty((t.size, n + c))
    for i in range(t.size):
        out[i] = s[:-1]
        s[-1] = u[i]
        s = E @ s
    return out[:, :n], out[:, n:]


def one_cart(name: str, m: float, c: float, k: float, q0: float, v0: float, h: float, duration: float) -> Plant:
    t = np.arange(int(round(duration / h)) + 1) * h
    u = force_of(t)
    X, X_int = zoh(np.array([[0.0, 1.0], [-k / m, -c / m]]), np.array([0.0, 1.0 / m]), np.array([q0, v0]), t, u)
    held = np.concatenate([[0.0], u[:-1]])
    acc = (-k * X[:, 0] - c * X[:, 1] + held) / m
    truth = {"x_int": X_int[:, 0], "x": X[:, 0], "xdot": X[:, 1], "x0": np.full(t.size, q0)}
    truth["xdot0"], truth["bias"] = np.full(t.size, v0), np.zeros(t.size)
    sets = {
        "paper": (EstimatorConfig.paper(), SLIDER_TIMES),
        "integral": (EstimatorConfig.recommended(), SLIDER_TIMES),
        "integral-bias": (EstimatorConfig.recommended(equations=INTEGRAL_BIAS), SLIDER_TIMES),
    }
    return Plant(name, t, acc, u, truth, sets, {"mass": m, "damping": c, "stiffness": k})


def chain(duration: float = 4.0) -> Plant:
    plant = load_plant(model_file("chain2"))
    sys_, h = plant.system, plant.params.timestep
    t = np.arange(int(round(duration / h)) + 1) * h
    u = force_of(t)
    x0 = np.asarray(plant.params.initial_state, dtype=float)
    X, X_int = zoh(sys_.A, sys_.B, x0, t, u)
    held = np.concatenate([[0.0], u[:-1]])
    acc = X @ sys_.C.T + held[:, None] * sys_.Dy
    c = sys_.c
    truth = {"x_int": X_int, "x": X[:, :c], "xdot": X[:, c:], "x0": np.broadcast_to(X[0, :c], (t.size, c))}
    truth["xdot0"], truth["bias"] = np.broadcast_to(X[0, c:], (t.size, c)), np.zeros((t.size, sys_.p))
    sets = {
        "general": (recommended_config(sys_, h), CHAIN_TIMES["general"]),
        "general-bias": (recommended_config(sys_, h, bias=True), CHAIN_TIMES["general-bias"]),
    }
    return Plant("chain2", t, acc, u, truth, sets, {"system": sys_}, tuple(plant.params.joint_names), sys_.output_names)


def make_plant(name: str) -> Plant:
    p = load_plant().params
    if name == "slider":
        return one_cart(name, p.mass, p.damping, p.stiffness, p.q0[0], p.qdot0[0], p.timestep, 2.0)
    if name == "chain2":
        return chain()
    return one_cart(name, *ONE_CART[name], p.q0[0], p.qdot0[0], p.timestep, 2.0)


class Sums:
    """Per-instant sums over the runs of one estimate (n,) or (n, c): the figures without holding every run."""

    def __init__(self):
        self.n = 0
        self.e = self.e2 = self.var = self.inside = self.inside_found = 0.0

    def add(self, e, sd, sd_found):
        self.n += e.shape[0]
        self.e = self.e + e.sum(axis=0)
        self.e2 = self.e2 + (e**2).sum(axis=0)
        self.var = self.var + (sd**2).sum(axis=0)
        self.inside = self.inside + (np.abs(e) <= 2 * sd).sum(axis=0)
        self.inside_found = self.inside_found + (np.abs(e) <= 2 * sd_found).sum(axis=0)


def given_sigma(found, sigma: float) -> dict:
    """The std fields of ``found`` (estimate() with sigma estimated per run) for the sigma given instead.

    Every std is proportional to sigma (one accelerometer), so this is estimate(..., noise_std=sigma)'s
    std to rounding (tests/test_calibration.py checks it) at half the cost: one call of estimate() per batch.
    """
    runs = found.x.shape[0]
    scale = sigma / np.asarray(found.noise_std, dtype=float).reshape(runs, *[1] * (found.x.ndim - 1))
    out = {f"{f}_std": found[f"{f}_std"] * scale for f in FIELDS}
    if found.bias is not None:
        out["bias_std"] = found["bias_std"] * scale
    out["cov_x_xdot"] = found.cov_x_xdot * scale**2
    return out


def nees(ex, ev, sx, sv, cxv):
    """e^T Sigma^-1 e of (x, xdot), element by element."""
    return (sv**2 * ex**2 - 2 * cxv * ex * ev + sx**2 * ev**2) / (sx**2 * sv**2 - cxv**2)


def calibrate_plant(plant: Plant, runs: int, seed: int, progress: bool = False) -> dict:
    """{"sigma", "runs", set: {estimate: figures, "nees": [figures per cart]}} of one plant (module docstring)."""
    t = plant.t
    sigma = sigma_for_snr(plant.acc, SNR_DB)
    h = t[1] - t[0]
    out = {"sigma": sigma, "runs": runs}
    lo, hi = chi2.ppf([0.025, 0.975], 2 * runs) / runs
    for set_name, (cfg, times) in plant.sets.items():
        rng = np.random.default_rng([seed, PLANTS.index(plant.name)])  # every set the same noise, every plant its own
        sums: dict[str, Sums] = {}
        nees_sum = 0.0
        done = 0
        while done < runs:
            b = min(BATCH, runs - done)
            y = plant.acc + plant.noise_scale * sigma * rng.standard_normal((b, *plant.acc.shape))
            force = np.broadcast_to(plant.force, (b, t.size))
            found = estimate(t, y, force, config=cfg, **plant.kwargs)  # sigma estimated from each run
            given = given_sigma(found, sigma)
            for f in FIELDS + (("bias",) if found.bias is not None else ()):
                e = found[f] - plant.truth[f]
                sums.setdefault(f, Sums()).add(e, given[f"{f}_std"], found[f"{f}_std"])
            ex, ev = found.x - plant.truth["x"], found.xdot - plant.truth["xdot"]
            nees_sum = nees_sum + nees(ex, ev, given["x_std"], given["xdot_std"], given["cov_x_xdot"]).sum(axis=0)
            done += b
            del found, given
            if progress:
                print(f"\r{plant.name} {set_name}: {done}/{runs} runs", end="", file=sys.stderr, flush=True)
        if progress:
            print(file=sys.stderr)
        span = t >= cfg.eps - 1e-9
        at = [int(round(tt / h)) for tt in times]
        rows = {}
        for f, s in sums.items():
            mean = s.e / s.n
            emp = np.sqrt((s.e2 - s.n * mean**2) / (s.n - 1))
            pred = np.sqrt(s.var / s.n)
            live = span & np.all(np.isfinite(np.reshape(pred, (t.size, -1))), axis=1)
            cover, cover_found = s.inside / s.n, s.inside_found / s.n
            for j in range(np.reshape(pred, (t.size, -1)).shape[1]):
                col = lambda a, j=j: np.reshape(a, (t.size, -1))[:, j]  # noqa: E731
                label = f if not plant.carts else f"{f}:{(plant.sensors if f == 'bias' else plant.carts)[j]}"
                rows[label] = {
                    "ratio": [float(col(emp)[i] / col(pred)[i]) for i in at],
                    "coverage": float(col(cover)[live].mean()),
                    "instants": (float(col(cover)[live].min()), float(col(cover)[live].max())),
                    "coverage_estimated": float(col(cover_found)[live].mean()),
                }
        m = np.reshape(nees_sum / runs, (t.size, -1))
        live = span & np.all(np.isfinite(m), axis=1)
        rows["nees"] = [
            {
                "cart": plant.carts[j] if plant.carts else "",
                "mean": float(m[live, j].mean()),
                "range": (float(m[live, j].min()), float(m[live, j].max())),
                "in_band": float(((m[live, j] >= lo) & (m[live, j] <= hi)).mean()),
                "band": (float(lo), float(hi)),
            }
            for j in range(m.shape[1])
        ]
        rows["times"] = times
        rows["eps"] = cfg.eps
        out[set_name] = rows
    return out


def calibrate(runs: int, seed: int, plants=PLANTS, progress: bool = False) -> dict:
    """{plant: calibrate_plant(...)} of the named plants."""
    return {name: calibrate_plant(make_plant(name), runs, seed, progress) for name in plants}


def table(res: dict) -> str:
    """One plant's figures as two Markdown tables: the estimates, then the NEES."""
    sets = [k for k in res if k not in ("sigma", "runs")]
    times = {res[s]["times"] for s in sets}
    one = len(times) == 1
    head = ["set", "estimate"]
    head += [f"ratio t = {tt:g} s" for tt in next(iter(times))] if one else ["ratio at t (s)", "ratios"]
    head += ["within 2σ", "per instant", "σ estimated"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name in sets:
        r = res[name]
        for f, row in r.items():
            if f in ("nees", "times", "eps"):
                continue
            ratios = [f"{v:.3f}" for v in row["ratio"]]
            cells = [name, f] + (ratios if one else [", ".join(f"{tt:g}" for tt in r["times"]), ", ".join(ratios)])
            a, b = row["instants"]
            cells += [f"{100 * row['coverage']:.2f} %", f"{100 * a:.1f}–{100 * b:.1f} %"]
            cells += [f"{100 * row['coverage_estimated']:.2f} %"]
            lines.append("| " + " | ".join(cells) + " |")
    lo, hi = res[sets[0]]["nees"][0]["band"]
    lines += ["", f"| set | mean NEES of (x, ẋ) | range over the instants | instants inside [{lo:.3f}, {hi:.3f}] |"]
    lines.append("|---|---|---|---|")
    for name in sets:
        for n in res[name]["nees"]:
            label = f"{name}, {n['cart']}" if n["cart"] else name
            a, b = n["range"]
            lines.append(f"| {label} | {n['mean']:.3f} | {a:.2f}–{b:.2f} | {100 * n['in_band']:.1f} % |")
    return "\n".join(lines)


def expected_outside(runs: int, tol: float = 0.05) -> float:
    """P(|ratio - 1| > tol) for a calibrated std: (R - 1) ratio^2 is chi2(R - 1) for Gaussian errors."""
    return float(chi2.cdf((runs - 1) * (1 - tol) ** 2, runs - 1) + chi2.sf((runs - 1) * (1 + tol) ** 2, runs - 1))


def repeat_table(plants, runs: int, seeds: range) -> str:
    """Over several seeds: how the figures that cross a bound of the issue vary by chance (one row per set)."""
    lines = [
        f"| plant, set | mean NEES, min–max over {len(seeds)} seeds | instants inside the NEES band: mean (min–max) "
        f"| ratios outside 1 ± 0.05 (expected {100 * expected_outside(runs):.1f} %) "
        "| within 2σ, every pair (min–max) | lowest single instant | σ estimated (min–max) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name in plants:
        plant = make_plant(name)
        per_seed = [calibrate_plant(plant, runs, seed, progress=True) for seed in seeds]
        for set_name in plant.sets:
            figs = [r[set_name] for r in per_seed]
            est = [[row for f, row in fig.items() if f not in ("nees", "times", "eps")] for fig in figs]
            nees_mean = [n["mean"] for fig in figs for n in fig["nees"]]
            band = [n["in_band"] for fig in figs for n in fig["nees"]]
            ratios = np.array([row["ratio"] for rows in est for row in rows])
            cover = [row["coverage"] for rows in est for row in rows]
            lowest = min(row["instants"][0] for rows in est for row in rows)
            found = [row["coverage_estimated"] for rows in est for row in rows]
            lines.append(
                f"| {name}, {set_name} | {min(nees_mean):.3f}–{max(nees_mean):.3f} "
                f"| {100 * np.mean(band):.1f} % ({100 * min(band):.1f}–{100 * max(band):.1f} %) "
                f"| {100 * np.mean(np.abs(ratios - 1) > 0.05):.1f} % of {ratios.size} "
                f"| {100 * min(cover):.2f}–{100 * max(cover):.2f} % | {100 * lowest:.1f} % "
                f"| {100 * min(found):.2f}–{100 * max(found):.2f} % |"
            )
    return "\n".join(lines)


def caption(name: str, res: dict, seed: int) -> str:
    eps = ", ".join(f"{s} {res[s]['eps']:g} s" for s in res if s not in ("sigma", "runs"))
    return f"{name}, 25 dB: σ = {res['sigma']:.4g} m/s², {res['runs']} runs, seed {seed}; ε: {eps}"


def page_tables(page: Path, fresh: dict[str, str]) -> tuple[str, list[str]]:
    """The page with its calibration tables replaced by ``fresh``, and the names whose text changed."""
    text = page.read_text(encoding="utf-8")
    changed = []

    def swap(m: re.Match) -> str:
        name = m.group("name")
        if name not in fresh:
            return m.group(0)
        if m.group("body") != fresh[name]:
            changed.append(name)
        return m.group(1) + fresh[name] + m.group(4)

    return MARK.sub(swap, text), changed


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=1000, help="seeded runs per plant (default 1000)")
    p.add_argument("--seed", type=int, default=1, help="seed of the noise (default 1)")
    p.add_argument("--plants", nargs="+", choices=PLANTS, default=list(PLANTS), help="plants to calibrate")
    p.add_argument(
        "--repeat", type=int, metavar="K", help="instead: a summary over the seeds seed .. seed + K - 1 (K x the time)"
    )
    group = p.add_mutually_exclusive_group()
    group.add_argument("--write", metavar="PAGE", type=Path, help="rewrite the page's calibration tables")
    group.add_argument("--check", metavar="PAGE", type=Path, help="exit 1 if the page's tables differ")
    args = p.parse_args()
    if args.runs < 2:
        p.error("--runs must be at least 2")
    page = args.write or args.check
    if page is not None and not page.is_file():
        p.error(f"no page {page}")
    start = time.perf_counter()
    if args.repeat is not None:
        if args.repeat < 1 or page is not None:
            p.error("--repeat takes K >= 1 and prints; it writes no page")
        print(repeat_table(args.plants, args.runs, range(args.seed, args.seed + args.repeat)))
        print(f"{args.repeat} seeds: {time.perf_counter() - start:.0f} s", file=sys.stderr)
        return 0
    fresh = {}
    for name in args.plants:
        res = calibrate_plant(make_plant(name), args.runs, args.seed, progress=True)
        fresh[name] = caption(name, res, args.seed) + ":\n\n" + table(res) + "\n"
        if page is None:
            print(fresh[name])
    print(f"{len(args.plants)} plants, {args.runs} runs each: {time.perf_counter() - start:.0f} s", file=sys.stderr)
    if page is None:
        return 0
    text, changed = page_tables(page, fresh)
    missing = [n for n in fresh if f"<!-- calibration: {n} -->" not in page.read_text(encoding="utf-8")]
    if missing:
        print(f"{page} has no calibration table for {missing}", file=sys.stderr)
        return 2
    if args.check:
        for n in changed:
            print(f"calibration table {n} ({page}) differs from the code's", file=sys.stderr)
        return 1 if changed else 0
    page.write_text(text, encoding="utf-8")
    print(f"rewrote {len(changed)} tables of {page}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
