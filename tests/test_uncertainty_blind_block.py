"""A drop in a blind spell longer than a block of rows read through a difference Q (V11).

With one window and eps of 100 samples, the 64 samples after a restart have no estimate: the
block of rows that starts there reads nothing of Q (no component touched), and its rows are the
table's NaN. It used to divide by the size of that empty read (ZeroDivisionError).
"""

import numpy as np

from accfb_mujoco.numerics.equations import EQUATION_SETS
from accfb_mujoco.numerics.estimator import AlgebraicEstimator, EstimatorConfig

LAZY_RTOL = 3e-13  # as tests/test_uncertainty.py: the table with Q against the carried covariance


def test_a_drop_in_a_blind_spell_longer_than_a_block_of_rows():
    cfg = EstimatorConfig(eps=0.1, t_max=0.3, windows=1, equations=EQUATION_SETS["integral"])
    t = np.arange(0.0, 0.5, 0.001)  # a restart at 0.3 s, blind until 0.4 s
    sigma = np.array([0.1, 0.2])
    lazy = AlgebraicEstimator.normalised(-0.3, -20.0, cfg, n_runs=2, noise_std=sigma)
    carried = AlgebraicEstimator.normalised(-0.3, -20.0, cfg, n_runs=2, noise_std=sigma)
    carried._std_tabled = False
    blind = 0
    for k in range(t.size):
        y = np.array([np.nan if k in (305, 420) else 0.0, 0.0])
        lazy.update(t[k], y, 0.0)
        carried.update(t[k], y, 0.0)
        got, want = lazy.std.x, carried.std.x
        np.testing.assert_array_equal(np.isnan(got), np.isnan(want), err_msg=str(k))
        np.testing.assert_allclose(got, want, rtol=LAZY_RTOL, atol=0, err_msg=str(k))
        blind += k > 305 and bool(np.isnan(got).all())
    assert lazy._home is not None  # the table through Q, not the carried path
    assert blind > 64  # the spell outlasted a block of rows
