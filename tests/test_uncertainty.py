"""The standard deviation that travels with the estimate (numerics/uncertainty.py), exact.

The oracle: every estimate is linear in the samples, so feeding unit impulses as the runs of one
batch (noise-free otherwise, zero force) gives each sample's weight in each estimate, and the exact
standard deviation sigma * sqrt(sum of squared weights) by brute force. The tracker must match it to
rounding at every instant, NaN exactly where no estimate exists, for every equation set, both
quadratures, 1 to 3 windows (cross-fade, restarts, x(0) freeze, int x carried across restarts),
dropped samples (predicted from an estimate, in a blind spell too) and irregular timestamps.
"""

import numpy as np
import pytest

from accfb_mujoco.numerics.equations import EQUATION_SETS
from accfb_mujoco.numerics.estimator import AlgebraicEstimator, EstimatorConfig
from accfb_mujoco.numerics.quadrature import QUADRATURES
from accfb_mujoco.numerics.series import estimate_series
from accfb_mujoco.numerics.uncertainty import StdTable
from accfb_mujoco.simulation.plant import load_plant

A, B = -0.3, -20.0  # 1/s, 1/s^2: a plant other than the shipped one
H = 0.01  # s
T = np.arange(0.0, 1.6, H)  # past two restarts at t_max = 0.6 s
NAMES = ("x_int", "x", "xdot", "x0", "xdot0")
RTOL = 1e-12  # measured worst 7.2e-14 (integral-bias set, irregular times with drops), median 8e-15
LAZY_RTOL = 3e-13  # the table with a constant difference (V11) against the carried covariance: measured worst
# 7.4e-14 on the standard deviations, 1.0-1.5e-13 of sigma_x sigma_xdot on cov(x, xdot) where it crosses zero
DROPS = [20, 21, 60, 61, 62, 100, 121, 122]  # after eps, at and after restarts (blind spells with one window)


def irregular_times(n=160, seed=3):
    rng = np.random.default_rng(seed)
    return np.cumsum(np.concatenate([[0.0], rng.uniform(0.6 * H, 1.4 * H, n - 1)]))


def impulse_weights(cfg, t, drop=(), a=A, b=B):
    """Each sample's weight in each estimate, (K, fields, samples), NaN rows where none exists."""
    K = t.size
    y = np.zeros((K + 1, K))
    y[np.arange(1, K + 1), np.arange(K)] = 1.0
    y[:, list(drop)] = np.nan
    est = AlgebraicEstimator.normalised(a, b, cfg, n_runs=K + 1)
    out = np.full((K, 6, K), np.nan)
    for k in range(K):
        e = est.update(t[k], y[:, k], 0.0)
        if e is None:
            continue
        fields = [getattr(e, name) for name in NAMES] + ([e.bias] if e.bias is not None else [])
        for i, f in enumerate(fields):
            out[k, i] = f[1:] - f[0]
    return out


def tracked(cfg, t, drop=(), sigma=1.0, a=A, b=B):
    """The tracker's std of each field (K, 6) and cov(x, xdot) (K,), one run fed zeros (NaN dropped)."""
    est = AlgebraicEstimator.normalised(a, b, cfg, noise_std=sigma)
    std, cov = np.full((t.size, 6), np.nan), np.full(t.size, np.nan)
    for k in range(t.size):
        est.update(t[k], np.nan if k in drop else 0.0, 0.0)
        s = est.std
        std[k] = [getattr(s, name)[0] for name in NAMES] + [np.nan if s.bias is None else s.bias[0]]
        cov[k] = s.cov_x_xdot[0]
    return std, cov


def assert_exact(cfg, t, drop=(), sigma=1.0):
    W = impulse_weights(cfg, t, drop)
    want = sigma * np.sqrt(np.sum(W * W, axis=2))
    want_cov = sigma**2 * np.sum(W[:, 1] * W[:, 2], axis=1)
    got, cov = tracked(cfg, t, drop, sigma)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))  # NaN exactly where no estimate exists
    assert np.isfinite(got[:, 1]).sum() > 0.8 * t.size
    np.testing.assert_allclose(got, want, rtol=RTOL, atol=0)
    # a covariance crosses zero: relative to its scale std(x) std(xdot) (the correlation to RTOL)
    scale = want[:, 1] * want[:, 2]
    bad = np.abs(cov - want_cov) > RTOL * (np.abs(want_cov) + scale)
    assert not bad.any(), (cov[bad], want_cov[bad])
    np.testing.assert_array_equal(np.isnan(cov), np.isnan(want_cov))


@pytest.mark.parametrize("windows", [1, 2, 3])
@pytest.mark.parametrize("quad", QUADRATURES)
@pytest.mark.parametrize("name", list(EQUATION_SETS))
def test_std_equals_the_impulse_oracle(name, quad, windows):
    cfg = EstimatorConfig(eps=0.05, t_max=0.6, equations=EQUATION_SETS[name], quadrature=quad, windows=windows)
    assert_exact(cfg, T, sigma=0.7)


@pytest.mark.parametrize("windows", [1, 2])
@pytest.mark.parametrize("name", list(EQUATION_SETS))
def test_std_with_dropped_samples_and_irregular_times(name, windows):
    cfg = EstimatorConfig(eps=0.05, t_max=0.6, equations=EQUATION_SETS[name], windows=windows)
    assert_exact(cfg, T, drop=DROPS)
    assert_exact(cfg, irregular_times())
    assert_exact(cfg, irregular_times(), drop=DROPS)


def test_std_of_the_recommended_preset_on_the_shipped_slider():
    plant = load_plant().params
    t = np.arange(0.0, 2.6, 5e-3)  # past the first window's restart at t_max = 2 s (x(0) frozen)
    W = impulse_weights(EstimatorConfig.recommended(), t, a=plant.a, b=plant.b)
    want = np.sqrt(np.sum(W * W, axis=2))
    est = AlgebraicEstimator.normalised(plant.a, plant.b, EstimatorConfig.recommended(), noise_std=1.0)
    got = np.full_like(want, np.nan)
    for k in range(t.size):
        est.update(t[k], 0.0, 0.0)
        got[k, :5] = [getattr(est.std, name)[0] for name in NAMES]
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
    np.testing.assert_allclose(got, want, rtol=RTOL)


def test_a_batch_dropping_different_samples_has_each_runs_std():
    """Runs that drop different samples part ways: each keeps its own covariance, as if alone."""
    cfg = EstimatorConfig(eps=0.05, t_max=0.6, windows=1)
    y = np.zeros((3, T.size))
    y[1, [30, 61, 62]] = np.nan
    y[2, [2, 3, 90]] = np.nan  # held, found by the fit before the first estimate, then after it
    sigma = np.array([0.5, 1.0, 2.0])
    batch = AlgebraicEstimator.normalised(A, B, cfg, n_runs=3, noise_std=sigma)
    alone = [AlgebraicEstimator.normalised(A, B, cfg, noise_std=s) for s in sigma]
    for k in range(T.size):
        batch.update(T[k], y[:, k], 0.0)
        for r, est in enumerate(alone):
            est.update(T[k], y[r, k], 0.0)
            for name in NAMES:
                np.testing.assert_allclose(getattr(batch.std, name)[r], getattr(est.std, name)[0], rtol=1e-12)


def test_series_gives_the_streams_std_on_an_irregular_grid():
    cfg = EstimatorConfig(eps=0.05, t_max=0.6, windows=2)
    t = irregular_times()
    out = estimate_series(AlgebraicEstimator.normalised(A, B, cfg, noise_std=0.3), t, np.zeros(t.size), 0.0)
    got, cov = tracked(cfg, t, sigma=0.3)
    for i, name in enumerate(NAMES):
        np.testing.assert_allclose(out[f"{name}_std"][0], got[:, i], rtol=1e-12)
    np.testing.assert_allclose(out["cov_x_xdot"][0], cov, rtol=1e-12)
    assert "bias_std" not in out


@pytest.mark.parametrize("name", list(EQUATION_SETS))
@pytest.mark.parametrize("drop", [(1,), (2,), (1, 2, 3), (10, 30, 60), (3, 4, 41, 90)])
def test_std_with_samples_dropped_before_the_first_estimate(name, drop):
    """The repair fits those to the read samples (held at the second and third, found later): covered
    by a shadow batch of impulses at the first estimate."""
    cfg = EstimatorConfig(eps=0.05, t_max=0.6, equations=EQUATION_SETS[name], windows=2)
    assert_exact(cfg, T, drop=drop)
    assert_exact(cfg, irregular_times(), drop=drop)


def test_off_by_default_and_bit_identical_when_on():
    cfg = EstimatorConfig.paper(t_max=0.6)
    rng = np.random.default_rng(1)
    y = rng.normal(size=(2, T.size))
    y[1, 40] = np.nan
    plain = AlgebraicEstimator.normalised(A, B, cfg, n_runs=2)
    assert plain.std is None
    with_std = AlgebraicEstimator.normalised(A, B, cfg, n_runs=2, noise_std=0.1)
    for k in range(T.size):
        e0, e1 = plain.update(T[k], y[:, k], 0.0), with_std.update(T[k], y[:, k], 0.0)
        assert (e0 is None) == (e1 is None)
        if e0 is not None:
            for name in NAMES:
                assert np.array_equal(getattr(e0, name), getattr(e1, name), equal_nan=True)


def test_noise_free_sigma_gives_zero_std_and_a_bad_sigma_is_refused():
    est = AlgebraicEstimator.normalised(A, B, EstimatorConfig(), noise_std=0.0)
    for k in range(20):
        est.update(k * H, 0.0, 0.0)
    assert est.std.x[0] == 0.0 and est.std.xdot[0] == 0.0
    with pytest.raises(ValueError, match="noise_std"):
        AlgebraicEstimator.normalised(A, B, EstimatorConfig(), noise_std=-1.0)


# -- estimate(): the standard deviations and the sigma they use -----------------------------------------


def forced_slider_log(sigma, runs, seed, m=1.0, c=2.0, k=4.0, h=1e-3, duration=2.0):
    """Exact ZOH samples of m x'' + c x' + k x = u under a stepped and sinusoidal force, plus white noise."""
    from accfb_mujoco import from_mechanical

    s = from_mechanical([[m]], [[c]], [[k]], [1.0], [[1.0]])
    t = np.arange(int(round(duration / h)) + 1) * h
    u = np.where((t > 0.3) & (t < 1.2), 1.0, 0.0) + 0.5 * np.sin(3.0 * t)
    Phi, Gamma = s.zoh(h)
    x, X, acc = np.array([0.1, -0.4]), np.zeros((t.size, 2)), np.empty(t.size)
    for i in range(t.size):
        X[i] = x
        acc[i] = s.C[0] @ x + s.Dy[0] * (u[i - 1] if i else 0.0)
        x = Phi @ x + Gamma * u[i]
    y = acc + sigma * np.random.default_rng(seed).standard_normal((runs, t.size))
    return t, y, np.broadcast_to(u, (runs, t.size)), X


def test_estimate_carries_the_streams_std_for_a_given_sigma():
    from accfb_mujoco import estimate

    t, y, u, _ = forced_slider_log(0.05, 2, seed=4)
    cfg = EstimatorConfig.recommended(equations=EQUATION_SETS["integral-bias"])
    result = estimate(t, y, u, mass=1.0, damping=2.0, stiffness=4.0, config=cfg, noise_std=[0.05, 0.1])
    est = AlgebraicEstimator(1.0, 2.0, 4.0, cfg, noise_std=1.0)
    for k in range(t.size):
        est.update(t[k], y[0, k], u[0, k - 1] if k else 0.0)
        for name in NAMES + ("bias",):
            want = getattr(est.std, name)[0]
            np.testing.assert_allclose(getattr(result, f"{name}_std")[:, k], [0.05 * want, 0.1 * want], rtol=1e-12)
    np.testing.assert_array_equal(result.noise_std, [0.05, 0.1])
    assert np.isnan(result.x_std[:, t < 0.049]).all() and np.isfinite(result.x_std[:, t > 0.051]).all()


def test_estimate_estimates_sigma_with_the_identifiers_estimator():
    """sigma-hat over 200 seeds at sigma = 0.05 m/s^2, 2001 samples: mean within 1 %, spread about
    1/sqrt(2 * 400 differences) = 3.5 % (measured 1.0034 and 3.5 % at 300 seeds). One implementation:
    the identifier's NoiseLevel, with the plant known (the force's share subtracted, not regressed);
    on this open-loop log the identifier's regression gives nearly the same sigma."""
    from accfb_mujoco import Identifier, estimate, from_mechanical
    from accfb_mujoco.numerics.identification import NoiseLevel

    sigma, runs = 0.05, 200
    t, y, u, _ = forced_slider_log(sigma, runs, seed=5)
    result = estimate(t, y, u, mass=1.0, damping=2.0, stiffness=4.0)
    ident = Identifier(n_runs=runs)
    known = NoiseLevel(runs, model=from_mechanical([[1.0]], [[2.0]], [[4.0]], [1.0], [[1.0]]))
    read = np.ones(runs, dtype=bool)
    for k in range(t.size):
        ident.update(t[k], y[:, k], u[:, k - 1] if k else 0.0, solve=False)
        known.take(t[k], y[:, k], u[:, k - 1] if k else np.zeros(runs), read, True)
    np.testing.assert_array_equal(result.noise_std, np.sqrt(known.variance()))  # one implementation
    regressed = np.sqrt(ident.noise_variance())
    assert np.abs(regressed / result.noise_std - 1).max() < 0.02  # the identifier's mode, the same class
    ratio = result.noise_std / sigma
    assert abs(ratio.mean() - 1) < 0.01 and 0.025 < ratio.std() < 0.045, (ratio.mean(), ratio.std())
    given = estimate(t, y, u, mass=1.0, damping=2.0, stiffness=4.0, noise_std=result.noise_std)
    np.testing.assert_array_equal(given.x_std, result.x_std)


def test_noise_free_data_gives_std_near_zero_not_nan_and_short_logs_nan():
    from accfb_mujoco import estimate

    t, y, u, _ = forced_slider_log(0.0, 1, seed=0, duration=1.0)
    result = estimate(t, y[0], u[0], mass=1.0, damping=2.0, stiffness=4.0)
    assert 0 <= result.noise_std < 1e-9
    assert np.isfinite(result.x_std[t > 0.051]).all() and np.nanmax(result.x_std) < 1e-9
    short = estimate(t[:30], y[0, :30], u[0, :30], mass=1.0, damping=2.0, stiffness=4.0)
    assert np.isnan(short.noise_std) and np.isnan(short.x_std).all()
    with pytest.raises(ValueError, match="noise_std"):
        estimate(t, y[0], u[0], mass=1.0, damping=2.0, stiffness=4.0, noise_std=-0.1)


@pytest.mark.parametrize("drop", [(), (70,)])
def test_the_shared_table_gives_the_carried_covariances_bits(drop):
    """On a uniform grid the standard deviations come from a per-process table (a lookup per sample);
    they are the bits the covariance carried sample by sample gives until a drop, and after it (the
    table's through a constant difference, (V11)) the same to rounding."""
    cfg = EstimatorConfig(eps=0.05, t_max=0.6, windows=2, equations=EQUATION_SETS["integral-bias"])
    sigma = np.array([0.3, 0.7])
    tabled = AlgebraicEstimator.normalised(A, B, cfg, n_runs=2, noise_std=sigma)
    carried = AlgebraicEstimator.normalised(A, B, cfg, n_runs=2, noise_std=sigma)
    carried._std_tabled = False
    for k in range(T.size):
        y = np.nan if k in drop else 0.0
        tabled.update(T[k], y, 0.0)
        carried.update(T[k], y, 0.0)
        assert (tabled._std_table is not None) == (k > 0 and (not drop or k < drop[0]))
        assert (tabled._home is not None) == bool(drop and k >= drop[0])
        for name in (*NAMES, "bias", "cov_x_xdot"):
            got, want = getattr(tabled.std, name), getattr(carried.std, name)
            if not drop or k < drop[0]:
                assert np.array_equal(got, want, equal_nan=True), (k, name)
            else:
                np.testing.assert_allclose(got, want, rtol=LAZY_RTOL, atol=0, err_msg=f"{k} {name}")
    y = np.where(np.isin(np.arange(T.size), drop), np.nan, 0.0)
    out = estimate_series(AlgebraicEstimator.normalised(A, B, cfg, n_runs=2, noise_std=sigma), T, y, 0.0)
    assert np.array_equal(out["x_std"][:, -1], tabled.std.x)
    np.testing.assert_allclose(out["x_std"][:, -1], carried.std.x, rtol=LAZY_RTOL)


def stds(est) -> np.ndarray:
    """Every standard deviation of an estimator's latest sample, (7, n_runs) (the bias NaN without one)."""
    s = est.std
    bias = np.full(est.n_runs, np.nan) if s.bias is None else s.bias
    return np.array([*(getattr(s, name) for name in NAMES), bias, s.cov_x_xdot])


BATCH_DROPS = {  # run -> dropped samples, on T (eps = 5 samples, restarts at 60 and 120)
    "after eps, two in a row, before, at and after a restart": {0: [20, 21, 59, 60, 61, 100]},
    "before the first estimate (the second sample, held ones) and later": {0: [1, 2, 3, 40]},
    "a batch, each run its own": {0: [30, 61, 62], 1: [2, 3, 90, 91], 2: [1, 119, 120, 121], 3: []},
    "a batch, the same samples": {r: [20, 21, 60, 61, 100] for r in range(3)},
}


# eps="auto" with two windows: with one, a window one sample after its restart is so ill-conditioned that
# no path gives its std to better than its size (the oracle 7e-4 m, carried 0, the table with Q 4e3)
@pytest.mark.parametrize(("windows", "auto"), [(1, False), (2, False), (2, True)])
@pytest.mark.parametrize("case", list(BATCH_DROPS))
def test_after_a_drop_the_table_and_a_constant_difference_give_the_carried_std(case, windows, auto):
    """(V11): after a drop a run keeps to the table, its covariance the reference's plus a difference
    Q that is constant between drops and restarts; the runs in a drop carry their own covariance
    until their next read sample. Against the run that carries it all along (_std_tabled False),
    at every sample, for one run and batches (one window: blind spells after each restart)."""
    drops = BATCH_DROPS[case]
    R = max(drops) + 1
    name = "integral-bias" if windows == 1 else "integral"
    extra = dict(eps="auto", max_std=0.05) if auto else dict(eps=0.05)
    cfg = EstimatorConfig(t_max=0.6, windows=windows, equations=EQUATION_SETS[name], **extra)
    y = np.zeros((R, T.size))
    for r, ks in drops.items():
        y[r, ks] = np.nan
    sigma = np.linspace(0.2, 0.6, R)
    lazy = AlgebraicEstimator.normalised(A, B, cfg, n_runs=R, noise_std=sigma)
    carried = AlgebraicEstimator.normalised(A, B, cfg, n_runs=R, noise_std=sigma)
    carried._std_tabled = False
    kept = 0
    for k in range(T.size):
        e, f = lazy.update(T[k], y[:, k], 0.0), carried.update(T[k], y[:, k], 0.0)
        assert (e is None) == (f is None)
        if e is not None:
            np.testing.assert_array_equal(e.x, f.x)  # the estimates themselves do not change
        got, want = stds(lazy), stds(carried)
        np.testing.assert_array_equal(np.isnan(got), np.isnan(want), err_msg=str(k))
        close = np.isclose(got, want, rtol=LAZY_RTOL, atol=0, equal_nan=True)
        close[6] |= np.abs(got[6] - want[6]) <= LAZY_RTOL * got[1] * got[2]  # a covariance crosses zero
        assert close.all(), (k, got[~close], want[~close])
        np.testing.assert_array_equal(np.array([np.atleast_1d(v) for v in lazy.std_values()]), got)
        kept += lazy._home is not None and lazy._n_carried == 0
    assert kept > 0.8 * T.size  # the lazy path, not the carried one, gave most samples
    if all(ks == drops[0] for ks in drops.values()):
        assert lazy._variance.P.shape[0] == 1  # runs that drop the same samples share one Q


@pytest.mark.parametrize(
    ("drop", "irregular"),
    [((20, 40), None), ((50,), None), ((10,), 25)],
    ids=["a drop, then past the kept covariances", "the first drop past them", "a drop, then off the grid"],
)
def test_past_the_tables_covariances_or_off_the_grid_a_run_carries_its_own(monkeypatch, drop, irregular):
    """The table keeps its covariances for cov_max samples (here 32): a run past them, or off the
    grid, carries its own covariance from there on, from the table's plus its Q."""
    monkeypatch.setattr(StdTable, "_shared", {})  # tables of a small BLOCK, for this test alone
    monkeypatch.setattr(StdTable, "BLOCK", 32)
    monkeypatch.setattr(StdTable, "COV_BYTES", 0)
    cfg = EstimatorConfig(eps=0.05, t_max=0.6, windows=2)
    t = T.copy()
    if irregular is not None:
        t[irregular:] += 0.3 * H
    lazy = AlgebraicEstimator.normalised(A, B, cfg, noise_std=0.5)
    carried = AlgebraicEstimator.normalised(A, B, cfg, noise_std=0.5)
    carried._std_tabled = False
    for k in range(t.size):
        y = np.nan if k in drop else 0.0
        lazy.update(t[k], y, 0.0)
        carried.update(t[k], y, 0.0)
        got, want = stds(lazy), stds(carried)
        np.testing.assert_allclose(got[:6], want[:6], rtol=LAZY_RTOL, atol=0, err_msg=str(k))
        np.testing.assert_allclose(got[6], want[6], rtol=0, atol=LAZY_RTOL * got[1, 0] * got[2, 0])
    assert lazy._home is None and lazy._std_table is None  # carried at the end
    assert lazy._left_table.cov_max == 32


def test_the_samples_kept_for_early_drops_are_let_go_at_the_first_estimate():
    for drop in ((), (2,)):
        est = AlgebraicEstimator.normalised(A, B, EstimatorConfig(eps=0.05, t_max=0.6), noise_std=1.0)
        for k in range(T.size):
            est.update(T[k], np.nan if k in drop else 0.0, 0.0)
        assert est._early is None


@pytest.mark.parametrize("n_runs", [1, 2])
@pytest.mark.parametrize("drop", [(), (70,)])
def test_std_values_are_the_numbers_of_std(n_runs, drop):
    """The loop's per-run values (floats for a single run): the same numbers as .std, tabled or carried."""
    for name in ("integral", "integral-bias"):
        cfg = EstimatorConfig(eps=0.05, t_max=0.6, equations=EQUATION_SETS[name])
        est = AlgebraicEstimator.normalised(A, B, cfg, n_runs=n_runs, noise_std=0.4)
        assert AlgebraicEstimator.normalised(A, B, cfg).std_values() is None
        for k in range(T.size):
            est.update(T[k], np.nan if k in drop else 0.0, 0.0)
            got, s = est.std_values(), est.std
            bias = s.bias if s.bias is not None else np.full(n_runs, np.nan)
            for g, want in zip(got, (s.x_int, s.x, s.xdot, s.x0, s.xdot0, bias, s.cov_x_xdot), strict=True):
                if n_runs == 1:
                    assert isinstance(g, float)
                assert np.array_equal(np.atleast_1d(g), want, equal_nan=True), (k, g, want)
