"""The Python configurations refuse what they cannot run when they are made, in one ValueError naming
the setting: a string where a time belongs, None, a bool for a count, a name for a config. Before,
``EstimatorConfig(t_max="a")`` raised numpy's TypeError, ``SelfTuningConfig(estimator="paper")`` and
``GeneralEstimatorConfig(bias="yes")`` were taken and failed (or ran) later, and
``EstimatorConfig(equations="paper")`` failed deep inside the estimator with an AttributeError; an
equation set may now be given by its name, as ``Scenario`` and the commands take it."""

from __future__ import annotations

import numpy as np
import pytest

from accfb_mujoco import (
    EQUATION_SETS,
    EstimatorConfig,
    GeneralEstimatorConfig,
    IdentifierConfig,
    SelfTuningConfig,
    estimate,
)

BAD = [
    (EstimatorConfig, "eps", None),
    (EstimatorConfig, "eps", "0.05"),
    (EstimatorConfig, "t_max", "a"),
    (EstimatorConfig, "t_max", float("nan")),
    (EstimatorConfig, "windows", True),
    (EstimatorConfig, "windows", 2.0),
    (EstimatorConfig, "equations", "general"),
    (EstimatorConfig, "equations", 3),
    (GeneralEstimatorConfig, "t_max", None),
    (GeneralEstimatorConfig, "bias", "yes"),
    (GeneralEstimatorConfig, "bias", 1),
    (SelfTuningConfig, "estimator", "paper"),
    (SelfTuningConfig, "identifier", 3),
    (SelfTuningConfig, "adopt", "no"),
    (SelfTuningConfig, "update_period", "0.1"),
    (SelfTuningConfig, "prior_chi2", None),
    (SelfTuningConfig, "prior_rejections", True),
    (IdentifierConfig, "window", "3"),
    (IdentifierConfig, "memory", None),
    (IdentifierConfig, "bias", 1),
    (IdentifierConfig, "max_condition", None),
    (IdentifierConfig, "iterations", False),
]


@pytest.mark.parametrize(("cls", "name", "value"), BAD, ids=[f"{c.__name__}-{n}-{v!r}" for c, n, v in BAD])
def test_a_setting_that_cannot_run_is_one_value_error_naming_it(cls, name, value):
    with pytest.raises(ValueError) as info:
        cls(**{name: value})
    message = str(info.value)
    assert "\n" not in message
    assert name.replace("_", " ") in message.replace("_", " ") or name in message


@pytest.mark.parametrize("name", list(EQUATION_SETS))
def test_an_equation_set_by_its_name_is_that_set_and_estimates_the_same_bits(name):
    assert EstimatorConfig(equations=name).equations is EQUATION_SETS[name]
    rng = np.random.default_rng(5)
    t = np.arange(400) * 1e-3
    u = np.sin(5 * t)
    y = rng.normal(scale=0.05, size=t.size)
    by_name = estimate(t, y, u, mass=1.0, damping=2.0, stiffness=4.0, config=EstimatorConfig(equations=name))
    by_set = estimate(
        t, y, u, mass=1.0, damping=2.0, stiffness=4.0, config=EstimatorConfig(equations=EQUATION_SETS[name])
    )
    assert np.array_equal(by_name.x, by_set.x, equal_nan=True) and np.isfinite(by_name.x[-1])
    assert np.array_equal(by_name.x_std, by_set.x_std, equal_nan=True)


def test_numpy_numbers_and_flags_still_read():
    assert EstimatorConfig(eps=np.float64(0.02), t_max=np.float32(1.0)).eps == 0.02
    assert SelfTuningConfig(adopt=np.bool_(False)).adopt == np.False_
    assert GeneralEstimatorConfig(bias=np.bool_(True)).bias
