"""Figures of the chains of carts: noise-free errors and 25 dB statistics over seeds 1-20.

Run:  python scripts/chain_figures.py [--seeds 20] [--models ...] [--no-slider] [--variants] [--bench R]

For each model: the conditioning choice of eps and t_max, the noise-free closed loop (max errors
over t >= eps, tracking error at 6 s), then the 25 dB closed loop on seeds 1 ... N in one batch:
RMS position error over 3-6 s (all carts), stability and the controlled cart's distance from
1 m at 6 s, every seed. Targets (chain2): RMS <= 2e-3 m; every seed stable and within 0.05 m.
With --variants: the same with an estimated accelerometer bias and with 5 % dropped samples. Then
the slider with --equations general (its own loop) against the integral set, 25 dB, the same
seeds: RMS over 0.5-2 s (target: at most the integral set's). With --bench R: the batched cost per
cart-step of chain2 against the slider, of the loop and of the Monte Carlo (target: <= 2).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from accfb_mujoco.numerics.general_estimator import noise_gain, recommended_config
from accfb_mujoco.simulation.loop import simulate_batch, simulate_trace
from accfb_mujoco.simulation.montecarlo import run_monte_carlo
from accfb_mujoco.simulation.plant import load_plant
from accfb_mujoco.simulation.scenario import Scenario
from accfb_mujoco.simulation.trace import summary

ROOT = Path(__file__).resolve().parents[1]
AGES = (0.2, 0.5, 1.0, 2.0, 3.0)  # s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20, help="seeds 1 ... N (default 20)")
    ap.add_argument("--snr", type=float, default=25.0, help="accelerometer SNR in dB (default 25)")
    ap.add_argument("--models", nargs="*", default=[str(ROOT / "models" / f) for f in ("chain2.xml", "chain3.xml")])
    ap.add_argument("--no-slider", action="store_true", help="skip the slider comparison")
    ap.add_argument("--variants", action="store_true", help="also with a bias and with dropped samples")
    ap.add_argument(
        "--bench",
        type=int,
        default=0,
        metavar="R",
        help="also time R batched noise-free runs of 2 s, slider vs chain2 (target: <= 2x per cart-step)",
    )
    args = ap.parse_args()
    seeds = list(range(1, args.seeds + 1))
    for path in args.models:
        name = Path(path).name
        plant = load_plant(path)
        sys = plant.system
        h = plant.params.timestep
        cfg = recommended_config(sys, h)
        cond, gain = noise_gain(sys, cfg, h, [a for a in AGES if a <= cfg.t_max])
        print(f"## {name}: n = {sys.n}, accelerometers {', '.join(sys.output_names)}")
        print(f"eps = {cfg.eps:g} s, t_max = {cfg.t_max:g} s, {cfg.windows} windows ({cfg.weights} weights)")
        print(f"observability: relative smallest singular value {plant.observability.relative_sigma_min:.2e}")
        for a, cp, g in zip(AGES, cond, gain, strict=False):
            print(
                f"  window age {a:g} s: cond P = {cp:.2e}, position noise gain (worst cart) "
                f"{g[: sys.n // 2].max():.3g} m per m/s^2"
            )
        t0 = time.perf_counter()
        clean = simulate_trace(plant, Scenario.for_chain())
        s = summary(clean)
        print(
            f"noise-free: max position error {s['position_max_m'][0]:.2e} m, velocity {s['velocity_max_m_s'][0]:.2e}"
            f" m/s, integral {s['integral_max_m_s'][0]:.2e} m*s over t >= eps; tracking at 6 s "
            f"{s['tracking_end_m'][0]:+.2e} m ({time.perf_counter() - t0:.1f} s)"
        )
        c = sys.n // 2
        sigma = np.sqrt(np.mean(clean.y_true[0] ** 2, axis=0)) / 10 ** (args.snr / 20)
        t0 = time.perf_counter()
        noisy = simulate_trace(load_plant(path, n_runs=len(seeds)), Scenario.for_chain(), seeds=seeds, sigma=sigma)
        sel = (noisy.t >= 3.0 - 1e-9) & noisy.est_valid
        err = noisy.x[:, sel, :c] - noisy.est_x[:, sel, :c]
        rms_runs = np.sqrt(np.mean(err**2, axis=(1, 2)))
        rms_carts = np.sqrt(np.mean(err**2, axis=(0, 1)))
        end = noisy.x[:, -1, noisy.controlled] - 1.0
        stable = np.all(np.isfinite(noisy.u), axis=1) & (np.max(np.abs(noisy.x[:, :, :c]), axis=(1, 2)) < 100)
        print(
            f"{args.snr:g} dB (sigma {', '.join(f'{v:.3g}' for v in sigma)} m/s^2), seeds 1-{len(seeds)} "
            f"({time.perf_counter() - t0:.1f} s):"
        )
        print(
            f"  RMS position error over 3-6 s, all carts and seeds: {np.sqrt(np.mean(err**2)):.2e} m "
            f"(per cart {', '.join(f'{v:.2e}' for v in rms_carts)}; worst seed {rms_runs.max():.2e})"
        )
        within = int(np.sum(np.abs(end) <= 0.05))
        print(
            f"  stable: {int(stable.sum())}/{len(seeds)}; controlled cart at 6 s minus 1 m: worst "
            f"{np.max(np.abs(end)):.2e} m, within 0.05 m: {within}/{len(seeds)}"
        )

        if args.variants:
            variants(path, seeds, args.snr)

    if not args.no_slider:
        slider_comparison(seeds, args.snr)
    if args.bench:
        batch_cost(args.bench)
        mc_cost(args.bench)


def variants(path: str, seeds: list[int], snr: float) -> None:
    """The same model with an accelerometer bias (estimated), with 5 % dropped samples, and both,
    noise-free and at ``snr``: what accfb-sim and accfb-mc print for --accel-bias and --drop-rate."""
    system = load_plant(path).system
    c = system.c
    for label, bias, drop in (("bias 0.2 m/s^2", 0.2, 0.0), ("5 % dropped", 0.0, 0.05), ("both", 0.2, 0.05)):
        est = recommended_config(system, 1e-3, bias=bool(bias))
        print(f"  {label}: eps = {est.eps:g} s, t_max = {est.t_max:g} s")
        for noise in (None, snr):
            sc = Scenario.for_chain(
                noise_snr_db=noise, accel_bias=bias, drop_rate=drop, eps=est.eps, t_max=est.t_max, windows=est.windows
            )
            tr = simulate_trace(load_plant(path, n_runs=len(seeds)), sc, seeds=seeds)
            s = summary(tr)
            sel = (tr.t >= 3.0 - 1e-9) & tr.est_valid
            rms = np.sqrt(np.mean((tr.x[:, sel, :c] - tr.est_x[:, sel, :c]) ** 2))
            end = np.abs(tr.x[:, -1, tr.controlled] - 1.0)
            bias_err = np.nanmax(np.abs(tr.est_bias[:, -1] - bias)) if bias else float("nan")
            print(
                f"  {label}, {'noise-free' if noise is None else f'{noise:g} dB'}: max position error over t >= eps "
                f"{s['position_max_m'].max():.2e} m, RMS over 3-6 s {rms:.2e} m, |bias error| at 6 s "
                f"{bias_err:.2e} m/s^2, controlled cart within 0.05 m at 6 s: {int(np.sum(end <= 0.05))}/"
                f"{len(seeds)}"
            )


def mc_cost(runs: int) -> None:
    """CPU time per cart-step of the Monte Carlo libraries (statistics streamed), slider vs chain2, 2 s runs."""
    path = ROOT / "models" / "chain2.xml"
    cfg = recommended_config(load_plant(path).system, 1e-3)
    sc = Scenario.for_chain(duration=2.0, noise_snr_db=25.0, eps=cfg.eps, t_max=cfg.t_max, windows=cfg.windows)
    run_monte_carlo(replace(sc, duration=1.1), 1, path)  # the tables, once
    t0 = time.process_time()
    run_monte_carlo(Scenario(duration=2.0, noise_snr_db=25.0), runs)
    slider = (time.process_time() - t0) / (runs * 2000)
    t0 = time.process_time()
    run_monte_carlo(sc, runs, path)
    chain = (time.process_time() - t0) / (runs * 2000 * 2)
    print(
        f"## Monte Carlo ({runs} runs of 2 s, 25 dB, bands streamed): slider {slider * 1e6:.2f} us per cart-step, "
        f"chain2 {chain * 1e6:.2f} us per cart-step: ratio {chain / slider:.2f} (target <= 2)"
    )


def batch_cost(runs: int) -> None:
    """Wall time per cart-step of ``runs`` batched noise-free runs of 2 s: the slider's loop vs chain2's."""
    seeds = list(range(runs))
    plant = load_plant(ROOT / "models" / "slider.xml", n_runs=runs)
    t0 = time.perf_counter()
    simulate_batch(plant, Scenario(duration=2.0), seeds)
    slider = (time.perf_counter() - t0) / (runs * 2000)
    path = ROOT / "models" / "chain2.xml"
    chain = load_plant(path, n_runs=runs)
    cfg = recommended_config(chain.system, chain.params.timestep)
    simulate_trace(
        load_plant(path), Scenario.for_chain(duration=1.1, eps=cfg.eps, t_max=cfg.t_max, windows=cfg.windows)
    )  # the tables, once
    t0 = time.perf_counter()
    simulate_trace(
        chain, Scenario.for_chain(duration=2.0, eps=cfg.eps, t_max=cfg.t_max, windows=cfg.windows), seeds=seeds
    )
    per_cart = (time.perf_counter() - t0) / (runs * 2000 * chain.n_carts)
    print(
        f"## batched cost, {runs} runs of 2 s: slider {slider * 1e6:.2f} us per cart-step, chain2 "
        f"{per_cart * 1e6:.2f} us per cart-step: ratio {per_cart / slider:.2f} (target <= 2)"
    )


def slider_comparison(seeds: list[int], snr: float) -> None:
    """The slider (its own loop: 1 s move, 2 s runs) with --equations general against the integral set,
    the same seeds: RMS over 0.5-2 s over all seeds (target: general at most the integral set's)."""
    path = ROOT / "models" / "slider.xml"
    print(f"## slider.xml at {snr:g} dB, seeds {seeds[0]}-{seeds[-1]}, RMS over 0.5-2 s, all seeds")
    for eq in ("integral", "general"):
        t0 = time.perf_counter()
        traces = simulate_batch(load_plant(path, n_runs=len(seeds)), Scenario(noise_snr_db=snr, equations=eq), seeds)
        sel = (traces[0].t >= 0.5 - 1e-9) & (traces[0].t <= 2.0 + 1e-9)
        ex = np.concatenate([tr.x[sel] - tr.est_x[sel] for tr in traces])
        ev = np.concatenate([tr.xdot[sel] - tr.est_xdot[sel] for tr in traces])
        clean = simulate_batch(load_plant(path), Scenario(equations=eq), [1])[0]
        v = clean.est_valid
        px, pv = np.max(np.abs(clean.x[v] - clean.est_x[v])), np.max(np.abs(clean.xdot[v] - clean.est_xdot[v]))
        print(
            f"{eq:>9}: x {np.sqrt(np.mean(ex**2)):.3e} m, xdot {np.sqrt(np.mean(ev**2)):.3e} m/s; noise-free max "
            f"{px:.1e} m, {pv:.1e} m/s ({time.perf_counter() - t0:.1f} s)"
        )


if __name__ == "__main__":
    main()
