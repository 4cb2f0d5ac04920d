"""The estimator's paths agree: tabled and direct, stream and series, one run and a batch (bit for bit).

Plant and rate come from the shipped model, settings from the presets; truth is exact ZOH samples.
"""

import numpy as np
import pytest
from analytic import jittered_times, zoh_samples_at

from accfb_mujoco.numerics.equations import EQUATION_SETS
from accfb_mujoco.numerics.estimator import AlgebraicEstimator, EstimatorConfig
from accfb_mujoco.numerics.quadrature import QUADRATURES
from accfb_mujoco.numerics.series import estimate_series
from accfb_mujoco.simulation.plant import load_plant
from accfb_mujoco.simulation.scenario import Scenario, control_steps

PLANT = load_plant().params
# s: five shipped control periods, so that every path runs past a restart in a few hundred samples
H = 5 * control_steps(Scenario(), PLANT.timestep)[2]
X0, V0 = 0.1, -0.4
JITTER = 0.2  # +-20 % around the mean interval
CASES = [(name, quad) for name in EQUATION_SETS for quad in QUADRATURES]
# worst error of [int x, x, xdot] on jittered exact samples, exact-zoh: measured 7e-15, 2.4e-13, 4.7e-11
IRREGULAR_BOUNDS = {"paper": 1e-12, "integral": 1e-11, "integral-bias": 1e-9}


def samples(t, a=PLANT.a, b=PLANT.b, seed=0):
    """(y, v, truth) at times t: y read at t_k under v_k, the force held over [t_(k-1), t_k]."""
    rng = np.random.default_rng(seed)
    held = rng.uniform(-3.0, 3.0, t.size - 1) * (rng.random(t.size - 1) < 0.02).cumsum() % 4  # steps
    v = np.concatenate([[0.0], held])
    truth = zoh_samples_at(a, b, t, held, X0, V0)
    return b * truth[:, 1] + a * truth[:, 2] + v, v, truth


def stream(est, t, y, v):
    """[int x, x, xdot] per sample from update(), NaN where None."""
    out = np.full((t.size, 3), np.nan)
    for k in range(t.size):
        e = est.update(t[k], y[..., k], v[..., k])
        if e is not None:
            out[k] = e.x_int[0], e.x[0], e.xdot[0]
    return out


def config(name, quad):
    return EstimatorConfig.recommended(equations=EQUATION_SETS[name], quadrature=quad)


@pytest.mark.parametrize("name, quad", CASES)
def test_tabled_fast_path_equals_the_direct_path(name, quad):
    cfg = config(name, quad)
    t = np.arange(round(1.5 * cfg.t_max / H) + 1) * H  # past a restart and a hand-over
    y, v, _ = samples(t)
    tabled = stream(AlgebraicEstimator.normalised(PLANT.a, PLANT.b, cfg), t, y, v)
    direct = stream(AlgebraicEstimator.normalised(PLANT.a, PLANT.b, cfg, tabled=False), t, y, v)
    np.testing.assert_array_equal(np.isnan(tabled), np.isnan(direct))
    ok = ~np.isnan(tabled[:, 0])
    assert np.abs(tabled[ok] - direct[ok]).max() <= 2e-11  # measured at most 3.6e-12


@pytest.mark.parametrize("name, quad", CASES)
def test_series_on_an_irregular_grid_equals_the_stream(name, quad):
    cfg = config(name, quad)
    t = jittered_times(round(1.5 * cfg.t_max / H) + 1, H, JITTER, seed=2)
    y, v, truth = samples(t, seed=2)
    streamed = stream(AlgebraicEstimator.normalised(PLANT.a, PLANT.b, cfg), t, y, v)
    series = estimate_series(AlgebraicEstimator.normalised(PLANT.a, PLANT.b, cfg), t, y, v)
    ok = series["valid"]
    np.testing.assert_array_equal(ok, ~np.isnan(streamed[:, 0]))
    got = np.stack([series["x_int"][0], series["x"][0], series["xdot"][0]], axis=1)
    assert np.abs(got[ok] - streamed[ok]).max() <= 2e-11  # as the tabled and direct paths
    if quad == "exact-zoh":  # exact on an irregular grid
        assert np.abs(got[ok] - truth[ok]).max() <= IRREGULAR_BOUNDS[name]


def test_irregular_grid_with_drops_and_the_paper_preset():
    cfg = EstimatorConfig.paper()
    t = jittered_times(round(1.5 * cfg.t_max / H) + 1, H, JITTER, seed=4)
    y, v, truth = samples(t, seed=4)
    n = t.size
    y[[1, 7, n // 10, n // 10 + 1, 2 * n // 5]] = np.nan  # the second sample, before eps, after
    out = estimate_series(AlgebraicEstimator.normalised(PLANT.a, PLANT.b, cfg), t, y, v)
    ok = out["valid"]
    # blind before eps and for eps after the restart, at the first sample at least t_max old
    tol = 1e-9
    t_restart = t[np.argmax(t >= cfg.t_max - tol)]
    assert not ok[t < cfg.eps - tol].any() and ok[(t >= cfg.eps - tol) & (t <= t_restart)].all()
    after = t - t_restart
    assert not ok[(after > 0) & (after < cfg.eps - tol)].any() and ok[after >= cfg.eps - tol].all()
    assert np.abs(out["x"][0, ok] - truth[ok, 1]).max() <= 5e-14


def test_a_run_alone_is_the_batch_of_one_bit_for_bit():
    """Four runs at once (different data, drops) against each run alone: ==, not a tolerance."""
    cfg = EstimatorConfig.recommended()
    t = np.arange(round(1.2 * cfg.t_max / H) + 1) * H
    data = [samples(t, seed=s)[:2] for s in range(4)]
    y = np.stack([d[0] for d in data])
    v = np.stack([d[1] for d in data])
    y[1, [1, 40, 41]] = np.nan
    y[3, 3 * t.size // 4] = np.nan
    batch = AlgebraicEstimator.normalised(PLANT.a, PLANT.b, cfg, n_runs=4)
    alone = [AlgebraicEstimator.normalised(PLANT.a, PLANT.b, cfg) for _ in range(4)]
    for k in range(t.size):
        e = batch.update(t[k], y[:, k], v[:, k])
        singles = [est.update(t[k], y[j, k], v[j, k]) for j, est in enumerate(alone)]
        if e is None:
            assert all(s is None for s in singles)
            continue
        for name in ("x_int", "x", "xdot", "x0", "xdot0", "window_x0", "window_xdot0"):
            assert np.array_equal(getattr(e, name), np.concatenate([getattr(s, name) for s in singles]), equal_nan=True)
    assert np.array_equal(batch.dropped, [0, 3, 0, 1])


def test_one_step_of_the_windows_sums_in_order_for_one_run_and_a_batch():
    """The bank's product, for a run alone (matmul off BLAS) and a batch (einsum, in parts): the sum written out."""
    from accfb_mujoco.numerics.tables import StepMatrices
    from accfb_mujoco.numerics.windows import COLUMNS, WindowBank, stored

    rng = np.random.default_rng(3)
    mats = StepMatrices(EQUATION_SETS["integral"], PLANT.a, PLANT.b)
    W, n, u = 2, mats.n, mats.n_unknowns
    scale = 10.0 ** rng.integers(-6, 6, (W, 3, 2 * n))
    S = mats.fused(rng.standard_normal((W, 3, 2 * n)) * scale, rng.standard_normal((W, u, 2 * n + 1)))
    for R in (1, 3):
        bank = WindowBank(W, R, n, u)
        m = rng.standard_normal((W, 2 * n, R)) * 10.0 ** rng.integers(-6, 6, (W, 2 * n, R))
        bank._bufs[bank._cur][:, 3 : 3 + 2 * n] = m
        z0, z1, v = (rng.standard_normal(R) for _ in range(3))
        if R == 1:
            z0, z1, v = float(z0[0]), float(z1[0]), float(v[0])
        inputs = np.concatenate([np.broadcast_to(np.array([z0, z1, v]).reshape(1, 3, R), (W, 3, R)), m], axis=1)
        expected = np.zeros((W, 2 * n + u, R))
        for k in range(3 + 2 * n):  # in order, multiplying then adding, from zero
            expected = expected + S[:, :, k, None] * inputs[:, None, k, :]
        bank.step(z0, z1, v, stored(S, R == 1)[..., COLUMNS[R == 1]])
        got = np.concatenate([bank.moments(j)[None] for j in range(W)])
        assert np.array_equal(got, expected[:, : 2 * n])
        for j in range(W):
            assert np.array_equal(np.asarray(bank.gamma(j)).reshape(u, R), expected[j, 2 * n :])
