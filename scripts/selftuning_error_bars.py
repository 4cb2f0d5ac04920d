"""Measure the self-tuning error bars with dropped samples (docs/identification.md, "Error bars on the state estimate").

Run:  python scripts/selftuning_error_bars.py [--seeds 200] [--duration 6] [--drop-rate 0.01]

The default slider in the closed loop at 25 dB with a probe of 0.05 m, ``--identify``, the samples
dropped at the given rate; the prior m +20 %, k -12 % (then the prior equal to the plant). For each:
the share of the estimates that carry a finite std, and the share of the (run, instant) pairs whose
x and xdot errors lie within ±2 predicted sigma from 1 s and from 3 s on. About 20 s of CPU per 200
seeds of 6 s.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from accfb_mujoco.simulation.loop import simulate_trace
from accfb_mujoco.simulation.plant import load_plant
from accfb_mujoco.simulation.scenario import Scenario

BLOCK = 50  # runs per batched simulation
FROM = (1.0, 3.0)  # s: the coverage is counted from these instants on


def measure(seeds: int, duration: float, drop_rate: float, prior: tuple[float, float]) -> str:
    """One line: the finite share and the coverages, for a prior of (m, k) factors."""
    p = load_plant().params
    sc = Scenario(
        identify=True,
        noise_snr_db=25.0,
        drop_rate=drop_rate,
        duration=duration,
        probe_rms=0.05,
        prior_mass=prior[0] * p.mass,
        prior_stiffness=prior[1] * p.stiffness,
        seed=1,
    )
    finite = estimates = 0
    inside, pairs = np.zeros((len(FROM), 2)), np.zeros(len(FROM))
    for lo in range(1, seeds + 1, BLOCK):
        block = list(range(lo, min(lo + BLOCK, seeds + 1)))
        tr = simulate_trace(load_plant(n_runs=len(block)), sc, block)
        has = np.isfinite(tr.est_x[:, :, 0])
        std = tr.est_x_std[:, :, 0]
        finite += int(np.isfinite(std[has]).sum())
        estimates += int(has.sum())
        for a, t_from in enumerate(FROM):
            late = (tr.t >= t_from)[None, :] & has & np.isfinite(std)
            for i, q in enumerate(("x", "xdot")):
                error = getattr(tr, f"est_{q}")[:, :, 0] - getattr(tr, q)[:, :, 0]
                inside[a, i] += (np.abs(error) <= 2.0 * getattr(tr, f"est_{q}_std")[:, :, 0])[late].sum()
            pairs[a] += late.sum()
    cover = "; ".join(
        f"from {t:g} s: x {inside[a, 0] / pairs[a]:.2%}, xdot {inside[a, 1] / pairs[a]:.2%}" for a, t in enumerate(FROM)
    )
    return f"finite std {finite} of {estimates} estimates ({finite / estimates:.2%}); within ±2σ {cover}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=200)
    parser.add_argument("--duration", type=float, default=6.0)
    parser.add_argument("--drop-rate", type=float, default=0.01)
    args = parser.parse_args()
    for name, prior in (("prior m +20 %, k -12 %", (1.2, 0.88)), ("prior = the plant", (1.0, 1.0))):
        t0 = time.process_time()
        line = measure(args.seeds, args.duration, args.drop_rate, prior)
        print(f"{name}, {args.seeds} seeds, {args.duration:g} s, drops {args.drop_rate:g}: {line} "
              f"({time.process_time() - t0:.0f} s CPU)")  # fmt: skip


if __name__ == "__main__":
    main()
