"""The general estimator on the slider: ``--equations general``, behind the slider estimator's interface.

The slider m x'' + c x' + k x = u read by one accelerometer on it is the linear plant of order 2
with M = m, D = c, K = k, b = 1 and S = 1 (:func:`~.statespace.from_mechanical`). The general
estimator (:mod:`.general_estimator`) estimates it through the forced and free response of each
window, exactly at any sample rate; :class:`GeneralSliderEstimator` feeds it the slider loop's
samples and normalised forces v = u/m and returns the slider's :class:`~.config.Estimate`, so that
every command, recording and figure of the slider takes it like an equation set.

There is no quadrature to choose (the forced response is the exact zero-order hold) and no bias
state: like the integral set, it does not know of an accelerometer bias.
"""

from __future__ import annotations

import numpy as np

from .config import Estimate
from .general_estimator import GeneralEstimator, GeneralEstimatorConfig
from .statespace import from_mechanical

GENERAL = "general"  # the name the commands' --equations takes for it


def slider_system(mass: float, damping: float, stiffness: float):
    """The slider as a :class:`~.statespace.LinearSystem`: x = [x; xdot], y = x''."""
    return from_mechanical(mass, damping, stiffness, [1.0], [[1.0]], ("slider",), ("accelerometer",))


class GeneralSliderEstimator:
    """:class:`~.general_estimator.GeneralEstimator` on the slider, with the slider estimator's ``update``.

    Parameters
    ----------
    mass, damping, stiffness : float
        m in kg, c in N*s/m, k in N/m of the estimator's model.
    h : float
        Sample period in s (the general estimator needs a uniform grid).
    config : GeneralEstimatorConfig
        eps, t_max and windows as the slider's (polynomial weights, m = n = 2).
    n_runs : int
    """

    def __init__(
        self, mass: float, damping: float, stiffness: float, h: float, config: GeneralEstimatorConfig, n_runs: int = 1
    ) -> None:
        if not (np.isfinite(mass) and mass > 0):
            raise ValueError(f"the mass must be a finite value > 0 kg, got {mass}")
        self.mass = float(mass)
        self.n_runs = n_runs
        self._est = GeneralEstimator(slider_system(mass, damping, stiffness), h, config, n_runs)

    @property
    def dropped(self) -> np.ndarray:
        """Non-finite samples replaced so far, per run."""
        return self._est.dropped

    def update(self, t: float, y, v) -> Estimate | None:
        """Take the samples y in m/s^2 (n_runs,) read at t in s while v = u/m in m/s^2 acted."""
        y = np.asarray(y, dtype=float).reshape(self.n_runs, 1)
        e = self._est.update(t, y, np.asarray(v, dtype=float).reshape(-1) * self.mass)
        if e is None:
            return None
        return Estimate(
            x_int=e.x_int[:, 0],
            x=e.x[:, 0],
            xdot=e.xdot[:, 0],
            x0=e.x0[:, 0],
            xdot0=e.xdot0[:, 0],
            window_x0=e.window_x0[:, 0],
            window_xdot0=e.window_xdot0[:, 0],
            window_start=e.window_start,
        )
