"""Write docs/example/chain2_log.csv: an open-loop run of the shipped chain2 in MuJoCo, as a chain's log.

The log has the columns ``accfb-estimate --model chain2`` reads: t (s), force (N), one
``acceleration:<sensor>`` column (m/s^2) per accelerometer of the model, and the true state per
cart, ``position:<joint>`` (m) and ``velocity:<joint>`` (m/s), so that the estimate can be checked
against the truth. Row k pairs the reading at t_k (under the force of row k - 1; row 0 under none)
with the force applied from t_k until t_(k+1), held over one physics step.

Run:  python scripts/make_chain_log.py [--model chain2] [--duration 1.5] [--out docs/example/chain2_log.csv]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from accfb_mujoco.model_files import model_file
from accfb_mujoco.numerics.logdata import write_csv_atomically
from accfb_mujoco.simulation.plant import load_plant

OUT = Path(__file__).resolve().parents[1] / "docs" / "example" / "chain2_log.csv"


def force(t: np.ndarray) -> np.ndarray:
    """The open-loop force in N: a sine and a step, enough to move both carts."""
    return 0.5 * np.sin(2.1 * t) + 0.3 * (t > 0.7)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default="chain2", help="a shipped model's name or an MJCF file")
    p.add_argument("--duration", type=float, default=1.5, help="run length in s")
    p.add_argument("--out", type=Path, default=OUT, help="the CSV file to write")
    args = p.parse_args()
    plant = load_plant(model_file(args.model))
    h = plant.params.timestep
    t = np.arange(int(round(args.duration / h)) + 1) * h
    u = force(t)
    y, x = np.empty((t.size, plant.system.p)), np.empty((t.size, plant.system.n))
    plant.reset()
    for k in range(t.size):
        readings, state = plant.sense()  # at t_k, under the force of row k - 1
        y[k], x[k] = readings[0], state[0]
        plant.step(np.array([u[k]]), 1)
    p_ = plant.params
    c = p_.n_carts
    columns = {"t": t, "force": u}
    columns |= {f"acceleration:{s}": y[:, r] for r, s in enumerate(p_.sensor_names)}
    columns |= {f"position:{j}": x[:, k] for k, j in enumerate(p_.joint_names)}
    columns |= {f"velocity:{j}": x[:, c + k] for k, j in enumerate(p_.joint_names)}
    write_csv_atomically(args.out, columns)
    print(f"wrote {args.out}: {t.size} rows")


if __name__ == "__main__":
    main()
