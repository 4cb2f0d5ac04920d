"""``GeneralEstimator.std_for``: the standard deviations for other accelerometer sigmas, the estimator
unchanged, are those of an estimator made with them, bit for bit, whichever way the covariance is
carried (the shared table, kept to it through a difference after a drop, carried off the grid): sigma
enters only where the covariance is read (Cov = sum_r sigma_r^2 E Q^(r) E^T). A live rig whose
accelerometers' sigma is estimated as the samples come reads the covariance so."""

from __future__ import annotations

import numpy as np
import pytest

from accfb_mujoco import GeneralEstimator, from_mechanical
from accfb_mujoco.numerics.general_estimator import GeneralEstimatorConfig, recommended_config

SYSTEM = from_mechanical(  # two carts, the force on the first, an accelerometer on each
    [[1.0, 0.0], [0.0, 0.5]],
    [[2.3, -0.3], [-0.3, 0.3]],
    [[6.0, -2.0], [-2.0, 2.0]],
    [1.0, 0.0],
    [[1.0, 0.0], [0.0, 1.0]],
)
H = 1e-3


@pytest.mark.parametrize("path", ["table", "kept", "off-grid"])
def test_std_for_is_the_std_of_an_estimator_made_with_that_sigma(path):
    rng = np.random.default_rng(4)
    K, runs = 1800, 3
    t = np.arange(K) * H
    if path == "off-grid":
        t = t + np.r_[0.0, rng.uniform(-0.2, 0.2, K - 1)] * H
    y = rng.normal(scale=0.05, size=(K, runs, 2))
    if path == "kept":
        y[rng.random((K, runs, 2)) < 0.01] = np.nan
        y[0] = 0.0
    u = np.sin(3.0 * t)
    cfg = recommended_config(SYSTEM, H)
    sigma = np.array([[0.03, 0.01], [0.02, 0.02], [0.05, 0.0]])
    made = GeneralEstimator(SYSTEM, H, cfg, n_runs=runs, noise_std=sigma)
    unit = GeneralEstimator(SYSTEM, H, cfg, n_runs=runs, noise_std=1.0)
    checked = 0
    for k in range(K):
        e_made = made.update(t[k], y[k], u[k])
        unit.update(t[k], y[k], u[k])
        if e_made is None or k % 97:
            continue
        ours, theirs = unit.std_for(sigma), made.std
        for field in ("x", "xdot", "x_int", "x0", "xdot0", "cov_x_xdot"):
            assert np.array_equal(getattr(ours, field), getattr(theirs, field), equal_nan=True), (k, field)
        assert np.array_equal(ours.noise_std, sigma)
        checked += 1
    assert checked >= 5


def test_std_for_needs_a_fixed_eps_and_a_carried_covariance():
    cfg = recommended_config(SYSTEM, H)
    assert GeneralEstimator(SYSTEM, H, cfg).std_for(0.1) is None  # made without noise_std: nothing carried
    auto = GeneralEstimatorConfig(eps="auto", max_std=0.01, t_max=cfg.t_max, windows=cfg.windows)
    with pytest.raises(ValueError, match="fixed eps"):
        GeneralEstimator(SYSTEM, H, auto, noise_std=0.1).std_for(0.2)
