"""Each baseline on a case with a known answer, and the comparison's recording."""

import numpy as np
import pytest
from analytic import zoh_discretisation, zoh_samples

from accfb_mujoco import recording
from accfb_mujoco.cli.compare import ESTIMATORS, QUANTITIES, main, slug
from accfb_mujoco.numerics.baselines import DoubleIntegrator, KalmanFilter, LuenbergerObserver

A, B, H = -2.0, -4.0, 1e-3


def _feed(est, duration=2.0):
    v = 3.0 * np.sin(4.0 * np.arange(round(duration / H)) * H) + 1.0
    truth = zoh_samples(A, B, H, v, 0.1, -0.4)
    out = []
    for k in range(len(truth)):
        held = v[k - 1] if k else 0.0
        e = est.update(k * H, B * truth[k, 1] + A * truth[k, 2] + held, held)
        out.append([e.x_int[0], e.x[0], e.xdot[0]])
    return np.arange(len(truth)) * H, truth, np.array(out)


def test_double_integration_is_exact_from_the_true_initial_state():
    _, truth, est = _feed(DoubleIntegrator.normalised(A, B, 0.1, -0.4))
    np.testing.assert_allclose(est, truth, atol=5e-13)


def test_observer_error_decays_at_its_placed_rate():
    obs = LuenbergerObserver.normalised(A, B, H, poles=(-20.0, -24.0))
    Phi, _ = zoh_discretisation(A, B, H)
    closed = Phi - np.outer(obs.L, obs.C @ Phi)
    placed = np.exp(np.array([-24.0, -20.0]) * H)
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(closed).real), placed, rtol=2e-12)
    t, truth, est = _feed(obs)
    err = np.hypot(*(est[:, 1:] - truth[:, 1:]).T)
    i, j = np.searchsorted(t, [0.4, 0.7])
    rate = np.log(err[j] / err[i]) / (t[j] - t[i])
    assert rate == pytest.approx(-20.0, rel=0.05)


def test_kalman_gain_converges_to_the_riccati_solution():
    scipy_linalg = pytest.importorskip("scipy.linalg")
    kf = KalmanFilter.normalised(A, B, H, sigma=0.2, q=0.01)
    _feed(kf, duration=10.0)  # the gain does not depend on the data; by 10 s it is within 1e-9 of the limit
    Phi, _ = zoh_discretisation(A, B, H)
    C = np.array([B, A])
    P = scipy_linalg.solve_discrete_are(Phi.T, C[:, None], kf.Q, np.array([[kf.R]]))  # a priori covariance
    np.testing.assert_allclose(kf.K, P @ C / (C @ P @ C + kf.R), rtol=2e-8)


@pytest.mark.parametrize("each", [False, True], ids=["shared-loop", "closed-loop-each"])
def test_comparison_recording_holds_every_estimators_series(tmp_path, monkeypatch, request, each):
    """The recorded run's series; with --closed-loop-each the recorded run has a loop per estimator.

    The metrics table (five fixed 2 s comparisons) is the shared fixture's; here, where it would
    be made once more in the other mode, the CLI's call of it is checked instead, and the
    recorded run (seven loops) ends just past the start of the RMS window."""
    if each:
        from accfb_mujoco.cli import compare as compare_cli
        from accfb_mujoco.numerics.metrics import RMS_WINDOW

        asked = []
        monkeypatch.setattr(compare_cli, "metrics_table", lambda each, *a, **k: asked.append(each) or "(table)")
        short = compare_cli.scenario
        monkeypatch.setattr(compare_cli, "scenario", lambda **fields: short(duration=RMS_WINDOW[0] + 0.1, **fields))
        out = tmp_path / "compare.rrd"
        assert main(["--noise-snr", "25", "--seeds", "2", "--out", str(out), "--closed-loop-each"]) == 0
        assert asked == [True]
    else:
        out = request.getfixturevalue("compare_recording")  # only here: the other case need not wait for it
    rec = recording.load(out)
    duration = rec.config["scenario"]["duration"]
    for q in QUANTITIES:
        for name in ESTIMATORS:
            t, v = rec[f"compare/{q}/{slug(name)}"]
            assert t[-1] == pytest.approx(duration) and np.all(np.isfinite(v))
    assert "Kalman" in rec.summary and rec.config["closed_loop_each"] is each


def test_a_diverging_loop_is_reported_unstable_not_a_traceback():
    """c and k 90 % too small in every estimator: the loops blow up, and the table says so."""
    from accfb_mujoco.numerics.metrics import RMS_WINDOW
    from accfb_mujoco.simulation.compare import compare, rms
    from accfb_mujoco.simulation.loop import Scenario

    # the loops diverge within 0.13 s: a run just past the start of the RMS window shows it
    errors = compare(Scenario(equations="integral", duration=RMS_WINDOW[0] + 0.1), [1], mismatch=-0.9)
    assert np.isinf(rms(errors, "algebraic")[0])


def test_noise_std_sets_the_compared_runs_sigma_and_its_error_bars(tmp_path, monkeypatch, capsys):
    """--noise-std: the recorded run and the error bars' seeds use that sigma in m/s^2 (not an SNR), the
    ±2σ table names it; given with --noise-snr, or negative, one line and exit 2."""
    from accfb_mujoco.cli import compare as compare_cli
    from accfb_mujoco.numerics.metrics import RMS_WINDOW

    monkeypatch.setattr(compare_cli, "metrics_table", lambda *a, **k: "(table)")
    short = compare_cli.scenario
    monkeypatch.setattr(compare_cli, "scenario", lambda **fields: short(duration=RMS_WINDOW[0] + 0.1, **fields))
    out = tmp_path / "compare.rrd"
    assert main(["--noise-std", "0.05", "--seeds", "2", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "| own ±2σ, σ = 0.05 m/s², 2 seeds," in printed
    rec = recording.load(out)
    assert rec.config["scenario"]["noise_std"] == 0.05 and rec.config["scenario"]["noise_snr_db"] is None
    for args in (["--noise-std", "0.05", "--noise-snr", "25"], ["--noise-std", "-1"]):
        assert main([*args, "--out", str(tmp_path / "x.rrd")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("accfb-compare: error: --noise-std")
    assert not (tmp_path / "x.rrd").exists()
