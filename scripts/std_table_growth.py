"""The worst per-sample cost of a live run past its prebuilt standard-deviation table.

A live core (``live_controller``: the estimator and controller accfb-sim runs, the one
accfb-control and the MuJoCo callback step) on the slider or a chain (``--model``) with error bars is fed
zero samples at 1 kHz and each ``step`` is timed in CPU time of the thread (``time.thread_time``:
other processes' time on a shared machine left out), the shared tables' rows counted per sample. The
tables (numerics/uncertainty.py and general_uncertainty.py, ``StdTable``) used to grow a block of 1024
rows at once when a run first needed them (about 40 ms on the slider, 60-75 ms on chain2: a stall every
1.024 s); they now grow a row or two per sample, kept a block ahead by the live core's prefetch
(numerics/table_growth.py). The figures depend on the machine.

Python's cyclic garbage collector adds pauses of its own (a few ms every few hundred samples here):
``--no-gc`` switches it off for the measurement, to see the table's share alone.

Run:  python scripts/std_table_growth.py [--seconds 10] [--equations integral] [--model chain2] [--no-gc]
"""

from __future__ import annotations

import argparse
import gc
import time

import numpy as np

from accfb_mujoco.model_files import model_file
from accfb_mujoco.numerics.table_growth import GrowingTable
from accfb_mujoco.simulation.live import live_controller
from accfb_mujoco.simulation.plant import load_plant
from accfb_mujoco.simulation.scenario import Scenario


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=10.0, help="samples fed, in s of the run at 1 kHz")
    p.add_argument("--equations", default="integral", help="the slider's equation set")
    p.add_argument("--model", default="slider", help="a shipped model: slider, chain2, chain3 (chains: 0.05 m/s^2)")
    p.add_argument("--no-gc", action="store_true", help="switch Python's garbage collector off while measuring")
    args = p.parse_args()
    if args.no_gc:
        gc.disable()
    plant = load_plant(model_file(args.model))
    if plant.scalar:
        sc = Scenario(noise_std=0.1, equations=args.equations, duration=args.seconds)
    else:
        sc = Scenario.for_chain(noise_std=0.05, duration=args.seconds)
    for kind in GrowingTable.kinds:  # tables built from nothing, as at a process's start
        kind._shared.clear()
    core = live_controller(plant, sc)
    zero = 0.0 if core.scalar else [0.0] * core.sensors
    n = round(args.seconds / 1e-3)
    cost, rows = np.empty(n), np.zeros(n, dtype=np.int64)
    before = 0
    for k in range(n):
        t0 = time.thread_time()
        core.step(k * 1e-3, zero)
        cost[k] = time.thread_time() - t0
        built = sum(t.built for kind in GrowingTable.kinds for t in kind._shared.values())
        rows[k], before = built - before, built
    warm = slice(100, None)  # past the first estimate and the table's first rows
    c = cost[warm] * 1e6
    gc_note = ", gc off" if args.no_gc else ""
    print(
        f"{n} samples, {args.model}, {args.equations if plant.scalar else 'general'} set, error bars on{gc_note}: "
        f"step CPU time median {np.median(c):.0f} µs, "
        f"99.9th percentile {np.percentile(c, 99.9):.0f} µs, max {c.max():.0f} µs; "
        f"steps over 1 ms: {int((c > 1000).sum())}, over 5 ms: {int((c > 5000).sum())}"
    )
    print(
        f"table rows built per sample after the first 100: at most {rows[warm].max()}, "
        f"{rows.sum()} in all (a block ahead of the last sample)"
    )


if __name__ == "__main__":
    main()
