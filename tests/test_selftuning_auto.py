"""eps chosen by the variance with --identify (issue 18, section 3, for the self-tuning estimator).

The oracle is the same self-tuning estimator with the fixed eps = AUTO_MIN_AGE (the guard) and no
gate: the gated one must return exactly its values (==) where it returns any, NaN elsewhere, and
use a window's estimate from the first sample where that oracle's predicted position std is <= M.
"""

import numpy as np
import pytest

from accfb_mujoco import EstimatorConfig, SelfTuningConfig, SelfTuningEstimator
from accfb_mujoco.numerics.config import AUTO_MIN_AGE
from accfb_mujoco.simulation.loop import noise_sigma, simulate_trace
from accfb_mujoco.simulation.plant import load_plant
from accfb_mujoco.simulation.scenario import Scenario

H = 1e-3  # s
M = 5e-3  # m


@pytest.mark.parametrize(("equations", "windows"), [("paper", 1), ("integral", 2)])
def test_the_gated_estimate_is_the_ungated_one_from_where_its_std_reaches_max_std(equations, windows):
    """A forced slider, a prior 10 % heavy, its model identified on the way; two noise levels."""
    eq = EstimatorConfig.paper().equations if equations == "paper" else EstimatorConfig().equations
    auto = EstimatorConfig(eps="auto", max_std=M, equations=eq, windows=windows, t_max=1.0)
    plain = EstimatorConfig(eps=AUTO_MIN_AGE, equations=eq, windows=windows, t_max=1.0)
    assert auto.eps == plain.eps
    sigma = np.array([0.05, 0.15])
    gated = SelfTuningEstimator(1.1, 2.0, 4.0, SelfTuningConfig(estimator=auto), n_runs=2, noise_std=sigma)
    oracle = SelfTuningEstimator(1.1, 2.0, 4.0, SelfTuningConfig(estimator=plain), n_runs=2, noise_std=sigma)
    K = 2200
    t = np.arange(K) * H
    u = 2.0 * np.sin(3.0 * t) + np.sin(7.0 * t)
    rng = np.random.default_rng(3)
    y = -0.4 * np.cos(2 * t) + sigma[:, None] * rng.standard_normal((2, K))
    gx, gs, px, ps = (np.full((K, 2), np.nan) for _ in range(4))
    for k in range(K):
        e, p = gated.update(t[k], y[:, k], u[k - 1] if k else 0.0), oracle.update(t[k], y[:, k], u[k - 1] if k else 0.0)
        if p is not None:
            px[k], ps[k] = p.x, oracle.std.x
        if e is not None:
            gx[k], gs[k] = e.x, gated.std.x
            np.testing.assert_array_equal(e.mass, p.mass)  # the model path is the same
    for r in range(2):
        used = np.isfinite(gx[:, r])
        first = np.argmax(ps[:, r] <= M)
        assert ps[first, r] <= M and not (ps[:first, r] <= M).any()
        assert used.any() and np.argmax(used) == first
        assert (gx[used, r] == px[used, r]).all() and (gs[used, r] == ps[used, r]).all()  # bit for bit
        assert (gs[used, r] <= M).all() and np.isnan(gs[~used, r]).all()
        if equations == "integral":  # its std keeps falling, and the fade moves to a good window
            assert used[first:].all()
    assert np.argmax(np.isfinite(gx[:, 0])) < np.argmax(np.isfinite(gx[:, 1]))  # a noisier run waits longer


def test_eps_auto_needs_a_sigma_and_warns_when_never_reached():
    auto = SelfTuningConfig(estimator=EstimatorConfig(eps="auto", max_std=M, windows=1))
    with pytest.raises(ValueError, match="needs the noise's standard deviation"):
        SelfTuningEstimator(1.0, 2.0, 4.0, auto)
    est = SelfTuningEstimator(
        1.0, 2.0, 4.0, SelfTuningConfig(estimator=EstimatorConfig(eps="auto", max_std=1e-6, windows=1)), noise_std=0.3
    )
    rng = np.random.default_rng(1)
    for k in range(400):
        assert est.update(k * H, 0.3 * rng.standard_normal(), 0.0) is None
    assert est.auto_warning().startswith("eps auto: the run's estimate never reached max_std = 1e-06 m")
    assert SelfTuningEstimator(1.0, 2.0, 4.0, noise_std=0.3).auto_warning() is None


def test_fig3_with_identify_early_spike_gone():
    """Fig. 3's run with --identify on 12 seeds: with the fixed eps the first estimates are off by up
    to 2 m (paper set) and 0.27 m (integral); with eps auto (M = 5 mm) every error after the
    estimate starts is within 5 M (measured at most 17 mm and 12 mm), the std of every used
    estimate at most M, and the paper set's estimate is given up once its std grows again."""
    seeds = list(range(1, 13))
    worst = {}
    for eq in ("paper", "integral"):
        for auto in (False, True):
            sc = Scenario(
                noise_snr_db=25.0, seed=1, windows=1, law="exact", identify=True, equations=eq,
                **(dict(eps="auto", max_std=M) if auto else dict(error_bars=False)),  # the fixed eps: no std read
            )  # fmt: skip
            tr = simulate_trace(load_plant(n_runs=len(seeds)), sc, seeds, sigma=noise_sigma(load_plant(), sc))
            err = np.abs(tr.est_x[:, :, 0] - tr.x[:, :, 0])
            has = np.isfinite(err)
            worst[eq, auto] = np.where(has, err, 0).max(axis=1)
            if auto:
                start = tr.t[np.argmax(has, axis=1)]
                assert (start > 0.3).all()  # measured: 0.433 s (integral), 0.903 s (paper)
                std = tr.est_x_std[:, :, 0]
                assert (std[has] <= M).all() and np.isnan(std[~has]).all()
                assert (eq == "paper") == ("given up" in (tr.config.get("eps_auto_warning") or ""))
    assert (worst["paper", False] > 0.5).all() and (worst["integral", False] > 0.05).all()
    assert (worst["paper", True] <= 5 * M).all() and (worst["integral", True] <= 5 * M).all()


def test_accfb_sim_and_mc_take_eps_auto_with_identify(tmp_path, capsys):
    from commands import call, entry_main

    argv = ["--identify", "--noise-snr", "25", "--eps", "auto", "--max-std", "0.005", "--duration", "1"]
    code, out, err = call(entry_main("accfb-sim"), [*argv, "--out", str(tmp_path / "s.rrd")], capsys)
    assert code == 0 and "nan" not in out, err
    code, out, err = call(entry_main("accfb-mc"), [*argv, "--runs", "3", "--out", str(tmp_path / "m.rrd")], capsys)
    assert code == 0 and "nan" not in out, err
    code, _, err = call(entry_main("accfb-mc"), [*argv[:-4], "--max-std", "1e-5", "--duration", "1", "--runs", "2",
                                                 "--out", str(tmp_path / "n.rrd")], capsys)  # fmt: skip
    warned = [line for line in err if "eps auto" in line]
    assert code == 0 and len(warned) == 1 and "never reached max_std = 1e-05 m" in warned[0], err


def test_a_rig_with_identify_takes_eps_auto_on_the_identifiers_sigma():
    """accfb-control / accfb-rig (the live core) with --identify and a sensor of unstated sigma: eps
    auto gates on the std made with the identifier's sigma-hat, so nothing is used before its first
    estimate (the first refresh at 0.05 s), and every std returned is at most M."""
    from accfb_mujoco.simulation.live import live_controller

    plant = load_plant()
    tr = simulate_trace(plant, Scenario(duration=1.0, noise_std=0.05, seed=2, identify=True))
    live = live_controller(plant, Scenario(duration=1.0, seed=2, identify=True, eps="auto", max_std=M))
    used = np.zeros(tr.t.size, dtype=bool)
    for k in range(tr.t.size):
        live.step(float(tr.t[k]), tr.y_meas[0, k])
        s = live.std.x[0] if live.std is not None else np.nan
        used[k] = np.isfinite(s)
        assert not used[k] or s <= M
    assert used.sum() > 500 and not used[tr.t <= 0.05].any()
