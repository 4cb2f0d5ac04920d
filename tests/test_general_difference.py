"""A chain's runs that drop samples keep to the shared table through their constant differences from its
reference (:mod:`accfb_mujoco.numerics.general_difference`): the same standard deviations, to rounding, as
runs that carry their own covariance from the first sample (``_pure``), over restarts, the cross-fade, x(0)'s
freeze, drops before the first estimate (held, then found at a sample the run reads) and after it, and an
interval off the grid after the drops (every run then carries its own from there)."""

import numpy as np
import pytest
from test_general_uncertainty import chain2, chain2_two_sensors

from accfb_mujoco import GeneralEstimatorConfig
from accfb_mujoco.numerics.general_difference import KeptToTable
from accfb_mujoco.numerics.general_estimator import GeneralEstimator

H = 1e-3
# the largest relative difference from the carried covariance over every field and sample (each bound about
# 10x the worst measured): one accelerometer 1.1e-12 and 1.2e-12, two 3.9e-15, a bias state (young windows,
# cond P up to 1e9) 3.3e-11
CASES = [
    ("chain2", GeneralEstimatorConfig(eps=0.25, t_max=0.5, windows=1), 1e-11),
    ("chain2", GeneralEstimatorConfig(eps=0.15, t_max=0.45, windows=2), 1e-11),
    ("two", GeneralEstimatorConfig(eps=0.125, t_max=0.5, windows=3), 1e-13),
    ("chain2", GeneralEstimatorConfig(eps=0.2, t_max=0.55, windows=2, bias=True), 3e-10),
]
FIELDS = ("x", "xdot", "x_int", "x0", "xdot0", "bias")


def stds(sys, cfg, y, t, sigma, pure):
    est = GeneralEstimator(sys, H, cfg, n_runs=y.shape[0], noise_std=sigma)
    if pure:
        est._tabled, est._pure = False, True
    out, kept = [], []
    for k in range(t.size):
        est.update(t[k], y[:, k], 0.0)
        out.append(est.std)
        kept.append(est._kept is not None)
    return out, kept


def worst_difference(a, b):
    """The largest relative difference of every std, cov(x, xdot) (of std x std xdot) and the state's covariance
    (of the product of its stds), NaN where NaN in both."""
    worst = 0.0
    for sa, sb in zip(a, b, strict=True):
        pairs = [(getattr(sa, f), getattr(sb, f), None) for f in FIELDS]
        pairs.append((sa.cov_x_xdot, sb.cov_x_xdot, sb.x * sb.xdot))
        d = np.sqrt(np.einsum("rii->ri", sb.state))
        pairs.append((sa.state, sb.state, d[:, :, None] * d[:, None, :]))
        for va, vb, scale in pairs:
            if va is None:
                assert vb is None
                continue
            np.testing.assert_array_equal(np.isnan(va), np.isnan(vb))
            ok = np.isfinite(vb)
            if ok.any():
                den = np.abs(vb[ok]) if scale is None else scale[ok]
                worst = max(worst, float(np.max(np.abs(va[ok] - vb[ok]) / den)))
        np.testing.assert_array_equal(sa.exact, sb.exact)
    return worst


@pytest.mark.parametrize("case, cfg, bound", CASES)
@pytest.mark.parametrize("off_grid", [False, True])
def test_kept_to_the_table_equals_the_carried_covariance(case, cfg, bound, off_grid, monkeypatch):
    sys = chain2() if case == "chain2" else chain2_two_sensors()
    rng = np.random.default_rng(5)
    K, R = 1300, 4  # past t_max twice: restarts, the cross-fade and x(0)'s freeze
    t = H * np.arange(K)
    if off_grid:
        t[1000:] += 0.3 * H
    y = rng.normal(scale=0.05, size=(R, K, sys.p))
    dropped = rng.random((R, K, sys.p)) < 0.02
    dropped[:, 0] = False
    dropped[2, 1:4] = True  # held (the read samples do not determine the state yet), found later
    y[dropped] = np.nan
    sigma = np.array([0.05, 0.02])[: sys.p]
    mends = []
    monkeypatch.setattr(KeptToTable, "mended", lambda self, r, f=KeptToTable.mended: (mends.append(r), f(self, r)))
    kept, on_table = stds(sys, cfg, y, t, sigma, pure=False)
    carried, on_own = stds(sys, cfg, y, t, sigma, pure=True)
    assert worst_difference(kept, carried) < bound
    assert not any(on_own)
    assert all(on_table[2:1000])  # from the first drop (run 2, sample 1) until the interval off the grid
    assert any(on_table[1000:]) != off_grid
    assert mends  # a held sample found at a sample its run read: mended in its difference itself
    assert sum(np.isfinite(s.x).all() for s in carried) > 500  # something was compared


def test_one_drop_carries_only_its_run(monkeypatch):
    """Runs that read a sample keep their difference as it was; the run that drops it carries its own over it."""
    sys, cfg = chain2(), GeneralEstimatorConfig(eps=0.15, t_max=0.45, windows=2)
    y = np.random.default_rng(2).normal(scale=0.05, size=(3, 400, 1))
    y[1, 300] = np.nan
    opened = []
    monkeypatch.setattr(
        KeptToTable,
        "open",
        lambda self, runs, k, f=KeptToTable.open: (opened.append((runs.tolist(), k)), f(self, runs, k))[1],
    )
    est = GeneralEstimator(sys, H, cfg, n_runs=3, noise_std=0.05)
    for k in range(400):
        est.update(k * H, y[:, k], 0.0)
    assert opened == [([1], 300)]
    s = est.std
    assert s.x[0, 0] == s.x[2, 0]  # the runs that read every sample: the table's, the same bits
    assert np.isfinite(s.x).all() and s.x[1, 0] != s.x[0, 0]  # the drop's noise is the prediction's
    assert est._kept.differs.tolist() == [False, True, False]
