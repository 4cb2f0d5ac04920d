"""accfb-mujoco: acceleration feedback via algebraic state estimation, in MuJoCo and Rerun.

A reproduction of Delpoux, Sira-Ramirez and Floquet, "Acceleration Feedback via an algebraic
state estimation method" (IEEE CDC 2013). The package root holds the public API, which needs
numpy only: the estimator (:func:`estimate` over whole arrays, :class:`AlgebraicEstimator` one
sample at a time), its configuration and equation sets, the estimator of any linear chain of
carts (:class:`GeneralEstimator`, or :func:`estimate` with ``system=`` a :class:`LinearSystem`),
the identifier of m, c, k and the self-tuning estimator built on it
(:class:`SelfTuningEstimator`), and the PID controller. MuJoCo lives in
:mod:`accfb_mujoco.simulation`, Rerun in :mod:`accfb_mujoco.recording`, the commands in
:mod:`accfb_mujoco.cli`; importing the root loads neither.

Examples
--------
>>> import numpy as np
>>> import accfb_mujoco as ab
>>> t = np.arange(0.0, 0.5, 1e-3)  # x = 0.1 cos(2t): m = 1 kg, c = 0, k = 4 N/m, no force
>>> result = ab.estimate(t, -0.4 * np.cos(2 * t), np.zeros_like(t), mass=1.0, damping=0.0, stiffness=4.0,
...                      config=ab.EstimatorConfig.paper())
>>> print(f"x({t[-1]:g} s) = {result.x[-1]:.6f} m, true {0.1 * np.cos(2 * t[-1]):.6f} m")
x(0.499 s) = 0.054198 m, true 0.054198 m
"""

from .numerics.api import EstimationResult, estimate, identify
from .numerics.controller import PidController, PidGains
from .numerics.equations import EQUATION_SETS, INTEGRAL, INTEGRAL_BIAS, PAPER, EquationSet
from .numerics.estimator import AlgebraicEstimator, Estimate, EstimatorConfig
from .numerics.general_estimator import GeneralEstimate, GeneralEstimator, GeneralEstimatorConfig
from .numerics.identification import Identification, Identifier, IdentifierConfig
from .numerics.selftuning import SelfTuningConfig, SelfTuningEstimate, SelfTuningEstimator
from .numerics.statespace import LinearSystem, from_mechanical

__version__ = "0.1.0"

__all__ = [
    "EQUATION_SETS",
    "INTEGRAL",
    "INTEGRAL_BIAS",
    "PAPER",
    "AlgebraicEstimator",
    "EquationSet",
    "Estimate",
    "EstimationResult",
    "EstimatorConfig",
    "GeneralEstimate",
    "GeneralEstimator",
    "GeneralEstimatorConfig",
    "Identification",
    "Identifier",
    "IdentifierConfig",
    "LinearSystem",
    "PidController",
    "PidGains",
    "SelfTuningConfig",
    "SelfTuningEstimate",
    "SelfTuningEstimator",
    "estimate",
    "from_mechanical",
    "identify",
    "__version__",
]
