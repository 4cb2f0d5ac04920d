"""The general estimator's exact standard deviations: against the unit-impulse oracle, and calibrated by Monte Carlo.

The estimate is linear in the samples' noise, so the estimate of a run whose samples are all zero
but one unit impulse is that sample's impulse response g_i; the covariance of every estimate under
white noise of std sigma_r on accelerometer r is sum_i sigma_r^2 g_i g_i^T. One batch holds one
impulse per run, every run on the same clock and with the same dropped samples.
"""

import numpy as np
import pytest
from test_estimate_system import zoh_chain

from accfb_mujoco import GeneralEstimatorConfig, from_mechanical
from accfb_mujoco.model_files import model_file
from accfb_mujoco.numerics.general_estimator import GeneralEstimator
from accfb_mujoco.simulation.plant import load_plant

H = 1e-3
# max relative difference from the oracle, every field and every sample with an estimate, in three tiers of the
# conditioning (each bound within about 10x of the worst measured in its tier):
# - a bias state at age 1.5 s (cond P 1e5): measured 4.2e-11 and 5.6e-11 (at age 1 s, cond P 2.5e6, 9e-10: rounding,
#   falling with age)
ORACLE = 1e-10
# - one accelerometer, no bias: 1.9e-12 to 3.2e-12 (two windows, jittered, three windows with drops)
ORACLE_WELL = 2e-11
# - two accelerometers, or drops after the first estimate: 4.3e-15 to 2.5e-14
ORACLE_TIGHT = 1e-13
FIELDS = ("x", "xdot", "x_int", "x0", "xdot0")


def chain2():
    return load_plant(model_file("chain2")).system


def chain2_two_sensors():
    """chain2's plant read by an accelerometer on each cart (p = 2)."""
    return from_mechanical(
        [[1.0, 0.0], [0.0, 0.5]], [[2.3, -0.3], [-0.3, 0.3]], [[6.0, -2.0], [-2.0, 2.0]], [1.0, 0.0], np.eye(2)
    )


def fields_of(e, c):
    """(n_runs, 5 c) of an estimate: x, xdot, x_int, x0, xdot0 per cart, in that order."""
    return np.concatenate([e.x, e.xdot, e.x_int, e.x0, e.xdot0], axis=1)


def oracle(sys, t, cfg, sigma, dropped):
    """Per sample: the covariance (5c + p, 5c + p) of [fields, bias] by the impulse responses, or None."""
    K, p, c = t.size, sys.p, sys.c
    runs = [(i, r) for i in range(K) for r in range(p) if not dropped[i, r]]
    est = GeneralEstimator(sys, H, cfg, n_runs=len(runs))
    rows, cols = np.arange(len(runs)), np.array([r for _, r in runs])
    at = np.array([i for i, _ in runs])  # the sample of each run's impulse
    scale = np.broadcast_to(np.asarray(sigma, dtype=float), (p,))[cols]
    out = []
    for k in range(K):
        y = np.zeros((len(runs), p))
        hit = at == k
        y[rows[hit], cols[hit]] = 1.0
        y[:, dropped[k]] = np.nan
        e = est.update(t[k], y, 0.0)
        if e is None:
            out.append(None)
            continue
        g = fields_of(e, c)
        if e.bias is not None:
            g = np.concatenate([g, e.bias], axis=1)
        g = g * scale[:, None]
        out.append(g.T @ g)
    return out


def engine(sys, t, cfg, sigma, dropped):
    est = GeneralEstimator(sys, H, cfg, n_runs=1, noise_std=sigma)
    out = []
    for k in range(t.size):
        y = np.where(dropped[k], np.nan, 0.0)[None]
        e = est.update(t[k], y, 0.0)
        out.append(None if e is None else est.std)
    return out


def compare(sys, t, cfg, sigma, dropped):
    """max relative difference of every std and of the (x, xdot) covariances from the oracle's."""
    c = sys.c
    worst = 0.0
    seen = 0
    for cov, u in zip(oracle(sys, t, cfg, sigma, dropped), engine(sys, t, cfg, sigma, dropped), strict=True):
        assert (cov is None) == (u is None)
        if cov is None:
            continue
        seen += 1
        std = np.sqrt(np.diag(cov))
        got = np.concatenate([u.x[0], u.xdot[0], u.x_int[0], u.x0[0], u.xdot0[0]])
        if u.bias is not None:
            got = np.concatenate([got, u.bias[0]])
        known = np.isfinite(got)  # x(0) of the run from a younger window is NaN, as the estimate
        assert np.isnan(fields_of_nan(u, c)).sum() == (~known).sum()
        worst = max(worst, np.max(np.abs(got[known] - std[known]) / std[known]))
        xv = cov[np.ix_(np.r_[0:c], np.r_[c : 2 * c])].diagonal()  # Cov(x_j, xdot_j)
        worst = max(worst, np.max(np.abs(u.cov_x_xdot[0] - xv) / (std[:c] * std[c : 2 * c])))
        assert u.exact.all()
    assert seen > 0
    return worst


def fields_of_nan(u, c):
    return np.concatenate([u.x0[0], u.xdot0[0]])


def jittered(n, seed):
    rng = np.random.default_rng(seed)
    return np.concatenate([[0.0], np.cumsum(H * (1 + 0.4 * rng.uniform(-1, 1, n - 1)))])


@pytest.mark.parametrize(
    ("case", "windows", "weights", "bias", "grid"),
    [
        ("two windows", 2, "polynomial", False, "uniform"),
        ("one window, a bias", 1, "gramian", True, "uniform"),
        ("two windows, jittered", 2, "polynomial", False, "jittered"),
        ("one window, jittered, a bias", 1, "polynomial", True, "jittered"),
    ],
)
def test_against_the_impulse_oracle(case, windows, weights, bias, grid):
    """Restarts, the cross-fade, staggered starts, the integral's offsets and x(0)'s freeze, within ORACLE."""
    sys = chain2()
    n = 1300 if not bias else 2000  # a bias is harder to tell from the positions: older windows (cond P 1e5)
    t = np.arange(n) * H if grid == "uniform" else jittered(n, 3)
    cfg = GeneralEstimatorConfig(
        eps=0.3 if not bias else 1.5, t_max=0.8 if not bias else 1.8, windows=windows, weights=weights, bias=bias
    )
    assert compare(sys, t, cfg, 0.05, np.zeros((n, 1), bool)) < (ORACLE if bias else ORACLE_WELL)


def test_two_accelerometers_of_different_noise():
    """p = 2, sigma = (0.05, 0.2) m/s^2: the copies per accelerometer combine as sum sigma_r^2."""
    sys = chain2_two_sensors()
    n = 1000
    t = np.arange(n) * H
    cfg = GeneralEstimatorConfig(eps=0.2, t_max=0.6, windows=2)
    assert compare(sys, t, cfg, [0.05, 0.2], np.zeros((n, 2), bool)) < ORACLE_TIGHT


@pytest.mark.parametrize("windows", [1, 2])
def test_drops_after_the_first_estimate(windows):
    """Dropped samples predicted from the latest estimate (also in a blind spell, from the one before it):
    their weight moves onto the anchor's samples, exactly. One accelerometer of two dropped at times."""
    sys = chain2_two_sensors()
    n = 1300
    t = jittered(n, 5)
    rng = np.random.default_rng(6)
    dropped = (rng.random((n, 2)) < 0.03) & (t[:, None] > 0.32)
    dropped[900:905] = True  # both at once, in one window's blind spell (windows = 1)
    cfg = GeneralEstimatorConfig(eps=0.3, t_max=0.8, windows=windows)
    assert compare(sys, t, cfg, [0.05, 0.1], dropped) < ORACLE_TIGHT


def noisy_batch(sys, t, runs, snr_db, seed, drop_rate=0.0):
    """(acceleration (runs, n, p) at snr_db per accelerometer (RMS of the clean row), force (n,), truth, sigma)."""
    x0 = load_plant(model_file("chain2")).params.initial_state
    u = 0.5 * np.sin(2.1 * t) + 0.3 * (t > 0.7)
    acc, x, q_int = zoh_chain(sys, t, u, x0)
    sigma = np.sqrt(np.mean(acc**2, axis=0)) / 10 ** (snr_db / 20)  # (p,)
    rng = np.random.default_rng(seed)
    noisy = acc[None] + sigma * rng.standard_normal((runs, *acc.shape))
    if drop_rate:
        drop = rng.random(noisy.shape[:2]) < drop_rate
        drop[:, 0] = False
        noisy[drop] = np.nan
    truth = np.concatenate([x, q_int, np.broadcast_to(x[:1], x.shape)], axis=1)  # x, xdot, x_int, x0, xdot0
    return noisy, u, truth, sigma


def monte_carlo(drop_rate, runs, duration, seed):
    """Per sample with an estimate: (errors (runs, 5c), predicted std (runs, 5c)) over a seeded batch at 25 dB."""
    sys = chain2()
    t = np.arange(int(round(duration / H)) + 1) * H
    noisy, u, truth, sigma = noisy_batch(sys, t, runs, 25.0, seed, drop_rate)
    c = sys.c
    cfg = GeneralEstimatorConfig(eps=1.05, t_max=4.2, windows=2)  # recommended_config(chain2, 1 ms)
    est = GeneralEstimator(sys, H, cfg, n_runs=runs, noise_std=sigma)
    out = {}
    for k in range(t.size):
        e = est.update(t[k], noisy[:, k], u[k - 1] if k else 0.0)
        if e is None:
            continue
        s = est.std
        got = fields_of(e, c)
        std = np.concatenate([s.x, s.xdot, s.x_int, s.x0, s.xdot0], axis=1)
        out[k] = (got - truth[k], std)
    return t, out


# Monte Carlo at 25 dB on chain2 (open loop, the recommended eps = 1.05 s, t_max = 4.2 s, two windows), 800 seeded
# runs: measured ratios of the empirical std of each error to the predicted 0.965-1.042 at 1.1, 1.5, 2, 2.5 and 3 s,
# coverage of +-2 sigma 0.93-0.965 per instant, 0.951-0.956 over every instant. With R runs the ratio's own std is
# about 1/sqrt(2R) = 0.025: 1 +- 0.1 is 4 of them; the coverage's binomial std is sqrt(0.95 0.05 / R) = 0.0077.
RUNS = 800
RATIO = 0.1
COVER_EACH = 4 * np.sqrt(0.95 * 0.05 / RUNS)  # at one instant
COVER_ALL = 0.01  # over every (run, instant) pair from eps to 3 s


def test_calibrated_by_monte_carlo():
    t, out = monte_carlo(0.0, RUNS, 3.0, seed=1)
    for tk in (1.1, 1.5, 2.0, 2.5, 3.0):
        err, std = out[int(round(tk / H))]
        assert np.ptp(std, axis=0).max() == 0.0  # one clock, no drops: one covariance for every run
        ratio = err.std(axis=0) / std[0]
        assert np.abs(ratio - 1).max() < RATIO, (tk, ratio)
        cover = (np.abs(err) <= 2 * std).mean(axis=0)
        assert np.abs(cover - 0.95).max() < COVER_EACH, (tk, cover)
    every = np.array([(np.abs(e) <= 2 * s).mean(axis=0) for e, s in out.values()]).mean(axis=0)
    assert np.abs(every - 0.95).max() < COVER_ALL, every


def test_off_by_default_and_the_estimate_unchanged():
    """noise_std=None: no covariance, no std; given: the estimates are bit for bit the same."""
    sys = chain2()
    t = np.arange(1300) * H
    noisy, u, _, sigma = noisy_batch(sys, t, 3, 25.0, seed=4, drop_rate=0.01)
    cfg = GeneralEstimatorConfig(eps=0.3, t_max=0.8, windows=2)
    plain, with_std = GeneralEstimator(sys, H, cfg, 3), GeneralEstimator(sys, H, cfg, 3, noise_std=sigma)
    assert plain.std is None and plain._var is None
    for k in range(t.size):
        a = plain.update(t[k], noisy[:, k], u[k - 1] if k else 0.0)
        b = with_std.update(t[k], noisy[:, k], u[k - 1] if k else 0.0)
        assert (a is None) == (b is None)
        if a is not None:
            assert all(
                np.array_equal(x, y)
                for x, y in zip(a.__dict__.values(), b.__dict__.values(), strict=True)
                if isinstance(x, np.ndarray)
            )
        elif k:
            assert np.isnan(with_std.std.x).all()


def test_noise_std_shapes_are_checked():
    sys = chain2()
    with pytest.raises(ValueError, match="noise_std must be one number"):
        GeneralEstimator(sys, H, GeneralEstimatorConfig(eps=0.3, t_max=0.8), 2, noise_std=[0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match="finite standard deviations"):
        GeneralEstimator(sys, H, GeneralEstimatorConfig(eps=0.3, t_max=0.8), 2, noise_std=-1.0)


# One accelerometer: the repair's fits of the state to a young run's few read samples reach cond 1e12 (its
# COND_MAX), where its values (lstsq) and the weights (pinv) agree to about cond * 1e-16 of the fitted sample's
# share: measured 2.6e-8 relative (the bound 8x that). Two accelerometers fit better conditioned: 4.4e-15.
ORACLE_EARLY = 2e-7


@pytest.mark.parametrize(("sensors", "bound"), [(1, ORACLE_EARLY), (2, ORACLE_TIGHT)])
def test_drops_before_the_first_estimate(sensors, bound):
    """Samples dropped before the first estimate are predicted by a least-squares fit of the read ones, or held
    until the read samples determine the state and then found (:mod:`.dropout`): their weights move onto the
    fit's samples, exactly (no longer counted as noise-free). Samples 1-3 dropped (held), then 3 % of the rest."""
    sys = chain2() if sensors == 1 else chain2_two_sensors()
    n = 320 if sensors == 1 else 260
    t = jittered(n, 8)
    rng = np.random.default_rng(9)
    dropped = rng.random((n, sensors)) < 0.03
    dropped[0], dropped[1:4] = False, True
    cfg = GeneralEstimatorConfig(eps=0.12, t_max=0.3 if sensors == 1 else 0.2, windows=1)
    assert compare(sys, t, cfg, [0.05] * sensors, dropped) < bound


# --- estimate(..., system=..., noise_std=...) --------------------------------------------------------------


def test_estimate_carries_the_std_fields():
    """Given sigma: the std fields are the streaming estimator's, bit for bit, NaN exactly where the estimate is."""
    from accfb_mujoco import estimate

    sys = chain2_two_sensors()
    t = jittered(1500, 9)
    noisy, u, _, _ = noisy_batch(sys, t, 2, 25.0, seed=3)
    cfg = GeneralEstimatorConfig(eps=0.3, t_max=0.8, windows=2)
    result = estimate(t, noisy, u, system=sys, config=cfg, noise_std=[0.05, 0.2])
    assert result.x_std.shape == result.x.shape == (2, t.size, 2) and result.bias_std is None
    assert result.noise_std.shape == (2, 2) and (result.noise_std == [0.05, 0.2]).all() and result.std_exact.all()
    est = GeneralEstimator(sys, float(np.median(np.diff(t))), cfg, n_runs=2, noise_std=[0.05, 0.2])  # estimate()'s h
    for k in range(t.size):
        e = est.update(t[k], noisy[:, k], u[k - 1] if k else 0.0)
        s = est.std
        for name in ("x", "xdot", "x_int", "x0", "xdot0"):
            assert np.array_equal(result[f"{name}_std"][:, k], getattr(s, name), equal_nan=True)
            assert np.array_equal(np.isnan(result[f"{name}_std"][:, k]), np.isnan(result[name][:, k]))
        assert np.array_equal(result.cov_x_xdot[:, k], s.cov_x_xdot, equal_nan=True)
        assert (e is None) == np.isnan(result.x_std[:, k]).all()


def test_sigma_from_the_samples():
    """noise_std=None: sigma per run and accelerometer by the one-cart path's estimator (the identifier's 4th divided
    differences, the force's share regressed out), within 10 % on 1500 samples (its spread is about 3 % at 2501
    samples); here 1.3-6.9 % off, a step in the force included."""
    from accfb_mujoco import estimate

    sys = chain2_two_sensors()
    t = np.arange(1500) * H
    x0 = load_plant(model_file("chain2")).params.initial_state
    u = 0.5 * np.sin(2.1 * t) + 0.3 * (t > 0.7)  # a step: y jumps by D_y 0.3, its direct part, removed
    acc, _, _ = zoh_chain(sys, t, u, x0)
    sigma = np.array([0.05, 0.2])
    rng = np.random.default_rng(12)
    noisy = acc[None] + sigma * rng.standard_normal((3, *acc.shape))
    cfg = GeneralEstimatorConfig(eps=0.3, t_max=0.8, windows=2)
    found = estimate(t, noisy, u, system=sys, config=cfg).noise_std
    assert found.shape == (3, 2)
    assert np.abs(found / sigma - 1).max() < 0.1, found
    clean = estimate(t, acc, u, system=sys, config=cfg)
    assert clean.noise_std.shape == (2,) and clean.noise_std.max() < 1e-5  # the signal's curvature only
    with pytest.raises(ValueError, match="noise_std must be one number"):
        estimate(t, acc, u, system=sys, config=cfg, noise_std=[0.1, 0.2, 0.3])


def test_calibrated_with_sigma_estimated():
    """300 seeded runs at 25 dB, sigma estimated per run: the error within +-2 predicted std in 95 +- 2 % of the
    (run, instant) pairs from eps to 2.5 s (measured 94.4-95.3 % per field), and at each of 1.1, 1.5, 2, 2.5 s within
    4 binomial std (measured 93.3-97.7 %; the bound is +-5.0 %); sigma itself (the identifier's estimator, per
    accelerometer: 3.0 % spread over 2501 samples) within 9.5 % in every run."""
    from accfb_mujoco import estimate

    sys = chain2()
    runs = 300
    t = np.arange(2501) * H
    noisy, u, truth, sigma = noisy_batch(sys, t, runs, 25.0, seed=21)
    result = estimate(t, noisy, u, system=sys, config=GeneralEstimatorConfig(eps=1.05, t_max=4.2, windows=2))
    assert np.abs(result.noise_std[:, 0] / sigma[0] - 1).max() < 0.1
    c = sys.c
    got = np.concatenate([result.x, result.xdot, result.x_int, result.x0, result.xdot0], axis=-1)
    std = np.concatenate([result.x_std, result.xdot_std, result.x_int_std, result.x0_std, result.xdot0_std], axis=-1)
    live = result.valid.all(axis=0)
    inside = np.abs(got - truth[None, :, : 5 * c]) <= 2 * std
    every = inside[:, live].mean(axis=(0, 1))
    assert np.abs(every - 0.95).max() < 0.02, every
    bound = 4 * np.sqrt(0.95 * 0.05 / runs)
    for tk in (1.1, 1.5, 2.0, 2.5):
        each = inside[:, int(round(tk / H))].mean(axis=0)
        assert np.abs(each - 0.95).max() < bound, (tk, each)


# chain3 is far less well conditioned (cond P 5e8 at 1.5 s, 1.8e11 with a bias): both the oracle and the
# recursion round like cond P; at its recommended eps = 2.7 s measured 7.8e-10 (at 1.5 s 1.1e-9, with a bias 4.2e-8)
ORACLE_CHAIN3 = 1e-8


def test_chain3_and_drops():
    """chain3 at its recommended eps, samples dropped after the first estimate."""
    sys = load_plant(model_file("chain3")).system
    n = 3100  # 0.4 s of estimates: measured 8.1e-10 here as over 3600 samples, 7 drops after 2.72 s (16 then)
    t = np.arange(n) * H
    rng = np.random.default_rng(14)
    dropped = (rng.random((n, 1)) < 0.02) & (t[:, None] > 2.72)
    cfg = GeneralEstimatorConfig(eps=2.7, t_max=10.8, windows=1)
    assert compare(sys, t, cfg, 0.05, dropped) < ORACLE_CHAIN3


def test_three_windows_and_drops():
    """chain2 with three staggered windows (starts at 0.4 and 0.8 s, restarts from 1.2 s, hand-overs between
    each pair) and drops after the first estimate."""
    sys = chain2()
    n = 2100
    t = np.arange(n) * H
    rng = np.random.default_rng(15)
    dropped = (rng.random((n, 1)) < 0.02) & (t[:, None] > 0.32)
    cfg = GeneralEstimatorConfig(eps=0.3, t_max=1.2, windows=3)
    assert compare(sys, t, cfg, 0.05, dropped) < ORACLE_WELL
