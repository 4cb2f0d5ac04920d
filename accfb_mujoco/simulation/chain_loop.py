"""Former home of the chains' closed loop: now the one loop of every model, :mod:`.loop`.

Kept for users' scripts that import :func:`run_chain` or :func:`summary` from here (docs before
the one loop named them): thin aliases of :func:`~accfb_mujoco.simulation.loop.simulate_trace` and
:func:`~accfb_mujoco.simulation.trace.summary`.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .loop import simulate_trace
from .plant import Plant
from .scenario import Scenario
from .trace import Trace, summary

__all__ = ["run_chain", "summary"]


def run_chain(
    plant: Plant,
    sc: Scenario,
    seeds=None,
    sigma: np.ndarray | None = None,
    progress: Callable[[float], None] | None = None,
) -> Trace:
    """:func:`~accfb_mujoco.simulation.loop.simulate_trace` (its alias: the one loop runs every model)."""
    return simulate_trace(plant, sc, seeds, progress, sigma=sigma)
