"""Measure the self-tuning figures: identification of m, c, k (and the bias) in the closed loop.

Run:  python scripts/identification_figures.py [--seeds 200] [--only 1,2,3,4,5,6]

Default slider (m = 1 kg, c = 2 N*s/m, k = 4 N/m), 1 kHz, exact law. The controller keeps the
model's own m, c, k (the loop builds it); only the estimator starts from the prior. The loop passes
v = u/m with the model's m; :class:`NormalisedInput` multiplies it back to the force in N.

1. noise-free, prior m +10 %, c and k +20 %: max relative error of m, c, k over t >= 0.5 s (2 s run)
2. 25 dB, seeds 1..N, same prior: median and p95 of the relative errors at t = 1 s and t = 2 s
3. 10 s periodic reference, integral set, same prior: RMS of x - x_hat over 2-10 s, noise-free and
   25 dB (seeds 1-20), against the integral set given the true model on the same seeds; then the
   same at 25 dB with a probe (--probe-rms 0.3) added to the reference
4. 25 dB, seeds 1..N, priors c and k at +20 % and at -20 %: diverged runs and the worst RMS error
5. accelerometer bias 0.2 m/s^2, integral-bias set, noise-free: max errors from t >= 1 s
6. no excitation: the plant at rest (x0 = 0, xdot0 = 0), reference held at 0, 25 dB noise of the
   default run's sigma: whether ``excited`` ever rises, whether the prior is kept, NaN anywhere
7. the integral-bias set at 25 dB from wrong priors: diverged runs, self-tuning and plain
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np

from accfb_mujoco.numerics.controller import PidController, PidGains
from accfb_mujoco.numerics.equations import EQUATION_SETS
from accfb_mujoco.numerics.estimator import AlgebraicEstimator
from accfb_mujoco.numerics.identification import IdentifierConfig
from accfb_mujoco.numerics.noise import GaussianNoise
from accfb_mujoco.numerics.reference import ReferenceSample, make_reference
from accfb_mujoco.numerics.selftuning import NormalisedInput, SelfTuningConfig, SelfTuningEstimator
from accfb_mujoco.simulation.loop import noise_sigma, run_batch
from accfb_mujoco.simulation.plant import load_plant
from accfb_mujoco.simulation.scenario import Scenario

PRIOR = (1.10, 1.20, 1.20)  # factors on m, c, k
PROBE_RMS = 0.3  # m: the probe of figure 3b's second table


def _sigma(plant, sc: Scenario) -> float:
    """The noise sigma in m/s^2 of the slider's one accelerometer (loop.noise_sigma's only entry)."""
    return float(noise_sigma(plant, sc)[0])


def closed_loop(sc: Scenario, seeds, prior=PRIOR, sigma=None, every_sample=True, bias=False, adopt=True):
    """Run the loop with the self-tuning estimator; return per-sample arrays (n_runs, n_samples)."""
    seeds = list(seeds)
    single = load_plant()
    p = single.params
    if sigma is None:
        sigma = _sigma(single, sc)
    plant = load_plant(n_runs=len(seeds))
    est_cfg = sc.estimator_config()
    cfg = SelfTuningConfig(
        estimator=est_cfg,
        identifier=IdentifierConfig(bias=bias),
        update_period=1e-3 if every_sample else 0.05,
        adopt=adopt,
    )
    st = SelfTuningEstimator(p.mass * prior[0], p.damping * prior[1], p.stiffness * prior[2], cfg, len(seeds))
    rec = {name: [] for name in ("t", "x", "est_x", "m", "c", "k", "b", "excited", "identified", "cond", "sig", "rel")}

    def on_step(step) -> None:
        ident = st.identifier.last
        rec["t"].append(step.t)
        rec["x"].append(step.x[:, 0])  # the slider's one cart
        rec["est_x"].append(np.full(len(seeds), np.nan) if step.est is None else step.est.x[:, 0])
        nan = np.full(len(seeds), np.nan)
        rec["m"].append(nan if ident is None else ident.mass)
        rec["c"].append(nan if ident is None else ident.damping)
        rec["k"].append(nan if ident is None else ident.stiffness)
        rec["b"].append(nan if ident is None or ident.bias is None else ident.bias)
        rec["excited"].append(np.zeros(len(seeds), bool) if ident is None else ident.excited)
        rec["cond"].append(nan if ident is None else ident.condition)
        rec["sig"].append(nan if ident is None else ident.noise_std)
        rec["rel"].append(nan if ident is None else ident.rel_std)
        rec["identified"].append(st.identified.copy())

    config = run_batch(plant, sc, seeds, sigma, on_step, estimator=NormalisedInput(st, p.mass))
    out = {name: np.array(v).T if name != "t" else np.array(v) for name, v in rec.items()}
    out["config"] = config
    out["params"] = p
    return out


def rel_errors(out) -> dict[str, np.ndarray]:
    p = out["params"]
    return {
        "m": np.abs(out["m"] / p.mass - 1),
        "c": np.abs(out["c"] / p.damping - 1),
        "k": np.abs(out["k"] / p.stiffness - 1),
    }


def figure1() -> None:
    out = closed_loop(Scenario(), [1], sigma=0.0)
    t = out["t"]
    err = rel_errors(out)
    sel = t >= 0.5 - 1e-9
    print("\n### 1. noise-free, prior m +10 %, c, k +20 %: max relative error over t >= 0.5 s")
    print("| parameter | max rel. error, t >= 0.5 s | at t = 0.1 s | target |")
    print("|---|---:|---:|---:|")
    for name in "mck":
        print(f"| {name} | {np.nanmax(err[name][0, sel]):.1e} | {err[name][0, 100]:.1e} | 1e-4 |")
    first = t[np.argmax(out["excited"][0])] if out["excited"][0].any() else np.nan
    print(
        f"excited from t = {first:.3f} s; state error max |x - x_hat| over 0.5-2 s: "
        f"{np.nanmax(np.abs(out['x'][0, sel] - out['est_x'][0, sel])):.1e} m"
    )


def figure2(n_seeds: int) -> None:
    out = closed_loop(Scenario(noise_snr_db=25.0), range(1, n_seeds + 1))
    err = rel_errors(out)
    t = out["t"]
    targets = {"m": (1, 3), "c": (1.5, 4.5), "k": (3, 9)}
    print(f"\n### 2. 25 dB, seeds 1-{n_seeds}, same prior: relative error (%)")
    print("| parameter | median at 1 s | p95 at 1 s | median at 2 s | p95 at 2 s | target at 2 s (median / p95) |")
    print("|---|---:|---:|---:|---:|---:|")
    i1, i2 = int(np.argmin(np.abs(t - 1.0))), int(np.argmin(np.abs(t - 2.0)))
    for name in "mck":
        e1, e2 = 100 * err[name][:, i1], 100 * err[name][:, i2]
        print(
            f"| {name} | {np.median(e1):.2f} | {np.percentile(e1, 95):.2f} | {np.median(e2):.2f} | "
            f"{np.percentile(e2, 95):.2f} | {targets[name][0]} / {targets[name][1]} |"
        )
    exc = out["excited"]
    print(
        f"excited at 1 s: {exc[:, i1].mean():.0%} of runs, at 2 s: {exc[:, i2].mean():.0%}; "
        f"identified model in use at 2 s: {out['identified'][:, i2].mean():.0%}; "
        f"median condition at 2 s {np.median(out['cond'][:, i2]):.0f}"
    )


def _true_model_rms(sc: Scenario, seeds, sigma: float, span) -> np.ndarray:
    plant = load_plant(n_runs=len(seeds))
    p = plant.params
    est = AlgebraicEstimator.normalised(p.a, p.b, sc.estimator_config(), n_runs=len(seeds))
    xs, es, ts = [], [], []

    def on_step(step) -> None:
        ts.append(step.t)
        xs.append(step.x[:, 0])  # the slider's one cart
        es.append(np.full(len(seeds), np.nan) if step.est is None else step.est.x[:, 0])

    run_batch(plant, sc, seeds, sigma, on_step, estimator=est)
    t, x, e = np.array(ts), np.array(xs).T, np.array(es).T
    sel = (t >= span[0]) & (t <= span[1])
    return np.sqrt(np.mean((x[:, sel] - e[:, sel]) ** 2, axis=1))


def figure3() -> None:
    sc = Scenario(duration=10.0, reference="periodic")
    print("\n### 3. state without the model: 10 s periodic run, integral set, prior m +10 %, c, k +20 %")
    print("| case | RMS x - x_hat over 2-10 s, self-tuning | integral set with the true model | target |")
    print("|---|---:|---:|---:|")
    out = closed_loop(sc, [1], sigma=0.0, every_sample=False)
    sel = out["t"] >= 2.0 - 1e-9
    rms = np.sqrt(np.mean((out["x"][0, sel] - out["est_x"][0, sel]) ** 2))
    true = _true_model_rms(sc, [1], 0.0, (2.0, 10.0))[0]
    print(f"| noise-free | {rms:.1e} m | {true:.1e} m | 1e-4 m |")
    noisy = replace(sc, noise_snr_db=25.0)
    sigma = _sigma(load_plant(), noisy)
    seeds = list(range(1, 21))
    out = closed_loop(noisy, seeds, sigma=sigma, every_sample=False)
    rms = np.sqrt(np.mean((out["x"][:, sel] - out["est_x"][:, sel]) ** 2, axis=1))
    true = _true_model_rms(noisy, seeds, sigma, (2.0, 10.0))
    print(
        f"| 25 dB, seeds 1-20 (median of runs) | {np.median(rms):.2e} m | {np.median(true):.2e} m | "
        f"ratio {np.median(rms) / np.median(true):.2f} (target <= 1.5) |"
    )
    fixed = closed_loop(noisy, seeds, prior=(1.0, 1.0, 1.0), sigma=sigma, every_sample=False, adopt=False)
    rms_fixed = np.sqrt(np.mean((fixed["x"][:, sel] - fixed["est_x"][:, sel]) ** 2, axis=1))
    label = "25 dB, the self-tuning estimator held at the true model (its own quadrature)"
    print(f"| {label} | {np.median(rms_fixed):.2e} m | | |")
    print(f"ratio of the RMS over all 20 runs together: {np.sqrt(np.mean(rms**2)) / np.sqrt(np.mean(true**2)):.2f}")
    err = rel_errors(out)
    print(
        f"final relative errors (median): m {np.median(err['m'][:, -1]):.2%}, c {np.median(err['c'][:, -1]):.2%}, "
        f"k {np.median(err['k'][:, -1]):.2%}"
    )
    probed = replace(noisy, probe_rms=PROBE_RMS)
    print(
        f"\n3b with a probe: --probe-rms {PROBE_RMS} (m, {probed.probe_min_hz}-{probed.probe_max_hz} Hz) added "
        "to the periodic reference, same seeds and span"
    )
    print("| noise | RMS x - x_hat, self-tuning | integral set with the true model | ratio (target <= 1.5) |")
    print("|---|---:|---:|---:|")
    sigmas = (("25 dB of the probed run", _sigma(load_plant(), probed)), ("the unprobed run's sigma", sigma))
    for label, s in sigmas:
        out = closed_loop(probed, seeds, sigma=s, every_sample=False)
        rms = np.sqrt(np.mean((out["x"][:, sel] - out["est_x"][:, sel]) ** 2, axis=1))
        true = _true_model_rms(probed, seeds, s, (2.0, 10.0))
        err = rel_errors(out)
        print(
            f"| {label} (sigma {s:.3g} m/s^2) | {np.median(rms):.2e} m | {np.median(true):.2e} m | "
            f"{np.median(rms) / np.median(true):.2f} |  final k, c, m error (median): "
            + ", ".join(f"{np.median(err[name][:, -1]):.2%}" for name in "kcm")
        )


def figure4(n_seeds: int) -> None:
    print(f"\n### 4. closed loop driven by the self-tuning estimator, 25 dB, seeds 1-{n_seeds}")
    print("| prior on c and k | diverged runs | worst RMS x - x_hat over 0-2 s | worst max abs x - x* |")
    print("|---|---:|---:|---:|")
    for f in (1.2, 0.8):
        out = closed_loop(Scenario(noise_snr_db=25.0), range(1, n_seeds + 1), prior=(1.0, f, f), every_sample=False)
        ok = np.isfinite(out["est_x"])
        err = np.where(ok, out["x"] - out["est_x"], 0.0)
        rms = np.sqrt(np.sum(err**2, axis=1) / ok.sum(axis=1))
        xref = make_reference("step")(out["t"]).x
        track = np.max(np.abs(out["x"] - xref[None, :]), axis=1)
        print(f"| {f - 1:+.0%} | {out['config']['diverged_runs']} | {np.max(rms):.2e} m | {np.max(track):.3f} m |")


def figure5() -> None:
    sc = Scenario(accel_bias=0.2, equations="integral-bias")
    out = closed_loop(sc, [1], sigma=0.0, bias=True)
    t = out["t"]
    sel = t >= 1.0 - 1e-9
    err = rel_errors(out)
    print("\n### 5. bias 0.2 m/s^2, integral-bias set, noise-free: max error over t >= 1 s")
    print("| quantity | max error, t >= 1 s | target |")
    print("|---|---:|---:|")
    for name in "mck":
        print(f"| {name} (relative) | {np.nanmax(err[name][0, sel]):.1e} | 1e-3 |")
    print(f"| b_a | {np.nanmax(np.abs(out['b'][0, sel] - 0.2)):.1e} m/s^2 | 1e-3 m/s^2 |")


def figure6(n_seeds: int) -> None:
    """The plant at rest, reference 0, the PID on the self-tuning estimate, noise at the default run's sigma."""
    sigma = _sigma(load_plant(), Scenario(noise_snr_db=25.0))
    seeds = list(range(1, n_seeds + 1))
    print(f"\n### 6. no excitation (at rest, reference 0, sigma {sigma:.3g} m/s^2, seeds 1-{n_seeds}, 2 s)")
    print("| estimator | excited ever (runs) | prior kept | NaN | max abs x - x_hat, t >= 0.5 s | max abs x |")
    print("|---|---:|---|---|---:|---:|")
    for kind in ("self-tuning", "algebraic, prior model"):
        plant = load_plant(n_runs=len(seeds))
        p = plant.params
        prior = (p.mass * PRIOR[0], p.damping * PRIOR[1], p.stiffness * PRIOR[2])
        if kind == "self-tuning":
            st = SelfTuningEstimator(*prior, SelfTuningConfig(update_period=1e-3), n_runs=len(seeds))
            est = st
        else:
            st = None
            est = AlgebraicEstimator(*prior, n_runs=len(seeds))  # update() takes the force in N
        controller = PidController(p.mass, p.damping, p.stiffness, PidGains.from_poles((-5.0, -5.0, -5.0)), "exact")
        noise = GaussianNoise(sigma, seeds)
        zero = ReferenceSample(x=0.0, xdot=0.0, xddot=0.0, x_int=0.0)
        h, n = p.timestep, int(round(2.0 / p.timestep))
        plant.reset(0.0, 0.0)
        u = np.zeros(len(seeds))
        ever_excited = np.zeros(len(seeds), bool)
        any_nan = False
        worst = worst_x = 0.0
        for k in range(n + 1):
            y, x, _ = plant.read()
            e = est.update(k * h, y + noise.draw(), u)
            if st is not None:
                ever_excited |= st.identifier.last.excited
            if e is not None:
                any_nan |= bool(np.isnan(e.x).any())
                if k * h >= 0.5:
                    worst = max(worst, float(np.max(np.abs(e.x - x))))
            worst_x = max(worst_x, float(np.max(np.abs(x))))
            u = np.broadcast_to(controller(zero, e), (len(seeds),)).copy()
            if k < n:
                plant.step(u, 1)
        kept = "n/a" if st is None else str(bool(np.all(st.mass == prior[0]) and not st.identified.any()))
        excited = "n/a" if st is None else f"{int(ever_excited.sum())} of {len(seeds)}"
        print(f"| {kind} | {excited} | {kept} | {any_nan} | {worst:.3f} m | {worst_x:.3f} m |")


def figure7() -> None:
    """The integral-bias set at 25 dB from wrong priors: self-tuning against the plain estimator with the prior."""
    sc = Scenario(accel_bias=0.2, equations="integral-bias", noise_snr_db=25.0)
    sigma = _sigma(load_plant(), replace(sc, accel_bias=0.0, equations="integral"))
    seeds = list(range(1, 21))
    print("\n### 7. bias 0.2 m/s^2, integral-bias set, 25 dB, seeds 1-20: diverged runs")
    print("| prior (m, c, k factors) | self-tuning | algebraic estimator with the prior (fed u / prior m) |")
    print("|---|---:|---:|")
    for prior in ((1.0, 1.2, 1.2), (1.0, 0.8, 0.8), (1.1, 1.2, 1.2)):
        out = closed_loop(sc, seeds, prior=prior, sigma=sigma, every_sample=False, bias=True)
        plant = load_plant(n_runs=len(seeds))
        p = plant.params
        model = (p.mass * prior[0], p.damping * prior[1], p.stiffness * prior[2])
        plain = AlgebraicEstimator.from_physical(*model, sc.estimator_config(), n_runs=len(seeds))
        fed = NormalisedInput(plain, p.mass)  # the loop passes u/m_true; the estimator takes u
        config = run_batch(plant, sc, seeds, sigma, lambda step: None, estimator=fed)
        print(
            f"| {prior[0]:g}, {prior[1]:g}, {prior[2]:g} | {out['config']['diverged_runs']} of {len(seeds)} "
            f"| {config['diverged_runs']} of {len(seeds)} |"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=200, help="seeds for figures 2 and 4 (default 200)")
    parser.add_argument("--only", default="1,2,3,4,5,6,7", help="comma-separated figure numbers")
    args = parser.parse_args()
    assert "integral-bias" in EQUATION_SETS
    chosen = {int(s) for s in args.only.split(",")}
    for number, fig in (
        (1, figure1),
        (2, lambda: figure2(args.seeds)),
        (3, figure3),
        (4, lambda: figure4(args.seeds)),
        (5, figure5),
        (6, lambda: figure6(min(args.seeds, 50))),
        (7, figure7),
    ):
        if number in chosen:
            start = time.perf_counter()
            fig()
            print(f"({time.perf_counter() - start:.0f} s)")


if __name__ == "__main__":
    main()
