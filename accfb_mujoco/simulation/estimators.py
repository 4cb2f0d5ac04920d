"""The estimator of a run, made from its scenario and plant: one factory, outside the loops that run it.

:func:`make_estimator` builds what the slider loop (:func:`~accfb_mujoco.simulation.loop.run_batch`)
runs on a one-cart plant: the algebraic estimator of the scenario's equation set, the general
estimator of any linear plant (``equations="general"``), or the self-tuning estimator
(``identify``). :func:`make_chain_estimator` builds what the chain loop
(:func:`~accfb_mujoco.simulation.chain_loop.run_chain_batch`) runs: the general estimator of the
plant's linear model, with the tunables of :func:`estimator_config`. A loop given no estimator
calls its factory; a caller may pass any object with the same ``update`` instead.

Run:  python -c "from accfb_mujoco.simulation import estimators as e, plant, scenario as s
      print(e.make_estimator(plant.load_plant(), s.Scenario(), 1))"
"""

from __future__ import annotations

from ..numerics.estimator import AlgebraicEstimator
from ..numerics.general_estimator import GeneralEstimator, GeneralEstimatorConfig, recommended_config
from ..numerics.general_slider import GENERAL, GeneralSliderEstimator
from ..numerics.selftuning import NormalisedInput, SelfTuningConfig, SelfTuningEstimator
from .plant import Plant
from .scenario import Scenario, control_steps


def make_estimator(plant: Plant, sc: Scenario, n_runs: int):
    """The slider loop's estimator of ``sc`` on the one-cart ``plant``, for ``n_runs`` runs.

    Its ``update(t, y, v)`` takes the force held before t divided by the plant's m; the self-tuning
    estimator, which takes newtons, is wrapped in ``NormalisedInput`` with that m (see
    :func:`identifier`).
    """
    p = plant.params
    _, _, h = control_steps(sc, p.timestep)
    if sc.identify:
        tuner = SelfTuningEstimator(*sc.prior(p), SelfTuningConfig(estimator=sc.estimator_config()), n_runs=n_runs)
        return NormalisedInput(tuner, p.mass)  # the loop passes u/m with the plant's m: back to u
    if sc.equations == GENERAL:
        return GeneralSliderEstimator(p.mass, p.damping, p.stiffness, h, sc.general_config(), n_runs)
    return AlgebraicEstimator.normalised(p.a, p.b, sc.estimator_config(), n_runs=n_runs)


def identifier(estimator) -> SelfTuningEstimator | None:
    """The self-tuning estimator behind one :func:`make_estimator` made (whose identification a run
    records), or None."""
    inner = getattr(estimator, "estimator", None)
    return inner if isinstance(inner, SelfTuningEstimator) else None


def estimator_config(plant: Plant, sc: Scenario) -> GeneralEstimatorConfig:
    """The general estimator's tunables of a run on ``plant``: the scenario's eps, t_max and windows,
    or, with both None, chosen by conditioning for the plant at the control period; a bias per
    accelerometer is estimated when the scenario has ``accel_bias``."""
    _, _, h = control_steps(sc, plant.params.timestep)
    if sc.eps is None:
        return recommended_config(plant.system, h, bias=bool(sc.accel_bias))
    return sc.general_config(bias=bool(sc.accel_bias))


def make_chain_estimator(
    plant: Plant, sc: Scenario, n_runs: int, config: GeneralEstimatorConfig | None = None
) -> GeneralEstimator:
    """The chain loop's estimator: the general estimator of ``plant``'s linear model, for ``n_runs`` runs,
    with ``config`` (default: :func:`estimator_config`'s, which may cost a conditioning search);
    ``update(t, y, u)`` takes the readings (n_runs, p) and the force in N."""
    _, _, h = control_steps(sc, plant.params.timestep)
    return GeneralEstimator(plant.system, h, estimator_config(plant, sc) if config is None else config, n_runs)
