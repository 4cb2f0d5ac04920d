"""Print cond P(t) over a window for every equation set, for the shipped plant.

Run:  python scripts/conditioning.py [--model PATH]

The staggered windows of the estimator (two by default) hand over when the oldest reaches
t_max, so the supplying window's age stays in [t_max/2, t_max]: with t_max = 2 s that is
1-2 s, where cond P(t) is near its minimum for this plant.
"""

import argparse

import numpy as np

from accfb_mujoco.numerics.equations import EQUATION_SETS, condition_numbers
from accfb_mujoco.simulation.plant import load_plant

TIMES = (0.01, 0.05, 0.1, 0.2, 0.5, 1.0, 1.5, 2.0, 3.0, 5.0, 10.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", metavar="PATH", default=None, help="MJCF model (default: the shipped slider)")
    p = load_plant(parser.parse_args().model).params
    print(f"cond P(t) for a = {p.a:g} 1/s, b = {p.b:g} 1/s^2\n")
    print("| window time t (s) | " + " | ".join(EQUATION_SETS) + " |")
    print("|---:|" + "---:|" * len(EQUATION_SETS))
    table = {name: condition_numbers(eq, np.array(TIMES), p.a, p.b) for name, eq in EQUATION_SETS.items()}
    for i, t in enumerate(TIMES):
        print(f"| {t:g} | " + " | ".join(f"{table[n][i]:.1e}" for n in EQUATION_SETS) + " |")
    fine = np.linspace(0.05, 10.0, 2000)
    for name, eq in EQUATION_SETS.items():
        c = condition_numbers(eq, fine, p.a, p.b)
        print(f"\n{name}: minimum {c.min():.1e} at t = {fine[c.argmin()]:.2f} s")


if __name__ == "__main__":
    main()
