"""estimate(..., std=False): no sigma, no variance; the estimates the same bit for bit."""

import numpy as np
import pytest

from accfb_mujoco import GeneralEstimatorConfig, estimate, from_mechanical
from accfb_mujoco.numerics.api import FIELDS, STD_FIELDS
from accfb_mujoco.numerics.equations import EQUATION_SETS
from accfb_mujoco.numerics.estimator import EstimatorConfig


def slider_samples():
    rng = np.random.default_rng(11)
    t = np.arange(0.0, 1.0, 1e-3)
    acc = -0.4 * np.cos(2.0 * t) + rng.normal(scale=0.02, size=(2, t.size))
    acc[1, 400] = np.nan  # a dropped sample
    return t, acc, rng.normal(size=(2, t.size))


def chain():
    return from_mechanical(
        [[1.0, 0.0], [0.0, 0.5]], [[2.3, -0.3], [-0.3, 0.3]], [[6.0, -2.0], [-2.0, 2.0]], [1.0, 0.0], np.eye(2)
    )


@pytest.mark.parametrize("equations", ["paper", "integral-bias"])
def test_slider_without_std(equations):
    t, acc, force = slider_samples()
    cfg = EstimatorConfig(equations=EQUATION_SETS[equations])
    kw = dict(mass=1.0, damping=0.5, stiffness=4.0, config=cfg)
    on, off = estimate(t, acc, force, **kw), estimate(t, acc, force, std=False, **kw)
    for name in (*FIELDS, "bias", "dropped", "t"):
        np.testing.assert_array_equal(getattr(off, name), getattr(on, name), err_msg=name)
    assert np.isfinite(on.x_std).any()
    for name in (*STD_FIELDS, "bias_std", "cov_x_xdot", "noise_std"):
        assert getattr(off, name) is None, name
    assert list(off.columns()) == ["t", *FIELDS] + (["bias"] if equations == "integral-bias" else [])
    with pytest.raises(ValueError, match="noise_std is for the standard deviations"):
        estimate(t, acc, force, std=False, noise_std=0.02, **kw)
    with pytest.raises(TypeError, match="std must be True or False"):
        estimate(t, acc, force, std="no", **kw)


@pytest.mark.parametrize("bias", [False, True])
def test_chain_without_std(bias):
    t = np.arange(0.0, 1.5, 1e-3)
    rng = np.random.default_rng(5)
    acc = rng.normal(scale=0.05, size=(2, t.size, 2))
    acc[0, 700, 1] = np.nan
    force = rng.normal(size=(2, t.size))
    cfg = GeneralEstimatorConfig(eps=0.5, t_max=2.0, windows=1, bias=bias)
    on = estimate(t, acc, force, system=chain(), config=cfg)
    off = estimate(t, acc, force, system=chain(), config=cfg, std=False)
    for name in (*FIELDS, "bias", "dropped", "t"):
        np.testing.assert_array_equal(getattr(off, name), getattr(on, name), err_msg=name)
    assert np.isfinite(on.x_std).any()
    for name in (*STD_FIELDS, "bias_std", "cov_x_xdot", "noise_std", "std_exact"):
        assert getattr(off, name) is None, name
    with pytest.raises(KeyError):
        off["x_std"]
    with pytest.raises(ValueError, match="noise_std is for the standard deviations"):
        estimate(t, acc, force, system=chain(), config=cfg, std=False, noise_std=0.05)


def test_eps_auto_needs_the_standard_deviations():
    import numpy as np
    import pytest

    from accfb_mujoco import EstimatorConfig, estimate

    t = np.arange(200) * 1e-3
    with pytest.raises(ValueError, match="needs std=True"):
        estimate(
            t,
            np.zeros_like(t),
            np.zeros_like(t),
            mass=1.0,
            damping=0.0,
            stiffness=4.0,
            config=EstimatorConfig(eps="auto", max_std=0.005),
            std=False,
        )
