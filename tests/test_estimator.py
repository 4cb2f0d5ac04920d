"""The estimator alone, on signals with a known closed form."""

import numpy as np
import pytest
from analytic import free_response, zoh_samples

from accfb_mujoco.numerics.equations import EQUATION_SETS, PAPER
from accfb_mujoco.numerics.estimator import AlgebraicEstimator, EstimatorConfig
from accfb_mujoco.simulation.plant import load_plant

_PLANT = load_plant().params
A, B = _PLANT.a, _PLANT.b  # the shipped plant; tests/test_estimator_plants.py covers others
X0, V0 = 0.1, -0.4


def _input(h, duration=2.0):
    """A piecewise-constant normalised force, v[k] held on [t_k, t_{k+1})."""
    t = np.arange(round(duration / h)) * h
    return 3.0 * np.sin(4.0 * t) + 2.0 * (t > 0.7)


def _run(h, v, equations=PAPER, pairing_lag=1, **changes):
    """Feed exact samples of the forced plant; return (t, truth [int x, x, xdot], estimates)."""
    truth = zoh_samples(A, B, h, v, X0, V0)
    cfg = EstimatorConfig.paper(equations=equations, quadrature="trapezoid", **changes)
    est = AlgebraicEstimator.normalised(A, B, cfg)
    rows = []
    for k in range(len(truth)):
        held = v[k - 1] if k >= 1 else 0.0  # the force acting when sample k was read
        y = B * truth[k, 1] + A * truth[k, 2] + held
        paired = held if pairing_lag == 1 else (v[k] if k < len(v) else held)
        e = est.update(k * h, np.array([y]), np.array([paired]))
        rows.append([np.nan] * 5 if e is None else [e.x_int[0], e.x[0], e.xdot[0], e.x0[0], e.xdot0[0]])
    return np.arange(len(truth)) * h, truth, np.array(rows)


def _max_errors(truth, est):
    ok = ~np.isnan(est[:, 0])
    err = np.abs(est[ok, :3] - truth[ok])
    return np.array([*err.max(axis=0), np.abs(est[ok, 3] - X0).max(), np.abs(est[ok, 4] - V0).max()])


# worst error over t >= eps of [x, xdot, x(0), xdot(0)] on a free response at 1 kHz
FREE_BOUNDS = {
    ("paper", "trapezoid"): 5e-6,
    ("integral", "trapezoid"): 1e-4,
    ("integral-bias", "trapezoid"): 0.3,  # P(t) is ill-conditioned early: see the settled bound below
    ("paper", "exact-zoh"): 1e-13,  # measured 1.7e-15
    ("integral", "exact-zoh"): 1e-11,  # measured 3.1e-13
    ("integral-bias", "exact-zoh"): 1e-9,  # measured 9.0e-11
}


@pytest.mark.parametrize("name, quadrature", sorted(FREE_BOUNDS))
def test_free_response_is_reconstructed(name, quadrature):
    h = 1e-3
    cfg = EstimatorConfig.recommended(equations=EQUATION_SETS[name], quadrature=quadrature)
    t = np.arange(round(cfg.t_max / h) + 1) * h
    x, xdot = free_response(A, B, X0, V0, t)
    y = A * xdot + B * x
    est = AlgebraicEstimator.normalised(A, B, cfg)
    out = [est.update(tk, np.array([yk]), np.zeros(1)) for tk, yk in zip(t, y, strict=True)]
    first = round(cfg.eps / h)
    assert all(e is None for e in out[:first]) and all(e is not None for e in out[first:])
    errors = np.array(
        [
            [abs(e.x[0] - x[k]), abs(e.xdot[0] - xdot[k]), abs(e.x0[0] - X0), abs(e.xdot0[0] - V0)]
            for k, e in enumerate(out)
            if e is not None
        ]
    )
    assert errors.max() < FREE_BOUNDS[name, quadrature]
    if name == "integral-bias" and quadrature == "trapezoid":
        assert errors[round(0.5 / h) - first :].max() < 2e-4  # t >= 0.5 s


def test_forced_response_state_integral_and_initial_conditions():
    _, truth, est = _run(1e-3, _input(1e-3))
    errors = _max_errors(truth, est)
    # [int x, x, xdot, x(0), xdot(0)]
    assert np.all(errors < [1e-5, 1e-5, 2e-5, 1e-5, 2e-5]), errors


def test_error_falls_as_h_squared():
    hs = [2e-3, 1e-3, 5e-4, 2.5e-4]
    errs = np.array([_max_errors(*_run(h, _input(h))[1:]) for h in hs])
    orders = np.log2(errs[:-1] / errs[1:])
    assert np.all((orders > 1.8) & (orders < 2.2)), orders


def test_pairing_the_sample_with_the_wrong_command_costs_accuracy():
    """docs/equations.md, section 6: the sample at t_k was taken with the old command."""
    _, truth, good = _run(1e-3, _input(1e-3))
    _, _, bad = _run(1e-3, _input(1e-3), pairing_lag=0)
    assert _max_errors(truth, bad)[1] > 100 * _max_errors(truth, good)[1]


def test_window_restart_follows_the_paper():
    h, eps, t_max = 1e-3, EstimatorConfig.paper().eps, 0.8
    t, truth, est = _run(h, _input(h), eps=eps, t_max=t_max)
    blind = np.isnan(est[:, 0])
    # blind before eps, and again for eps after each restart at t_max, 2 t_max
    expected = (t < eps - 1e-12) | ((t > t_max + 1e-12) & (t < t_max + eps - 1e-12))
    expected |= (t > 2 * t_max + 1e-12) & (t < 2 * t_max + eps - 1e-12)
    np.testing.assert_array_equal(blind, expected)
    ok = ~blind
    # int x stays the integral since t = 0 across restarts; x, xdot stay exact
    np.testing.assert_allclose(est[ok, :3], truth[ok], atol=2e-5)
    # x_hat(0) keeps the first window's value once it has ended
    first = est[ok & (t > t_max)][:, 3]
    np.testing.assert_array_equal(first, est[np.argmin(np.abs(t - t_max)), 3])  # kept: the same bits


def test_state_does_not_grow_with_the_history():
    est = AlgebraicEstimator.normalised(A, B)
    for k in range(200):
        est.update(k * 1e-3, np.ones(1), np.zeros(1))
    eq = est.config.equations
    n = max(eq.n_y_moments, eq.n_v_moments)
    # two buffers that take turns, each [z0, z1, v | moments | gamma] per window and run
    assert [b.shape for b in est._bank._bufs] == [(est.config.windows, 3 + 2 * n + len(eq.unknowns), 1)] * 2


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="unobservable"):
        AlgebraicEstimator.normalised(A, 0.0)
    with pytest.raises(ValueError, match="eps"):
        EstimatorConfig(eps=0.0)
    with pytest.raises(ValueError, match="t_max"):
        EstimatorConfig(eps=0.1, t_max=0.1)
    est = AlgebraicEstimator.normalised(A, B)
    est.update(0.0, np.zeros(1), np.zeros(1))
    with pytest.raises(ValueError, match="increasing"):
        est.update(0.0, np.zeros(1), np.zeros(1))


@pytest.mark.parametrize("quadrature", ["trapezoid", "exact-zoh"])
def test_staggered_windows_have_no_gap_and_carry_the_integral(quadrature):
    h = 1e-3
    v = _input(h, duration=5.0)
    truth = zoh_samples(A, B, h, v, X0, V0)
    cfg = EstimatorConfig.paper(t_max=1.0, windows=2, quadrature=quadrature)
    est = AlgebraicEstimator.normalised(A, B, cfg)
    rows = []
    for k in range(len(truth)):
        held = v[k - 1] if k else 0.0
        e = est.update(k * h, np.array([B * truth[k, 1] + A * truth[k, 2] + held]), np.array([held]))
        rows.append(None if e is None else [e.x_int[0], e.x[0], e.xdot[0], e.x0[0], e.window_start])
    first = round(cfg.eps / h)
    assert all(r is None for r in rows[:first]) and all(r is not None for r in rows[first:])
    out = np.array(rows[first:])
    bound = 5e-13 if quadrature == "exact-zoh" else 2e-5
    np.testing.assert_allclose(out[:, :3], truth[first:], atol=bound)
    np.testing.assert_allclose(out[:, 3], X0, atol=bound)
    assert sorted(set(out[:, 4])) == pytest.approx(np.arange(0.0, 4.51, 0.5))  # starts every t_max / 2


def test_dropped_samples_are_predicted_and_counted():
    h = 1e-3
    v = _input(h)
    truth = zoh_samples(A, B, h, v, X0, V0)
    drop = np.zeros(len(truth), dtype=bool)
    drop[[1, 3, 4, 30, 400, 401, 1500]] = True  # the second sample, before the first estimate, after
    est = AlgebraicEstimator.normalised(A, B, EstimatorConfig.paper(quadrature="exact-zoh", windows=2))
    worst = 0.0
    for k in range(len(truth)):
        held = v[k - 1] if k else 0.0
        y = np.nan if drop[k] else B * truth[k, 1] + A * truth[k, 2] + held
        e = est.update(k * h, np.array([y]), np.array([held]))
        if e is not None:
            assert np.isfinite(e.x[0]) and np.isfinite(e.xdot[0])
            worst = max(worst, abs(e.x[0] - truth[k, 1]))
    assert est.dropped[0] == drop.sum()
    assert worst < 5e-14
    with pytest.raises(ValueError, match="first sample"):
        AlgebraicEstimator.normalised(A, B).update(0.0, np.array([np.nan]), np.zeros(1))
    with pytest.raises(ValueError, match="force"):
        AlgebraicEstimator.normalised(A, B).update(0.0, np.zeros(1), np.array([np.inf]))


def test_a_held_second_sample_is_mended_in_every_window_that_saw_it():
    """Windows a few samples long (t_max/N <= h): windows that start at the held sample too."""
    h = 1e-3
    v = _input(h, duration=0.05)
    truth = zoh_samples(A, B, h, v, X0, V0)
    cfg = EstimatorConfig.paper(eps=0.0005, t_max=0.002, windows=2, quadrature="exact-zoh")
    clean, held = AlgebraicEstimator.normalised(A, B, cfg), AlgebraicEstimator.normalised(A, B, cfg)
    for k in range(len(truth)):
        u = v[k - 1] if k else 0.0
        y = B * truth[k, 1] + A * truth[k, 2] + u
        a = clean.update(k * h, np.array([y]), np.array([u]))
        b = held.update(k * h, np.array([np.nan if k == 1 else y]), np.array([u]))
        if k >= 2 and a is not None:
            np.testing.assert_allclose(b.x, a.x, atol=1e-11)
