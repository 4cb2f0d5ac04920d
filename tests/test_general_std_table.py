"""The general estimator's shared table of standard deviations (:class:`StdTable`): the same numbers, bit for
bit, as a run that carries its own covariance, on the grid, up to a drop and off the grid.

From a run's first drop on, both estimators keep to the table through their constant difference from
it (GV6): the drop cases here check that a run which carried its own covariance until then joins the
kept path with the same bits; that the kept path equals the covariance carried throughout (to 1e-12
relative) is tests/test_general_difference.py's."""

import numpy as np
import pytest
from test_general_uncertainty import chain2, chain2_two_sensors

from accfb_mujoco import GeneralEstimatorConfig
from accfb_mujoco.numerics.general_estimator import GeneralEstimator
from accfb_mujoco.numerics.general_uncertainty import StdTable

H = 1e-3
STD_FIELDS = ("x", "xdot", "x_int", "x0", "xdot0", "bias", "cov_x_xdot", "state", "noise_std", "exact")


def stds(sys, cfg, y, t, sigma, tabled, n_runs=1):
    """Every sample's GeneralEstimateStd, with the shared table or carried."""
    est = GeneralEstimator(sys, H, cfg, n_runs=n_runs, noise_std=sigma)
    est._tabled = tabled
    out = []
    for k in range(t.size):
        est.update(t[k], y[:, k], 0.0)
        out.append(est.std)
    return out, est


def assert_same(a, b):
    """Every field of every sample: None in both, or NaN where NaN and else ==. Checked a field at a time over
    all the samples at once (np.array_equal, equal_nan); a field that differs is then found sample by sample."""
    assert len(a) == len(b)
    for f in STD_FIELDS:
        fa, fb = [getattr(s, f) for s in a], [getattr(s, f) for s in b]
        assert [v is None for v in fa] == [v is None for v in fb], f
        fa, fb = [v for v in fa if v is not None], [v for v in fb if v is not None]
        if not fa:
            continue
        try:
            if np.array_equal(np.stack(fa), np.stack(fb), equal_nan=True):
                continue
        except ValueError:  # shapes that differ between samples: compared one by one
            pass
        for k, (va, vb) in enumerate(zip(fa, fb, strict=True)):
            np.testing.assert_array_equal(va, vb, err_msg=f"{f}, sample {k}")  # NaN where NaN, else ==
        assert len({np.shape(v) for v in fa + fb}) > 1, f  # equal one by one only by broadcasting


CASES = [  # windows short enough that a run of 1.2 s passes t_max twice
    ("chain2", GeneralEstimatorConfig(eps=0.25, t_max=0.5, windows=1)),
    ("chain2", GeneralEstimatorConfig(eps=0.15, t_max=0.45, windows=2)),
    ("two", GeneralEstimatorConfig(eps=0.125, t_max=0.5, windows=3)),
    ("chain2", GeneralEstimatorConfig(eps=0.2, t_max=0.55, windows=2, bias=True)),
]


@pytest.mark.parametrize("case, cfg", CASES)
@pytest.mark.parametrize("event", ["none", "drop", "late drop", "off grid"])
def test_table_equals_the_carried_covariance(case, cfg, event):
    sys = chain2() if case == "chain2" else chain2_two_sensors()
    rng = np.random.default_rng(7)
    K, R = 1200, 3  # past t_max twice: restarts (and the cross-fade) are tabled too
    t = 0.25 + H * np.arange(K)  # a first sample off t = 0: the table's rows are by index
    y = rng.normal(scale=0.05, size=(R, K, sys.p))
    if event == "drop":
        y[1, 100, 0] = np.nan  # before the first estimate (every case: eps >= 0.125 s)
    elif event == "late drop":
        y[:, 800, 0] = np.nan
    elif event == "off grid":
        t[600:] += 0.3 * H
    sigma = np.array([0.05, 0.02])[: sys.p]
    tabled, est = stds(sys, cfg, y, t, sigma, True, R)
    carried, _ = stds(sys, cfg, y, t, sigma, False, R)
    assert_same(tabled, carried)
    assert (est._table is None) == (event != "none")  # a drop or an interval off the grid left it
    assert sum(np.isfinite(s.x).all() for s in carried) > 450  # something was compared (one window: 500)


def test_table_per_run_sigma_and_bounded_memory():
    sys = chain2_two_sensors()
    cfg = GeneralEstimatorConfig(eps=0.3, t_max=0.9, windows=2)
    sigma = np.array([[0.05, 0.02], [0.01, 0.03]])  # (n_runs, p): no shared sigma
    y = np.random.default_rng(3).normal(scale=0.05, size=(2, 1000, 2))
    t = H * np.arange(1000)
    tabled, est = stds(sys, cfg, y, t, sigma, True, 2)
    carried, _ = stds(sys, cfg, y, t, sigma, False, 2)
    assert est._table is not None
    assert_same(tabled, carried)
    assert est._table.rows * 8 * 2 * (est._var is None) > 0
    assert StdTable(None, H, 10**6).rows == StdTable.BLOCK  # a huge row: one block at least
