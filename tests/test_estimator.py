"""The estimator alone, on signals with a known closed form."""

import numpy as np
import pytest
from analytic import free_response, zoh_samples

from accfb_mujoco.equations import EQUATION_SETS, PAPER
from accfb_mujoco.estimator import AlgebraicEstimator, EstimatorConfig

A, B = -2.0, -4.0
X0, V0 = 0.1, -0.4


def _input(h, duration=2.0):
    """A piecewise-constant normalised force, v[k] held on [t_k, t_{k+1})."""
    t = np.arange(round(duration / h)) * h
    return 3.0 * np.sin(4.0 * t) + 2.0 * (t > 0.7)


def _run(h, v, equations=PAPER, eps=0.05, t_max=2.0, pairing_lag=1):
    """Feed exact samples of the forced plant; return (t, truth [int x, x, xdot], estimates)."""
    truth = zoh_samples(A, B, h, v, X0, V0)
    est = AlgebraicEstimator(A, B, EstimatorConfig(eps=eps, t_max=t_max, equations=equations))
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


@pytest.mark.parametrize("name", sorted(EQUATION_SETS))
def test_free_response_is_reconstructed(name):
    h = 1e-3
    t = np.arange(2001) * h
    x, xdot = free_response(A, B, X0, V0, t)
    y = A * xdot + B * x
    est = AlgebraicEstimator(A, B, EstimatorConfig(equations=EQUATION_SETS[name]))
    out = [est.update(tk, np.array([yk]), np.zeros(1)) for tk, yk in zip(t, y, strict=True)]
    assert all(e is None for e in out[:50]) and all(e is not None for e in out[50:])
    err_x = max(abs(e.x[0] - xk) for e, xk in zip(out[50:], x[50:], strict=True))
    err_v = max(abs(e.xdot[0] - vk) for e, vk in zip(out[50:], xdot[50:], strict=True))
    err_ic = max(max(abs(e.x0[0] - X0), abs(e.xdot0[0] - V0)) for e in out[50:])
    bound = 5e-6 if name == "paper" else 1e-4
    assert max(err_x, err_v, err_ic) < bound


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
    """SPEC.md section 6: the sample at t_k was taken with the old command."""
    _, truth, good = _run(1e-3, _input(1e-3))
    _, _, bad = _run(1e-3, _input(1e-3), pairing_lag=0)
    assert _max_errors(truth, bad)[1] > 100 * _max_errors(truth, good)[1]


def test_window_restart_follows_the_paper():
    h, eps, t_max = 1e-3, 0.05, 0.8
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
    np.testing.assert_allclose(first, est[np.argmin(np.abs(t - t_max)), 3])


def test_state_does_not_grow_with_the_history():
    est = AlgebraicEstimator(A, B)
    for k in range(200):
        est.update(k * 1e-3, np.ones(1), np.zeros(1))
    assert est._window.Y.shape == (1, PAPER.n_y_moments)


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="unobservable"):
        AlgebraicEstimator(A, 0.0)
    with pytest.raises(ValueError, match="eps"):
        EstimatorConfig(eps=0.0)
    with pytest.raises(ValueError, match="t_max"):
        EstimatorConfig(eps=0.1, t_max=0.1)
    est = AlgebraicEstimator(A, B)
    est.update(0.0, np.zeros(1), np.zeros(1))
    with pytest.raises(ValueError, match="increasing"):
        est.update(0.0, np.zeros(1), np.zeros(1))
