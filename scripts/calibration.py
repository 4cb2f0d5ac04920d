"""Calibration of the estimates' standard deviations (numerics/uncertainty.py) on the default slider at 25 dB.

Run:  python scripts/calibration.py [--runs 1000] [--seed 1]

The default slider (m, c, k and the initial state read from models/slider.xml), sampled at its
1 kHz for 2 s, open loop: exact zero-order-hold samples under a stepped and sinusoidal force, and
white noise of the sigma that gives 25 dB against the noise-free samples (sigma_for_snr, as the
closed loop sets it). Each seeded run goes through estimate(), once with sigma given and once with
sigma estimated from the run's own samples. For each equation set (its preset) and each estimate:

* ratio: the empirical standard deviation of the error over the runs over the predicted one, at
  t = 0.1, 0.5, 1 and 2 s (sampling error about 1/sqrt(2 R): 2.2 % at R = 1000);
* 2-sigma: the fraction of (run, instant) pairs over eps <= t <= 2 s with |error| <= 2 predicted
  sigma (95.45 % for a Gaussian), sigma given; the worst single instant; and with sigma estimated;
* NEES of (x, xdot): e^T Sigma^-1 e averaged over the runs at each instant, its mean over the
  instants (2 when calibrated) and the fraction of instants inside the chi2(2R)/R 95 % band.

The errors of the exact-ZOH estimator are pure noise (noise-free it is exact to rounding), and
they are linear in the noise whatever the force, so the same holds in the closed loop: the force
changes the signal, not the weights.
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.linalg import expm
from scipy.stats import chi2

from accfb_mujoco import EstimatorConfig, estimate
from accfb_mujoco.numerics.equations import INTEGRAL_BIAS
from accfb_mujoco.numerics.noise import sigma_for_snr
from accfb_mujoco.simulation.plant import load_plant

TIMES = (0.1, 0.5, 1.0, 2.0)  # s
SNR_DB = 25.0
PRESETS = {
    "paper": EstimatorConfig.paper(),
    "integral": EstimatorConfig.recommended(),
    "integral-bias": EstimatorConfig.recommended(equations=INTEGRAL_BIAS),
}


def slider_log(duration: float = 2.0):
    """(t, noise-free acceleration, force held from t_k, truth dict, (m, c, k)) of the default slider."""
    p = load_plant().params
    m, c, k = p.mass, p.damping, p.stiffness
    h = p.timestep
    t = np.arange(int(round(duration / h)) + 1) * h
    u = np.where((t > 0.3) & (t < 1.2), 1.0, 0.0) + 0.5 * np.sin(3.0 * t)
    # exact ZOH of [x, xdot, int x] (int x from t = 0 rides along as a third state)
    M = np.zeros((4, 4))
    M[:3, :3] = [[0.0, 1.0, 0.0], [-k / m, -c / m, 0.0], [1.0, 0.0, 0.0]]
    M[1, 3] = 1.0 / m
    E = expm(M * h)
    Phi, Gamma = E[:3, :3], E[:3, 3]
    x, X, acc = np.array([p.q0[0], p.qdot0[0], 0.0]), np.zeros((t.size, 3)), np.empty(t.size)
    for i in range(t.size):
        X[i] = x
        acc[i] = -k / m * x[0] - c / m * x[1] + (u[i - 1] if i else 0.0) / m
        x = Phi @ x + Gamma * u[i]
    truth = {"x_int": X[:, 2], "x": X[:, 0], "xdot": X[:, 1], "x0": np.full(t.size, X[0, 0])}
    truth["xdot0"], truth["bias"] = np.full(t.size, X[0, 1]), np.zeros(t.size)
    return t, acc, u, truth, (m, c, k)


def calibrate(runs: int, seed: int, duration: float = 2.0) -> dict:
    """The calibration figures of every preset: {set: {...}} (module docstring)."""
    t, acc, u, truth, (m, c, k) = slider_log(duration)
    sigma = sigma_for_snr(acc, SNR_DB)
    y = acc + sigma * np.random.default_rng(seed).standard_normal((runs, t.size))
    force = np.broadcast_to(u, (runs, t.size))
    out = {"sigma": sigma, "runs": runs}
    lo, hi = chi2.ppf([0.025, 0.975], 2 * runs) / runs
    for name, cfg in PRESETS.items():
        given = estimate(t, y, force, mass=m, damping=c, stiffness=k, config=cfg, noise_std=sigma)
        found = estimate(t, y, force, mass=m, damping=c, stiffness=k, config=cfg)
        fields = ["x_int", "x", "xdot", "x0", "xdot0"] + (["bias"] if given.bias is not None else [])
        rows = {}
        span = (t >= cfg.eps - 1e-9) & (t <= duration + 1e-9)
        for f in fields:
            e = getattr(given, f) - truth[f]
            sd = getattr(given, f"{f}_std")
            ratio = [
                float(np.std(e[:, i], ddof=1) / sd[0, i]) for i in (int(round(tt / (t[1] - t[0]))) for tt in TIMES)
            ]
            ok = np.isfinite(sd[0]) & span
            inside = np.abs(e[:, ok]) <= 2 * sd[:, ok]
            e_found = getattr(found, f) - truth[f]
            inside_found = np.abs(e_found[:, ok]) <= 2 * getattr(found, f"{f}_std")[:, ok]
            rows[f] = {
                "ratio": ratio,
                "coverage": float(inside.mean()),
                "instants": (float(inside.mean(axis=0).min()), float(inside.mean(axis=0).max())),
                "coverage_estimated": float(inside_found.mean()),
            }
        ok = np.isfinite(given.x_std[0]) & span
        ex, ev = (given.x - truth["x"])[:, ok], (given.xdot - truth["xdot"])[:, ok]
        sx, sv, cxv = given.x_std[:, ok], given.xdot_std[:, ok], given.cov_x_xdot[:, ok]
        det = sx**2 * sv**2 - cxv**2
        nees = (sv**2 * ex**2 - 2 * cxv * ex * ev + sx**2 * ev**2) / det  # e^T Sigma^-1 e of (x, xdot)
        mean = nees.mean(axis=0)
        rows["nees"] = {
            "mean": float(mean.mean()),
            "in_band": float(((mean >= lo) & (mean <= hi)).mean()),
            "band": (lo, hi),
        }
        out[name] = rows
    return out


def table(res: dict) -> str:
    """The figures as a Markdown table."""
    head = (
        "| set | estimate | "
        + " | ".join(f"ratio t = {tt:g} s" for tt in TIMES)
        + " | within 2 sigma | per instant | sigma estimated |"
    )
    lines = [head, "|" + "---|" * (2 + len(TIMES) + 3)]
    for name in PRESETS:
        for f, r in res[name].items():
            if f == "nees":
                continue
            ratios = " | ".join(f"{v:.3f}" for v in r["ratio"])
            lo, hi = r["instants"]
            lines.append(
                f"| {name} | {f} | {ratios} | {100 * r['coverage']:.2f} % | {100 * lo:.1f}-{100 * hi:.1f} % "
                f"| {100 * r['coverage_estimated']:.2f} % |"
            )
    lines += ["", "| set | mean NEES of (x, xdot) | instants inside the chi2(2R)/R 95 % band |", "|---|---|---|"]
    for name in PRESETS:
        n = res[name]["nees"]
        lines.append(f"| {name} | {n['mean']:.3f} (2 when calibrated) | {100 * n['in_band']:.1f} % |")
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=1000, help="seeded runs")
    p.add_argument("--seed", type=int, default=1, help="seed of the noise")
    args = p.parse_args()
    res = calibrate(args.runs, args.seed)
    print(f"default slider, 25 dB: sigma = {res['sigma']:.4g} m/s^2, {args.runs} runs, seed {args.seed}\n")
    print(table(res))


if __name__ == "__main__":
    main()
