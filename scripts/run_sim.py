"""Thin wrapper around the ``accfb-sim`` console script: ``python scripts/run_sim.py --help``."""

import sys

from accfb_mujoco.cli.sim import main

if __name__ == "__main__":
    sys.exit(main())
