"""Write docs/example/slider_log.csv: one noise-free closed-loop run of the shipped slider, as a log.

The log has the columns ``accfb-estimate`` reads: t (s), acceleration (m/s^2), force (N), and the
true position (m) and velocity (m/s), so that the estimate can be checked against the truth. Row k
pairs the acceleration read at t_k (under the force of row k - 1) with the force applied from t_k
until t_(k+1), as the closed loop itself does.

Run:  python scripts/make_example_log.py [--duration 1.0] [--out docs/example/slider_log.csv]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from accfb_mujoco.numerics.logdata import write_csv_atomically
from accfb_mujoco.simulation.loop import Scenario, simulate
from accfb_mujoco.simulation.plant import load_plant

OUT = Path(__file__).resolve().parents[1] / "docs" / "example" / "slider_log.csv"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=1.0, help="run length in s")
    p.add_argument("--out", type=Path, default=OUT, help="the CSV file to write")
    args = p.parse_args()
    trace = simulate(load_plant(), Scenario(duration=args.duration))
    columns = {
        "t": trace.t,
        "acceleration": trace.y_meas,
        "force": trace.u,
        "position": trace.x,
        "velocity": trace.xdot,
    }
    write_csv_atomically(args.out, columns)
    print(f"wrote {args.out}: {trace.t.size} rows")


if __name__ == "__main__":
    main()
