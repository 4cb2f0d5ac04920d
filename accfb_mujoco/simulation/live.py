"""The live core of a run, made from a model and a scenario: :func:`live_controller`.

:class:`~accfb_mujoco.numerics.live.LiveController` is numpy only; this factory reads the plant
(MuJoCo compiles the model file, the single source of m, c, k and the timestep) and the
scenario's settings, and builds what the offline loops would run: the slider's estimator
(:func:`~accfb_mujoco.simulation.estimators.make_estimator`: any equation set, the general
estimator, self-tuning with ``identify``) and PID, or a chain's general estimator and flat-output
tracking. Noise, bias and dropped samples are the samples' business, not the controller's: a
scenario's ``noise_snr_db``, ``accel_bias`` and ``drop_rate`` describe what the offline loop adds
to the readings (a chain's estimator estimates the bias when ``accel_bias`` is set).

Run:  python -c "from accfb_mujoco.simulation import live, plant, scenario
      c = live.live_controller(plant.load_plant(), scenario.Scenario()); print(c.step(0.0, 0.0))"
"""

from __future__ import annotations

from ..numerics.live import LiveController
from .controllers import make_controller
from .estimators import check_chain, make_estimator
from .plant import Plant
from .scenario import Scenario, check_scenario


def live_controller(plant: Plant, sc: Scenario) -> LiveController:
    """The :class:`~accfb_mujoco.numerics.live.LiveController` of one run of ``sc`` on ``plant``'s model.

    The slider (one cart, one accelerometer): the estimator of ``sc`` and the PID on its reference
    (the settings checked against the plant, :func:`~.scenario.check_scenario`). A chain: the
    general estimator with eps and t_max as ``sc`` gives them or chosen by conditioning, and
    flat-output tracking of ``sc.distance`` over ``sc.move_duration`` with the poles at
    ``sc.poles[0]``. What the offline loop would run (its ``make_estimator``, ``make_controller``).
    Refused settings raise :class:`~.scenario.SettingError`.
    """
    if plant.scalar:
        check_scenario(sc, plant.params)
    else:
        check_chain(sc)
    sigma = sc.noise_std  # the sensor's sigma, if the user states it: the estimates then carry their std
    estimator = make_estimator(plant, sc, 1, sigma)
    return LiveController(estimator, make_controller(plant, sc), plant.system.p, plant.scalar)
