"""The general estimator on the slider: ``--equations general``, behind the slider estimator's interface.

The slider m x'' + c x' + k x = u read by one accelerometer on it is the linear plant of order 2
with M = m, D = c, K = k, b = 1 and S = 1 (:func:`~.statespace.from_mechanical`). The general
estimator (:mod:`.general_estimator`) estimates it through the forced and free response of each
window, exactly at any sample rate; :class:`GeneralSliderEstimator` feeds it the slider loop's
samples and normalised forces v = u/m and returns the slider's :class:`~.config.Estimate`, so that
every command, recording and figure of the slider takes it like an equation set.

There is no quadrature to choose (the forced response is the exact zero-order hold) and no bias
state: like the integral set, it does not know of an accelerometer bias.

Made with ``noise_std``, it carries the exact standard deviation of every estimate, the general
estimator's (:mod:`.general_uncertainty`), read as the slider's
:class:`~.uncertainty.EstimateStd` (:attr:`GeneralSliderEstimator.std`), so that the loop, the
recordings and the Monte Carlo take its error bars as the algebraic estimator's. With
``GeneralEstimatorConfig(eps="auto", max_std=M)`` the general estimator's gate
(:mod:`.autogate`) decides, per run, from which sample the estimate is used, as on the slider's
equation sets; :meth:`GeneralSliderEstimator.auto_warning` gives its never-reached line.
"""

from __future__ import annotations

import numpy as np

from .config import Estimate
from .general_estimator import GeneralEstimator, GeneralEstimatorConfig
from .statespace import from_mechanical
from .uncertainty import EstimateStd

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
        eps, t_max and windows as the slider's (polynomial weights, m = n = 2); with eps="auto" and
        max_std, the estimate is used per run once its predicted position std is at most max_std
        (``noise_std`` is then needed).
    n_runs : int
    noise_std : float or array of shape (n_runs,), optional
        The accelerometer noise's sigma in m/s^2: the estimates then carry their standard deviations
        (:attr:`std`). None (the default): none, at no cost.
    error_bars : bool
        Whether :attr:`std` gives them (``carries_std``); False keeps ``noise_std`` for eps="auto"'s
        gate alone (a run recorded without error bars).
    """

    def __init__(
        self,
        mass: float,
        damping: float,
        stiffness: float,
        h: float,
        config: GeneralEstimatorConfig,
        n_runs: int = 1,
        noise_std=None,
        error_bars: bool = True,
    ) -> None:
        if not (np.isfinite(mass) and mass > 0):
            raise ValueError(f"the mass must be a finite value > 0 kg, got {mass}")
        self.mass = float(mass)
        self.n_runs = n_runs
        if noise_std is not None:  # one sigma, or one per run: the general estimator's (n_runs, p = 1)
            noise_std = np.broadcast_to(np.asarray(noise_std, dtype=float).reshape(-1, 1), (n_runs, 1))
        self._est = GeneralEstimator(slider_system(mass, damping, stiffness), h, config, n_runs, noise_std=noise_std)
        self.carries_std = noise_std is not None and error_bars  # whether :attr:`std` has the standard deviations

    @property
    def std(self) -> EstimateStd | None:
        """The standard deviations of the latest sample's estimate, per run, as the slider's
        :class:`~.uncertainty.EstimateStd` (the one cart's column of the general estimator's); NaN
        where no estimate exists; None without ``noise_std``."""
        s = self._est.std if self.carries_std else None
        if s is None:
            return None
        return EstimateStd(
            x_int=s.x_int[:, 0],
            x=s.x[:, 0],
            xdot=s.xdot[:, 0],
            x0=s.x0[:, 0],
            xdot0=s.xdot0[:, 0],
            bias=None,
            cov_x_xdot=s.cov_x_xdot[:, 0],
        )

    def auto_warning(self) -> str | None:
        """With eps="auto": the one line for the runs whose estimate never reached max_std, or was given
        up (:meth:`.general_estimator.GeneralEstimator.auto_warning`); None otherwise."""
        return self._est.auto_warning()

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
