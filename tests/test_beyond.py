"""Beyond the paper: the integral set under noise, staggered windows on long runs, bias, dropouts.

Every figure is read back from a recording written by accfb-sim.
"""

import numpy as np
import pytest

from accfb_mujoco.numerics.equations import EQUATION_SETS, condition_numbers
from accfb_mujoco.numerics.metrics import error_figures
from accfb_mujoco.simulation.plant import load_plant

P = "panels/"
DURATION, T_MAX = 20.0, 0.5  # s: 80 restarts with the default two windows
LONG = ["--duration", str(DURATION), "--reference", "periodic", "--t-max", str(T_MAX)]


def _err(rec, panel):
    return rec[P + panel + "/error"]


# ---- 1. the integral set ---------------------------------------------------------------------


def test_integral_set_at_25db_meets_its_bounds_and_beats_the_paper_set(fig3, figures_dir):
    from accfb_mujoco import recording

    integral = recording.load(figures_dir / "fig3_integral_snr25.rrd")
    assert integral.config["scenario"]["equations"] == "integral" and integral.config["scenario"]["seed"] == 1
    f, paper = error_figures(integral.trace()), error_figures(fig3.trace())
    assert f.rms_x_err <= 3e-3
    assert f.rms_xdot_err <= 8e-3
    assert f.rms_x_int_err <= 4e-3
    assert f.rms_x0_err <= 8e-3
    assert f.rms_xdot0_err <= 1.5e-2
    assert paper.rms_xdot_err >= 5 * f.rms_xdot_err
    assert paper.rms_x0_err >= 5 * f.rms_x0_err


def test_integral_set_noise_free(record):
    f = error_figures(record("integral_clean", "--equations", "integral").trace())
    # claimed: exact to rounding (about 1e-13) with exact-ZOH; bounds 10x the measured
    assert f.max_x_err <= 2e-12
    assert f.max_xdot_err <= 5e-12
    assert f.max_x_int_err <= 2e-12
    assert f.max_x0_err <= 1e-11 and f.max_xdot0_err <= 1e-11


def test_default_t_max_keeps_the_supplying_window_where_p_is_best_conditioned():
    """Two windows staggered by t_max/2: the dominant one is 1-2 s old, around cond P's minimum.

    The bias set's minimum lies later (1.8 s) and its cond rises faster below it: at 1 s it is
    2.9 times its minimum. A longer --t-max suits it; the default is chosen for the other two.
    """
    p = load_plant().params
    ages = np.linspace(1.0, 2.0, 101)
    span = np.linspace(0.05, 10.0, 2000)
    for eq, factor in zip(EQUATION_SETS.values(), (1.5, 1.5, 3.0), strict=True):
        best = condition_numbers(eq, span, p.a, p.b).min()
        assert condition_numbers(eq, ages, p.a, p.b).max() <= factor * best, eq.name


# ---- 2. seamless resets and long runs --------------------------------------------------------


@pytest.fixture(scope="module")
def long_clean(record):
    return record("long_clean", *LONG)


def test_long_run_has_no_gap_and_no_growth(long_clean):
    t, ex = _err(long_clean, "05_position_estimation_error")
    _, ev = _err(long_clean, "08_velocity_estimation_error")
    h = long_clean.config["control_period_s"]
    assert t[0] == pytest.approx(long_clean.config["scenario"]["eps"]) and t[-1] == pytest.approx(DURATION)
    np.testing.assert_allclose(np.diff(t), h, atol=2e-9)  # an estimate at every sample (ns timestamps)
    # README (long runs, integral set): 1.6e-13 m and 3.2e-13 m/s; bounds 10x the measured
    assert np.abs(ex).max() <= 2e-12 and np.abs(ev).max() <= 5e-12
    for e in (ex, ev):
        assert np.abs(e[t >= DURATION - 5 * T_MAX]).max() <= 2 * np.abs(e[t < 5 * T_MAX]).max()
    _, ei = _err(long_clean, "02_integral_estimation_error")
    # int x_hat stays the integral since t = 0 across every reset (README: errors of order 1e-13)
    assert np.abs(ei).max() <= 2e-12


def test_long_run_windows_hand_over_without_a_jump(long_clean):
    t, start = long_clean["estimator/window_start"]
    switches = np.flatnonzero(np.diff(start) != 0) + 1
    windows = long_clean.config["scenario"]["windows"]
    assert len(switches) >= windows * DURATION / T_MAX - windows  # a hand-over every t_max / windows
    _, ex = _err(long_clean, "05_position_estimation_error")
    assert np.abs(np.diff(ex)[switches - 1]).max() <= 2e-13
    # each window's own initial state is exposed, against the true state at its start
    _, w_est = long_clean["estimator/window_initial_position/estimate"]
    _, w_true = long_clean["estimator/window_initial_position/true"]
    np.testing.assert_allclose(w_est, w_true, atol=5e-12)
    # x_hat(0) still means the run's initial state, long after the first window ended
    _, x0_hat = long_clean[P + "11_initial_position_estimate/estimate"]
    x0 = long_clean[P + "11_initial_position_estimate/true"][1][0]
    assert np.abs(x0_hat - x0).max() <= 5e-12


@pytest.mark.parametrize("equations", ["paper", "integral"])
def test_long_run_at_25db_is_stationary(record, equations):
    # no standard deviation is read here: --no-error-bars spares its covariance (0.7 s of CPU a run)
    rec = record(f"long_25db_{equations}", *LONG, "--noise-snr", "25", "--equations", equations, "--no-error-bars")
    t, ex = _err(rec, "05_position_estimation_error")
    early = np.sqrt(np.mean(ex[(t >= 2 * T_MAX) & (t < DURATION / 3)] ** 2))
    late = np.sqrt(np.mean(ex[t >= 2 * DURATION / 3] ** 2))
    assert late <= 1.5 * early and early <= 1.5 * late
    # a hand-over moves the estimate by no more than the noise does from one sample to the next
    _, start = rec["estimator/window_start"]
    switches = np.flatnonzero(np.diff(start) != 0) + 1
    step = np.abs(np.diff(ex))
    ordinary = np.delete(step, switches - 1)
    assert step[switches - 1].max() <= np.percentile(ordinary, 99.9)


# ---- 3. accelerometer bias -------------------------------------------------------------------


def test_bias_aware_set_recovers_state_and_bias(record):
    rec = record("bias", "--equations", "integral-bias", "--accel-bias", "0.2")
    f = error_figures(rec.trace())
    # README (bias table, exact-zoh): 3.2e-13 m and 2.9e-12 m/s^2; bounds 10x the measured, which varies
    # with the machine (4.3e-13 m and 4.2e-12 m/s^2 here)
    assert f.max_x_err_settled <= 1e-11
    assert f.max_bias_err_settled <= 5e-11
    t, beta = rec["estimator/bias_estimate"]
    assert t[0] == pytest.approx(rec.config["scenario"]["eps"]) and np.abs(beta[t >= 0.5] - 0.2).max() <= 5e-11
    assert f.settle_time <= 0.5


def test_the_papers_set_is_blind_to_the_bias(record):
    """Reported in the README: without the bias unknown, 0.2 m/s^2 costs centimetres."""
    f = error_figures(record("bias_paper", "--equations", "paper", "--accel-bias", "0.2").trace())
    assert f.max_x_err_settled > 1e-2


# ---- 4. bad samples --------------------------------------------------------------------------


def test_dropped_samples_are_skipped_marked_and_harmless(record):
    rec = record("drops", "--drop-rate", "0.01", "--seed", "3")
    n = rec.config["dropped_samples"]
    assert 5 <= n <= 60  # about 1 % of 2000
    t_drop, _ = rec[P + "10_acceleration/dropped"]
    t_meas, _ = rec[P + "10_acceleration/measured"]
    samples = round(rec.config["scenario"]["duration"] / rec.config["control_period_s"]) + 1
    assert t_drop.size == n and t_meas.size == samples - n and not np.isin(t_drop, t_meas).any()
    _, u = rec["control/u"]
    assert np.all(np.isfinite(u))
    f = error_figures(rec.trace())
    # claimed: the errors stay at 1e-13 with exact-ZOH at P = 0.01; bounds 10x the measured
    assert f.max_x_err <= 2e-12 and f.max_xdot_err <= 5e-12 and f.max_x_int_err <= 2e-12
    assert f.max_x0_err <= 1e-11 and f.max_xdot0_err <= 1e-11
