"""eps chosen by the variance (issue 18, section 3): Fig. 3's run with eps="auto" against the fixed eps.

Fig. 3's run (the paper's set, one window, 25 dB, the exact law) over many seeds, batched through the
closed loop: the largest |x - x_hat| after each run's estimate starts, the fraction of runs where it
is at most 5 max_std, and the distribution of the start time; with the fixed eps = 0.05 s for
comparison, and the same with the default (integral) set.

Run:  PYTHONPATH=. python scripts/eps_auto_figure.py [--runs 1000] [--max-std 0.005]
      PYTHONPATH=. python scripts/eps_auto_figure.py --guard   (the noise-free error against the age)
      PYTHONPATH=. python scripts/eps_auto_figure.py --chain --runs 200   (chain2's closed loop, docs/chains.md)
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from accfb_mujoco.numerics.config import AUTO_MIN_AGE
from accfb_mujoco.simulation.loop import noise_sigma, simulate_trace
from accfb_mujoco.simulation.plant import load_plant
from accfb_mujoco.simulation.scenario import Scenario

FIG3 = dict(noise_snr_db=25.0, seed=1, equations="paper", windows=1, law="exact")


def after_start(tr) -> dict[str, np.ndarray]:
    """Per run: the largest |x - x_hat| in m from its first estimate on (``worst``), that first instant
    in s (``start``), the fraction of the run's instants with an estimate used (``used``), the longest
    gap in s after the start (``gap``: instants without one, between or after used estimates) and
    |x - x*| in m at the run's end (``final``)."""
    err = np.abs(tr.est_x[:, :, 0] - tr.x[:, :, 0])
    has = np.isfinite(tr.est_x[:, :, 0])
    some = has.any(axis=1)
    first = np.argmax(has, axis=1)
    h = float(tr.t[1] - tr.t[0])
    gap = np.zeros(has.shape[0])
    for r in range(has.shape[0]):
        if some[r]:
            after = ~has[r, first[r] :]  # the instants without an estimate after the first
            edges = np.diff(np.concatenate([[0], after.astype(int), [0]]))
            runs = np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)
            gap[r] = runs.max() * h if runs.size else 0.0
    return dict(
        worst=np.where(some, np.where(has, err, 0.0).max(axis=1), np.nan),
        start=np.where(some, tr.t[first], np.nan),
        used=has.mean(axis=1),
        gap=np.where(some, gap, np.nan),
        final=np.abs(tr.x[:, -1, 0] - tr.x_ref[-1, 0]),
    )


def measure(scenario: Scenario, seeds, chunk: int = 250) -> dict[str, np.ndarray]:
    """:func:`after_start` over ``seeds``, in batches of ``chunk`` runs (one sigma: the scenario's)."""
    sigma = noise_sigma(load_plant(), scenario)
    parts = []
    for lo in range(0, len(seeds), chunk):
        part = seeds[lo : lo + chunk]
        tr = simulate_trace(load_plant(n_runs=len(part)), scenario, part, sigma=sigma)
        parts.append(after_start(tr))
    return {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}


def summary(label: str, m: dict[str, np.ndarray], bound: float) -> str:
    ok = np.mean(m["worst"] <= bound)
    q = np.nanpercentile(m["start"], [0, 50, 99, 100])
    never = int(np.sum(~np.isfinite(m["start"])))
    return (
        f"{label:44s} runs <= {bound * 1e3:g} mm: {100 * ok:5.1f} %; "
        f"max|x - x_hat| median {np.nanmedian(m['worst']):.3g} m, "
        f"99 % {np.nanpercentile(m['worst'], 99):.3g} m; start min/median/99 %/max {q[0]:.3f}/{q[1]:.3f}/{q[2]:.3f}/"
        f"{q[3]:.3f} s; never {never}; used {100 * np.mean(m['used']):.1f} % of the time; "
        f"longest gap after the start median/max {np.nanmedian(m['gap']):.3f}/{np.nanmax(m['gap']):.3f} s; "
        f"final |x - x*| median/max {np.median(m['final']):.2g}/{np.max(m['final']):.2g} m"
    )


def guard() -> None:
    """The noise-free worst |x - x_hat| of each set from each age on (the guard AUTO_MIN_AGE)."""
    for eq, windows in (("paper", 1), ("integral", 2), ("integral-bias", 2)):
        sc = Scenario(equations=eq, windows=windows, eps=0.001, duration=2.0)
        tr = simulate_trace(load_plant(), sc)
        err = np.abs(tr.est_x[0, :, 0] - tr.x[0, :, 0])
        row = []
        for age in (0.001, 0.002, 0.005, AUTO_MIN_AGE, 0.05):
            row.append(f"from {age:g} s: {np.nanmax(err[tr.t >= age - 1e-12]):.2g} m")
        print(f"{eq:14s} noise-free worst |x - x_hat| " + "; ".join(row))


def chain(runs: int) -> None:
    """chain2's closed loop (6 s) at 25 and 15 dB: the conditioning's fixed eps against eps auto (M = 5, 2 mm)."""
    from accfb_mujoco.model_files import model_file
    from accfb_mujoco.sweeps.tasks import chain_scenario

    seeds = list(range(1, runs + 1))
    for snr in (25.0, 15.0):
        for name, extra in (
            ("eps by conditioning", {}),
            ("eps auto, M = 5 mm", dict(eps="auto", max_std=5e-3)),
            ("eps auto, M = 2 mm", dict(eps="auto", max_std=2e-3)),
        ):
            sc = Scenario.for_chain(noise_snr_db=snr, **extra)
            sc = sc if extra else chain_scenario(sc, model_file("chain2"))
            tr = simulate_trace(load_plant(model_file("chain2"), n_runs=runs), sc, seeds)
            has = np.isfinite(tr.est_x[:, :, 0])
            worst = np.where(has, np.abs(tr.est_x - tr.x).max(axis=2), 0.0).max(axis=1)  # the largest over the carts
            final = np.abs(tr.x[:, -1, tr.controlled] - tr.x_ref[-1, tr.controlled])
            std = tr.est_x_std.max(axis=2)
            print(
                f"chain2 {snr:g} dB, {name:20s} start {tr.t[np.argmax(has, axis=1)].min():.3f} s; "
                f"used {100 * has.mean():.1f} %; max|x - x_hat| (carts) median/99 % {np.median(worst):.2g}/"
                f"{np.percentile(worst, 99):.3g} m; largest used std {np.nanmax(std[has]):.2g} m; final |x - x*| "
                f"median/max {np.median(final):.2g}/{final.max():.2g} m; diverged {tr.config['diverged_runs']}",
                flush=True,
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=1000)
    parser.add_argument("--max-std", type=float, default=5e-3, help="M in m")
    parser.add_argument("--guard", action="store_true")
    parser.add_argument("--chain", action="store_true")
    args = parser.parse_args()
    if args.guard:
        guard()
        return
    if args.chain:
        chain(args.runs)
        return
    seeds = list(range(1, args.runs + 1))
    M = args.max_std
    # the paper set's position std dips to about 1 mm at a window age of 1 s and grows again (22 mm at 2 s):
    # eps auto gives its estimate up once the std is above M; t_max = 1.1 s restarts its window before that;
    # 6 s: three windows of the paper set, the loop without an estimate in each gap
    cases = (
        ("paper", 1, 2.0, 2.0),
        ("paper", 1, 1.1, 2.0),
        ("paper", 1, 2.0, 6.0),
        ("integral", 1, 2.0, 2.0),
        ("integral", 2, 2.0, 2.0),
    )
    for eq, windows, t_max, duration in cases:
        base = FIG3 | dict(equations=eq, windows=windows, t_max=t_max, duration=duration)
        label = (
            f"{eq}, {windows} window{'s' if windows > 1 else ''}"
            + (f", t_max {t_max:g} s" if t_max != 2 else "")
            + (f", {duration:g} s" if duration != 2 else "")
        )
        for name, extra in (("eps = 0.05 s", {}), (f"eps auto, M = {M * 1e3:g} mm", dict(eps="auto", max_std=M))):
            t0 = time.perf_counter()
            m = measure(Scenario(**(base | extra)), seeds)
            print(summary(f"{label}, {name}", m, 5 * M), f"({time.perf_counter() - t0:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
