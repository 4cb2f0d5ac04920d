"""Issue 18: the estimators that carried no standard deviation now do.

* the self-tuning estimator (``--identify``): exact, conditional on the model in use, against the
  impulse oracle (a fixed model, and a model switched mid-run for every run alike); with the
  identified model's covariance propagated (V10), calibrated by a seeded Monte Carlo;
* the general estimator on the slider (``equations="general"``): against the impulse oracle, and
  through the closed loop into the trace.
"""

from __future__ import annotations

import numpy as np
import pytest

import accfb_mujoco.simulation.estimators as estimators_module
from accfb_mujoco import EstimatorConfig, SelfTuningConfig, SelfTuningEstimator, from_mechanical
from accfb_mujoco.numerics.equations import EQUATION_SETS
from accfb_mujoco.numerics.general_estimator import GeneralEstimatorConfig
from accfb_mujoco.numerics.general_slider import GeneralSliderEstimator
from accfb_mujoco.numerics.uncertainty import EstimateStd
from accfb_mujoco.simulation.loop import simulate_trace
from accfb_mujoco.simulation.plant import load_plant
from accfb_mujoco.simulation.scenario import Scenario
from accfb_mujoco.simulation.trace import ERROR_BARS

H = 1e-3
FIELDS = ("x_int", "x", "xdot", "x0", "xdot0")


def _direct_std(var, supplied, G_of, sigma, has_bias: bool, model=None):
    """The comparator of the recorded std: the std (V9) made from the covariance itself (P read in full)
    and the estimate's rows (SelfTuningCovariance._rows), with the model's share J Sigma J^T (V10)
    from ``model`` = (J_of, Sigma), ``J_of(j)`` window j's d gamma / d(m, c, k) of the fields."""
    R = var.n_runs
    known = var._rows(supplied, var._fields_of(G_of))
    Z, P = var._Z, var.cov.P
    ZP = (Z.reshape(-1, P.shape[1]) @ P[0]).reshape(Z.shape) if P.shape[0] == 1 else Z @ P
    ZP *= (sigma * sigma)[:, None, None]
    C = ZP @ np.swapaxes(Z, 1, 2)
    if model is not None:
        J = var.model_rows(supplied, model[0])  # (R, 6, 3)
        C += J @ model[1] @ np.swapaxes(J, 1, 2)
    var_ = C.reshape(R, 36)[:, ::7]
    cov_x_xdot = C[:, 1, 2]
    if not known:  # x(0) from a window that does not know it
        var_[:, 3:5] = np.nan
    s = np.sqrt(np.maximum(var_, 0.0))
    if var.any_lost:
        s[var.lost] = np.nan
        cov_x_xdot = np.where(var.lost, np.nan, cov_x_xdot)
    return EstimateStd(*s.T[:5], bias=s[:, 5] if has_bias else None, cov_x_xdot=cov_x_xdot)


def _impulses(K: int) -> np.ndarray:
    """K + 1 runs of K samples: run i has a unit sample at i, the last run none (the oracle's base)."""
    y = np.zeros((K + 1, K))
    y[np.arange(K), np.arange(K)] = 1.0
    return y


def _oracle(update, std, K: int, force, fields=FIELDS):
    """The impulse oracle of a linear estimator: sqrt(sum_i (response to sample i)^2) per instant and
    field, and the estimator's own std (unit sigma) of the base run, each (K, n_fields)."""
    y = _impulses(K)
    est = np.full((K + 1, K, len(fields)), np.nan)
    own = np.full((K, len(fields)), np.nan)
    for k in range(K):
        e = update(k * H, y[:, k], force[k - 1] if k else 0.0, k)
        if e is not None:
            est[:, k] = np.stack([getattr(e, f) for f in fields], axis=1)
            s = std()
            own[k] = [getattr(s, f)[K] for f in fields]
    response = est[:K] - est[K]
    return np.sqrt(np.sum(response**2, axis=0)), own


def _force(K: int) -> np.ndarray:
    t = np.arange(K) * H
    return np.sin(3.0 * t) + 0.5 * np.sin(7.0 * t)


def _impulse_runs(equations: str, windows: int, K: int):
    """A self-tuning estimator of K + 1 runs for the oracle (short windows, the prior kept unless a test
    changes it) at unit sigma, and the fields of its set."""
    eq = EQUATION_SETS[equations]
    config = SelfTuningConfig(
        estimator=EstimatorConfig(eps=0.03, t_max=0.12, windows=windows, equations=eq), adopt=False
    )
    fields = FIELDS + (("bias",) if equations == "integral-bias" else ())
    return SelfTuningEstimator(1.0, 2.0, 4.0, config, n_runs=K + 1, noise_std=1.0), fields


@pytest.mark.parametrize(
    ("equations", "windows", "switch", "drops"),
    [
        ("integral", 2, False, ()),
        ("integral-bias", 1, True, ()),
        ("integral", 2, True, (80, 81, 150, 201)),
        ("paper", 2, True, ()),  # the latest sample's rows (z) through the cross-fade and the restarts
    ],
)
def test_selftuning_std_is_the_impulse_oracle_given_the_model(equations, windows, switch, drops):
    """Conditional on the model in use the self-tuning estimate is linear in the samples: its std is
    the oracle's, through restarts, the cross-fade (two windows) and a blind spell (one), the x(0)
    freeze, a model changed mid-run (the same change for every run: the model path does not
    depend on the data), and samples dropped in every run (predicted from the previous estimate)."""
    K = 330
    st, fields = _impulse_runs(equations, windows, K)

    def update(t, y, u, k):
        if switch and k == 170:  # every run to another model, between refreshes
            st.mass, st.damping, st.stiffness = (np.full(K + 1, v) for v in (1.3, 1.0, 6.0))
            st._set_model()
        return st.update(t, np.full_like(y, np.nan) if k in drops else y, u)

    oracle, own = _oracle(update, lambda: st.std, K, _force(K), fields)
    np.testing.assert_array_equal(np.isfinite(oracle), np.isfinite(own))  # NaN where no estimate exists
    ok = np.isfinite(oracle)
    assert ok[:, 1].sum() > 200 and ok[:, 3].sum() > 100
    np.testing.assert_allclose(own[ok], oracle[ok], rtol=1e-9)


@pytest.mark.parametrize(
    ("equations", "windows", "drops"),
    [
        ("integral", 2, (100, 101, 150, 169, 175, 200, 230, 290)),  # a cross-fade, the latest at a switch, 175 leaves
        ("integral-bias", 1, (50, 51, 90, 169, 280, 290)),
        ("paper", 1, (45, 80, 81, 160, 169, 280, 281, 299)),  # the set whose solution reads the latest sample
    ],
)
def test_selftuning_std_after_samples_remade_with_the_new_model_is_the_impulse_oracle(equations, windows, drops):
    """(V12): the samples a run dropped while it used one model and predicted from an estimate are
    predicted anew when it changes model (every run alike, at k = 170 and again at k = 300): the std is
    the oracle's at every sample, the remade samples' noise included (every run remade some at both
    switches)."""
    K = 330
    st, fields = _impulse_runs(equations, windows, K)
    remade = []
    repredict = st._repredict

    def counting(r, a, b, m):
        remade.append(len(st._held[r]))
        repredict(r, a, b, m)

    st._repredict = counting
    models = {170: (1.3, 1.0, 6.0), 300: (0.9, 3.0, 5.0)}

    def update(t, y, u, k):
        if k in models:  # every run to another model, between refreshes
            st.mass, st.damping, st.stiffness = (np.full(K + 1, v) for v in models[k])
            st._set_model()
        return st.update(t, np.full_like(y, np.nan) if k in drops else y, u)

    oracle, own = _oracle(update, lambda: st.std, K, _force(K), fields)
    assert len(remade) == 2 * (K + 1) and min(remade) >= 1  # every run remade held samples at both switches
    np.testing.assert_array_equal(np.isfinite(oracle), np.isfinite(own))
    ok = np.isfinite(oracle)
    assert ok[:, 1].sum() > 200
    np.testing.assert_allclose(own[ok], oracle[ok], rtol=1e-9)


@pytest.mark.parametrize(
    ("equations", "windows", "drops"),
    [
        ("integral", 1, (1, 10, 121, 135, 200, 241)),
        ("integral-bias", 1, (1, 2, 10, 121, 135, 200, 241)),
        ("integral", 2, (2, 10, 61, 121, 200, 241)),
        ("paper", 1, (1, 5, 121, 122, 200, 300)),
    ],
)
def test_selftuning_std_after_every_kind_of_drop_is_the_impulse_oracle(equations, windows, drops):
    """Drops before the first estimate (held at the second sample and found later, or fitted to the
    read samples), at the sample after a restart or a staggered start, in a single window's blind
    spell, and at the refresh that changes the model (every run alike, at k = 200): the std is the
    oracle's at every sample, and finite wherever an estimate exists."""
    K = 330
    st, fields = _impulse_runs(equations, windows, K)
    adopt, refreshes = st._adopt, []

    def switching(ident):  # the model changed at the refresh of k = 200 (the fifth)
        adopt(ident)
        refreshes.append(st._t_prev)
        if len(refreshes) == 5:
            st.mass, st.damping, st.stiffness = (np.full(K + 1, v) for v in (1.3, 1.0, 6.0))
            st._set_model()

    st._adopt = switching

    def update(t, y, u, k):
        return st.update(t, np.full_like(y, np.nan) if k in drops else y, u)

    oracle, own = _oracle(update, lambda: st.std, K, _force(K), fields)
    assert round(refreshes[4] / H) == 199  # the switch came at k = 200, with a drop
    np.testing.assert_array_equal(np.isfinite(oracle), np.isfinite(own))
    ok = np.isfinite(oracle)
    assert ok[:, 1].sum() > 240 and ok[:, 3].sum() > 200
    np.testing.assert_allclose(own[ok], oracle[ok], rtol=1e-9)


@pytest.mark.parametrize(
    ("equations", "drops", "pending"),
    [("integral", range(1, 32), (30, 31)), ("integral-bias", [*range(1, 33), 40], (30, 31, 32, 33))],
)
def test_selftuning_std_while_a_held_sample_is_pending_past_the_first_estimate(equations, drops, pending):
    """Every sample dropped after the first until past eps (30 samples): the held ones are found only
    after the first estimate, and samples dropped then are predicted from an estimate. The std is NaN
    at those samples alone (the covariance is not known until the held ones are found), then the
    oracle's again (rtol 1e-8), those predictions included."""
    K = 200
    config = SelfTuningConfig(
        estimator=EstimatorConfig(eps=0.03, t_max=0.12, windows=2, equations=EQUATION_SETS[equations]), adopt=False
    )
    st = SelfTuningEstimator(1.0, 2.0, 4.0, config, n_runs=K + 1, noise_std=1.0)
    drops = set(drops)

    def update(t, y, u, k):
        return st.update(t, np.full_like(y, np.nan) if k in drops else y, u)

    oracle, own = _oracle(update, lambda: st.std, K, _force(K))
    np.testing.assert_array_equal(np.flatnonzero(np.isfinite(oracle[:, 1]) & np.isnan(own[:, 1])), pending)
    ok = np.isfinite(own)
    assert ok[:, 1].sum() == np.isfinite(oracle[:, 1]).sum() - len(pending)
    np.testing.assert_allclose(own[ok], oracle[ok], rtol=1e-8)


def test_selftuning_std_scales_with_sigma_and_covers_an_early_drop():
    config = SelfTuningConfig(estimator=EstimatorConfig(eps=0.03, t_max=0.2, windows=1))
    a = SelfTuningEstimator(1.0, 2.0, 4.0, config, n_runs=3, noise_std=[0.1, 0.3, 0.1])
    assert a.carries_std and SelfTuningEstimator(1.0, 2.0, 4.0, config).std is None
    force = _force(100)
    for k in range(100):
        y = np.array([0.0, np.nan if k == 60 else 0.0, np.nan if k == 10 else 0.0])
        a.update(k * H, y, force[k - 1] if k else 0.0)
        if k == 50:
            s = a.std
            np.testing.assert_allclose(s.x[1], 3.0 * s.x[0], rtol=1e-12)
    s = a.std
    assert np.isfinite(s.x).all() and s.x[1] > 3.0 * s.x[0]  # a drop after the first estimate: covered
    assert s.x[2] > s.x[0]  # before its first estimate (fitted to the read samples): covered too
    with pytest.raises(ValueError, match="noise_std"):
        SelfTuningEstimator(1.0, 2.0, 4.0, config, noise_std=-1.0)


def test_selftuning_std_with_the_model_uncertainty_is_calibrated():
    """A prior 20 % heavy and 12 % soft, identified away at 25 dB-like noise (sigma = 0.05 m/s^2),
    100 seeded runs of 2.5 s: once a run uses its identified model, its errors of x and xdot lie
    within ±2 predicted sigma (noise given the model, plus the model's covariance propagated, V10)
    in 95 +- 3 % of the pairs, and the empirical std over the runs is the predicted one within 20 %
    at 1.5 s and 2.4 s. Conditional on the model alone (V9), x would be covered in far fewer."""
    R, K, sigma = 100, 2501, 0.05
    plant = from_mechanical([[1.0]], [[2.0]], [[4.0]], [1.0], [[1.0]])
    Phi, Gamma = plant.zoh(H)
    t = np.arange(K) * H
    u = 2.0 * np.sin(3.0 * t) + np.sin(7.0 * t) + 0.5 * np.sin(13.0 * t)
    x, y, truth = np.zeros(2), np.empty(K), np.empty((K, 2))
    for k in range(K):
        y[k] = plant.C[0] @ x + plant.Dy[0] * (u[k - 1] if k else 0.0)
        truth[k] = x
        x = Phi @ x + Gamma * u[k]
    Y = y + sigma * np.random.default_rng(1).standard_normal((R, K))
    est = SelfTuningEstimator(1.2, 2.0, 3.5, n_runs=R, noise_std=sigma)
    err, std, cond = (np.full((R, K, 2), np.nan) for _ in range(3))
    used = np.zeros((R, K), dtype=bool)
    for k in range(K):
        e = est.update(t[k], Y[:, k], u[k - 1] if k else 0.0)
        if e is not None:
            err[:, k] = np.stack([e.x, e.xdot], axis=1) - truth[k]
            s = est.std
            std[:, k] = np.stack([s.x, s.xdot], axis=1)
            used[:, k] = e.identified
            if k % 50 == 0 and not est._schedule.due:  # the noise's share alone, for comparison (no restart here)
                c = _direct_std(est._variance, est._std_supplied, est._G_noise, est._sigma, False)
                cond[:, k] = np.stack([c.x, c.xdot], axis=1)
    assert used[:, -1].all()  # every run identified its model
    inside = (np.abs(err) <= 2.0 * std)[used]
    assert np.all(np.abs(inside.mean(axis=0) - 0.95) < 0.03), inside.mean(axis=0)
    for at in (1.5, 2.4):
        k = int(round(at / H))
        ratio = err[:, k].std(axis=0) / np.sqrt(np.mean(std[:, k] ** 2, axis=0))
        assert np.all(np.abs(ratio - 1.0) < 0.2), (at, ratio)
    sampled = used & np.isfinite(cond[..., 0])
    conditional = (np.abs(err) <= 2.0 * cond)[sampled].mean(axis=0)
    assert conditional[0] < 0.9, conditional  # the model's share matters: without it x is not covered


def test_general_estimator_on_the_slider_has_the_impulse_oracle_std():
    K = 300
    config = GeneralEstimatorConfig(eps=0.03, t_max=0.12, windows=2)
    est = GeneralSliderEstimator(1.0, 2.0, 4.0, H, config, n_runs=K + 1, noise_std=1.0)
    assert est.carries_std
    oracle, own = _oracle(lambda t, y, u, k: est.update(t, y, u), lambda: est.std, K, _force(K))
    np.testing.assert_array_equal(np.isfinite(oracle), np.isfinite(own))
    ok = np.isfinite(oracle)
    assert ok[:, 1].sum() > 250
    np.testing.assert_allclose(own[ok], oracle[ok], rtol=1e-7)
    assert GeneralSliderEstimator(1.0, 2.0, 4.0, H, config).std is None


def test_the_loop_records_the_std_of_general_and_self_tuning_runs():
    from accfb_mujoco.simulation.loop import simulate_trace
    from accfb_mujoco.simulation.plant import load_plant
    from accfb_mujoco.simulation.scenario import Scenario

    for kw in ({"equations": "general"}, {"identify": True}):
        tr = simulate_trace(load_plant(), Scenario(duration=0.3, noise_snr_db=25.0, seed=1, **kw))
        v = np.isfinite(tr.est_x[0, :, 0])
        for name in ("est_x_std", "est_xdot_std", "est_x_int_std", "est_cov_x_xdot"):
            a = getattr(tr, name)[0, :, 0]
            assert np.all(np.isfinite(a[v])) and np.all(np.isnan(a[~v])), (kw, name)
        assert tr.config["error_bars"].startswith("predicted standard deviations"), kw
        quiet = simulate_trace(load_plant(), Scenario(duration=0.3, error_bars=False, noise_snr_db=25.0, seed=1, **kw))
        assert quiet.est_x_std is None
        np.testing.assert_array_equal(quiet.est_x, tr.est_x)  # the estimates are the same, bit for bit


@pytest.mark.parametrize("kw", [{"equations": "general"}, {"identify": True}])
def test_the_live_core_carries_the_std_of_general_and_self_tuning_runs(kw):
    """accfb-control / accfb-rig (the live core): with the sensor's sigma stated, the same numbers
    as the offline loop's trace on the same samples."""
    from accfb_mujoco.numerics.live import LiveController
    from accfb_mujoco.simulation.live import live_controller
    from accfb_mujoco.simulation.loop import simulate_trace
    from accfb_mujoco.simulation.plant import load_plant
    from accfb_mujoco.simulation.scenario import Scenario

    plant, sc = load_plant(), Scenario(duration=0.4, noise_std=0.05, seed=2, **kw)
    tr = simulate_trace(plant, sc)
    live: LiveController = live_controller(plant, sc)
    for k in range(tr.t.size):
        live.step(float(tr.t[k]), tr.y_meas[0, k])
    assert live.std is not None
    np.testing.assert_allclose(live.std.x, tr.est_x_std[0, -1], rtol=1e-12)
    np.testing.assert_allclose(live.std.xdot, tr.est_xdot_std[0, -1], rtol=1e-12)


def test_selftuning_std_with_the_identifiers_sigma():
    """noise_std="estimated": the sigma the identifier estimates from the same samples (NaN std until
    its first estimate), the standard deviations scaled by it; the live core of a rig whose sigma is
    not stated uses it."""
    from accfb_mujoco.simulation.live import live_controller
    from accfb_mujoco.simulation.plant import load_plant
    from accfb_mujoco.simulation.scenario import Scenario

    K, sigma = 600, 0.05
    rng = np.random.default_rng(4)
    u = _force(K)
    y = sigma * rng.standard_normal(K)
    config = SelfTuningConfig(estimator=EstimatorConfig.recommended(eps=0.02))
    given = SelfTuningEstimator(1.0, 2.0, 4.0, config, noise_std=1.0)
    est = SelfTuningEstimator(1.0, 2.0, 4.0, config, noise_std="estimated")
    for k in range(K):
        given.update(k * H, y[k], u[k - 1] if k else 0.0)
        e = est.update(k * H, y[k], u[k - 1] if k else 0.0)
        if k == 30:  # before the refresh at 0.05 s no sigma is estimated yet
            assert e is not None and np.isnan(est.std.x[0])
    s_hat = est.identification.noise_std
    assert abs(s_hat[0] / sigma - 1) < 0.2
    np.testing.assert_allclose(est.std.x, given.std.x * s_hat, rtol=1e-12)
    with pytest.raises(ValueError, match="estimated"):
        SelfTuningEstimator(1.0, 2.0, 4.0, noise_std="guess")
    live = live_controller(load_plant(), Scenario(identify=True, duration=1.0))  # no noise_std stated
    assert live._estimator.error_bars


def test_accfb_mc_has_the_coverage_of_general_and_self_tuning_runs():
    from accfb_mujoco.simulation.montecarlo import run_monte_carlo
    from accfb_mujoco.simulation.scenario import Scenario

    for kw in ({"equations": "general"}, {"identify": True}):
        result, _ = run_monte_carlo(Scenario(duration=0.3, noise_snr_db=25.0, **kw), 4)
        assert set(result.predicted_std) == {"x_err", "xdot_err", "x_int_err", "x0_hat", "xdot0_hat"}, kw
        assert np.nanmean(result.coverage["x_err"]) > 0.5, kw


def test_the_model_jacobian_is_the_derivative_of_the_estimate():
    """(V10)'s d gamma / d(m, c, k) of a window against central differences of its own solution
    with the model moved (the moments are model-free: the same samples re-solved)."""
    K = 400
    rng = np.random.default_rng(5)
    u = _force(K)
    est = SelfTuningEstimator(1.1, 2.2, 3.8, SelfTuningConfig(adopt=False), noise_std=0.05)
    for k in range(K):
        est.update(k * H, 0.3 * np.sin(5 * k * H) + 0.05 * rng.standard_normal(), u[k - 1] if k else 0.0)
    j = est._schedule.supplied[0]
    J = est._model_jacobian(j)[0]  # (n_eq, 3)
    base = (est.mass.copy(), est.damping.copy(), est.stiffness.copy())
    for i, name in enumerate(("mass", "damping", "stiffness")):
        d = 1e-5 * base[i][0]
        sides = []
        for sign in (1.0, -1.0):
            setattr(est, name, base[i] + sign * d)
            est._set_model()
            sides.append(np.einsum("rij,rj->ri", est._G_noise(j), est._mu_of(j))[0])
            setattr(est, name, base[i])
        est._set_model()
        np.testing.assert_allclose(J[:, i], (sides[0] - sides[1]) / (2 * d), rtol=1e-5, atol=1e-9 * np.abs(J).max())


def test_selftuning_std_of_a_batch_with_different_drops_is_each_runs_own():
    """Runs that drop different samples each get their own covariance: a batch gives every run the
    numbers it has alone, early drops (fitted, held) included."""
    K, drops = 200, ((), (80,), (90, 91), (1, 12), (20, 95))
    rng = np.random.default_rng(6)
    u, y = _force(K), 0.05 * rng.standard_normal((len(drops), K))
    for r, ks in enumerate(drops):
        y[r, list(ks)] = np.nan
    config = SelfTuningConfig(estimator=EstimatorConfig(eps=0.03, t_max=0.12, windows=2))
    batch = SelfTuningEstimator(1.0, 2.0, 4.0, config, n_runs=len(drops), noise_std=0.05)
    alone = [SelfTuningEstimator(1.0, 2.0, 4.0, config, noise_std=0.05) for _ in drops]
    for k in range(K):
        batch.update(k * H, y[:, k], u[k - 1] if k else 0.0)
        for r, est in enumerate(alone):
            est.update(k * H, y[r, k], u[k - 1] if k else 0.0)
        if k in (40, 85, 95, 150, K - 1):
            together = batch.std
            assert np.isfinite(together.x).all()
            for r, est in enumerate(alone):
                np.testing.assert_allclose(together.x[r], est.std.x[0], rtol=1e-12)
                np.testing.assert_allclose(together.x0[r], est.std.x0[0], rtol=1e-12)


def test_selftuning_std_with_dropped_samples_in_the_closed_loop():
    """--identify at 25 dB with 1 % of the samples dropped (40 seeded runs of 3 s, probe 0.05 m):
    every estimate carries its std (48 % did before the drops were covered), and from 1 s on the
    errors of x and xdot lie within ±2σ in 95 ± 3 % of the (run, instant) pairs."""
    from accfb_mujoco.simulation.loop import simulate_trace
    from accfb_mujoco.simulation.plant import load_plant
    from accfb_mujoco.simulation.scenario import Scenario

    sc = Scenario(identify=True, noise_snr_db=25.0, drop_rate=0.01, duration=3.0, probe_rms=0.05, seed=1)
    tr = simulate_trace(load_plant(n_runs=40), sc, list(range(1, 41)))
    assert tr.dropped.sum() > 1000
    est = np.isfinite(tr.est_x[:, :, 0])
    assert np.isfinite(tr.est_x_std[:, :, 0])[est].mean() >= 0.99
    late = est & (tr.t >= 1.0)[None]
    for q in ("x", "xdot"):
        error = getattr(tr, f"est_{q}")[:, :, 0] - getattr(tr, q)[:, :, 0]
        inside = (np.abs(error) <= 2.0 * getattr(tr, f"est_{q}_std")[:, :, 0])[late].mean()
        assert abs(inside - 0.95) < 0.03, (q, inside)


def test_selftuning_std_with_a_wrong_prior_and_drops_is_calibrated_after_the_switch():
    """(V12): 2 % of the samples dropped under a prior m +20 %, k -12 % (30 seeded closed-loop runs of
    1.5 s at 25 dB, probe 0.05 m): the samples predicted with the prior are predicted anew with the
    identified model, so from 1 s on the errors of x and xdot lie within ±2σ in 95 ± 4 % of the
    (run, instant) pairs (measured 98.1 % and 93.7 %; 82.7 % and 63.3 % when they kept the prior's
    predictions)."""
    from accfb_mujoco.simulation.loop import simulate_trace
    from accfb_mujoco.simulation.plant import load_plant
    from accfb_mujoco.simulation.scenario import Scenario

    p = load_plant().params
    sc = Scenario(identify=True, noise_snr_db=25.0, drop_rate=0.02, duration=1.5, probe_rms=0.05,
                  prior_mass=1.2 * p.mass, prior_stiffness=0.88 * p.stiffness, seed=1)  # fmt: skip
    tr = simulate_trace(load_plant(n_runs=30), sc, list(range(1, 31)))
    late = np.isfinite(tr.est_x[:, :, 0]) & (tr.t >= 1.0)[None]
    for q in ("x", "xdot"):
        error = getattr(tr, f"est_{q}")[:, :, 0] - getattr(tr, q)[:, :, 0]
        inside = (np.abs(error) <= 2.0 * getattr(tr, f"est_{q}_std")[:, :, 0])[late].mean()
        assert abs(inside - 0.95) < 0.04, (q, inside)


@pytest.mark.parametrize("equations", ["paper", "integral", "integral-bias"])
def test_the_model_shares_inverse_of_p_is_p_inverse(equations):
    """(V10)'s P^-1 per run and age: through G Q^-1 where Q is square and free of the model (the
    integral sets), P's own inverse otherwise (the paper's set); either way LAPACK's inverse of P
    to its last digits, early (P nearly singular) and late in a window, one model per run."""
    K, R = 1200, 3
    rng = np.random.default_rng(8)
    u = _force(K)
    cfg = SelfTuningConfig(estimator=EstimatorConfig(equations=EQUATION_SETS[equations]), adopt=False)
    est = SelfTuningEstimator(1.1, 2.2, 3.8, cfg, n_runs=R, noise_std=0.05)
    est.mass = np.array([1.1, 0.9, 1.3])  # one model per run
    est._set_model()
    tables, ne = est._tables, est._tables.n_eq
    checked = 0
    for k in range(K):
        est.update(k * H, 0.3 * np.sin(5 * k * H) + 0.05 * rng.standard_normal(R), u[k - 1] if k else 0.0)
        if k in (60, 1100):
            j = est._schedule.supplied[0]
            est._G_noise(j)
            keys = list(est._plans[j][0])
            pieces = tables.stacked(keys, keys)
            P = pieces[None, :, 0, :, :ne] + est._a4 * pieces[None, :, 1, :, :ne] + est._b4 * pieces[None, :, 2, :, :ne]
            inverse = est._p_inverse(pieces, est._plans[j][1], np.arange(ne))
            assert inverse.shape == (R, len(keys), ne, ne)
            direct = np.linalg.inv(P)  # as near P's inverse as P's conditioning allows (1e10 at 60 ms with a bias)
            np.testing.assert_allclose(inverse, direct, rtol=0, atol=1e-12 * np.abs(direct).max())
            checked += 1
    assert checked == 2


@pytest.mark.parametrize(
    ("n_runs", "extra"),
    [(1, {}), (4, dict(drop_rate=0.02)), (1, dict(drop_rate=0.02, equations="integral-bias", accel_bias=0.1))],
    ids=["one run", "a batch with drops", "the bias set with drops"],
)
def test_the_loop_makes_a_blocks_std_at_once_and_they_are_the_same_bits(monkeypatch, n_runs, extra):
    """The loop records the self-tuning estimator's std a block at a time (std_parts, then std_rows for the
    block): the same numbers, bit for bit, as reading its std at every sample."""
    # a wrong prior (m +20 %, k -12 %): the model is adopted within the run, and its share enters the std
    sc = Scenario(
        duration=2.0, probe_rms=0.05, identify=True, noise_std=0.05, prior_mass=1.2, prior_stiffness=3.52, **extra
    )
    seeds = list(range(3, 3 + n_runs))
    made = []
    real = estimators_module.std_rows
    monkeypatch.setattr(estimators_module, "std_rows", lambda parts, n: made.append(len(parts)) or real(parts, n))
    deferred = simulate_trace(load_plant(n_runs=n_runs), sc, seeds)
    assert sum(made) == deferred.t.size  # every row's std made a block at a time
    monkeypatch.setattr(estimators_module._Normalised, "defer", lambda self: False)
    every = simulate_trace(load_plant(n_runs=n_runs), sc, seeds)
    assert np.isfinite(every.est_x_std).sum() > 0.9 * every.est_x_std.size
    for name in ERROR_BARS:
        np.testing.assert_array_equal(getattr(deferred, name), getattr(every, name), err_msg=name)


def _noisy_batch(K: int, R: int, seed: int):
    """K samples of the slider (m 1 kg, c 2, k 4) under a sum of sines, exact ZOH: the force u (K,) in N,
    R runs of noisy readings y (K, R) at 0.05 m/s^2, and each run's own 2 % drops (K, R), none in the
    first five samples."""
    plant = from_mechanical([[1.0]], [[2.0]], [[4.0]], [1.0], [[1.0]])
    Phi, Gamma = plant.zoh(H)
    t = np.arange(K) * H
    u = 2.0 * np.sin(3.0 * t) + np.sin(7.0 * t) + 0.5 * np.sin(13.0 * t)
    x, clean = np.zeros(2), np.empty(K)
    for k in range(K):
        clean[k] = plant.C[0] @ x + plant.Dy[0] * (u[k - 1] if k else 0.0)
        x = Phi @ x + Gamma * u[k]
    rng = np.random.default_rng(seed)
    y = clean[:, None] + 0.05 * rng.standard_normal((K, R))
    drops = rng.random((K, R)) < 0.02
    drops[:5] = False
    return u, y, drops


@pytest.mark.parametrize("equations", ["integral", "integral-bias", "paper"])
def test_the_recorded_std_is_the_covariance_with_the_models_rows_of_each_window(equations):
    """The std as the loop records it (std_rows of each sample's record: the lazy covariance, the
    model's rows J = G sigma where Q is square and free of the model, else the plan's W) is the one made
    from the covariance itself and each window's d gamma / d(m, c, k) (_model_jacobian), to rounding:
    in a batch whose runs drop different samples, through cross-fades and restarts, after the model is
    adopted (its share in the std)."""
    K, R = 1500, 3
    u, y, drops = _noisy_batch(K, R, seed=11)
    eq = EQUATION_SETS[equations]
    config = SelfTuningConfig(estimator=EstimatorConfig(eps=0.03, t_max=0.25, windows=2, equations=eq))
    est = SelfTuningEstimator(1.2, 2.0, 3.5, config, n_runs=R, noise_std=0.05)
    compared = faded = 0
    for k in range(K):
        e = est.update(k * H, np.where(drops[k], np.nan, y[k]), u[k - 1] if k else 0.0)
        if e is None or est._model_cov is None or k % 3 or est._schedule.due:  # (due: read before the restart)
            continue
        recorded = est.std  # from the sample's record
        model = (est._model_fields, est._model_cov)
        direct = _direct_std(est._variance, est._std_supplied, est._G_noise, est._sigma, est._i_bias is not None, model)
        for name in ("x_int", "x", "xdot", "x0", "xdot0"):
            np.testing.assert_allclose(getattr(recorded, name), getattr(direct, name), rtol=1e-9, atol=0, err_msg=name)
        scale = direct.x * direct.xdot  # a covariance, to rounding of the variances it is made with
        assert np.all(np.abs(recorded.cov_x_xdot - direct.cov_x_xdot) <= 1e-9 * scale), (k, recorded, direct)
        compared += 1
        faded += est._std_supplied[2] != 1.0
    assert compared > 60 and faded > 3


@pytest.mark.parametrize("equations", ["integral", "integral-bias", "paper"])
def test_a_std_read_at_its_sample_is_the_blocks_bit_for_bit(equations):
    """The std read at every sample (one record alone: std_of's own path) and the same samples' records
    made a block at a time later (std_rows) are the same bits: a batch whose runs drop different
    samples (a covariance per run, runs lost and covered), through cross-fades, restarts and the
    model's adoption, for J = G sigma (the integral sets) and J = Wf v (the paper set)."""
    from accfb_mujoco.numerics.selftuning_uncertainty import std_rows

    K, R = 1200, 3
    u, y, drops = _noisy_batch(K, R, seed=5)
    config = SelfTuningConfig(
        estimator=EstimatorConfig(eps=0.03, t_max=0.25, windows=2, equations=EQUATION_SETS[equations])
    )
    every, later = (SelfTuningEstimator(1.2, 2.0, 3.5, config, n_runs=R, noise_std=0.05) for _ in range(2))
    has_bias = every._i_bias is not None
    read, parts = [], []
    for k in range(K):
        yk = np.where(drops[k], np.nan, y[k])
        e, _ = every.update(k * H, yk, u[k - 1] if k else 0.0), later.update(k * H, yk, u[k - 1] if k else 0.0)
        if e is None:
            continue
        s = every.std
        read.append([s.x_int, s.x, s.xdot, s.x0, s.xdot0, s.bias if has_bias else np.full(R, np.nan), s.cov_x_xdot])
        parts.append(later.std_parts())
    records = [p for p in parts if not isinstance(p[0], str)]
    assert len(records) > 0.9 * len(parts) and any(p[0][2] != 1.0 for p in records)  # cross-fades among them
    assert any(p[9] is not None for p in records)  # the model's share among them
    np.testing.assert_array_equal(std_rows(parts, R), np.array(read))
