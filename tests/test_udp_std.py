"""Error bars over UDP: a noisy rig (accfb-rig --noise-std), the controller told its sensor's sigma
(accfb-control --noise-std), the predicted standard deviations and their ±2σ lines in its recording.

Lock-step over loopback is the offline noisy run sample for sample: the rig draws its noise from the
seed's streams as the offline loop does, so the controller's estimates, its standard deviations and
the instant eps "auto" starts the estimate are accfb-sim's bit for bit.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from commands import call, entry_main
from test_udp import CHAIN2_RUN, feed, over_loopback, start_controller

from accfb_mujoco import recording
from accfb_mujoco.cli import control
from accfb_mujoco.model_files import model_file
from accfb_mujoco.numerics.api import estimated_noise_std
from accfb_mujoco.recording import udp as udp_recording
from accfb_mujoco.recording.figure import BANDS
from accfb_mujoco.simulation.chain_loop import run_chain
from accfb_mujoco.simulation.loop import simulate_trace
from accfb_mujoco.simulation.plant import load_plant
from accfb_mujoco.simulation.scenario import Scenario
from accfb_mujoco.simulation.udp_controller import STD_COLUMNS, reference_at, session_for, sigma_estimable

SIGMA, SEED = 0.1, 7  # m/s^2: the rig's sensor (about 24 dB against the default run's signal)
SLIDER = load_plant().system  # the model accfb-control's noise level knows

NOISY_SLIDER_RUNS = {
    "defaults": Scenario(duration=1.0),
    "paper": Scenario(equations="paper", windows=1, duration=1.0),
    "integral-bias": Scenario(equations="integral-bias", accel_bias=0.2, duration=1.0),
    "general": Scenario(equations="general", duration=1.0),
    "identify": Scenario(identify=True, probe_rms=0.05, duration=1.0),
    # the paper's single window, eps chosen by the variance: the estimate starts where accfb-sim's does
    "eps-auto": Scenario(equations="paper", windows=1, eps="auto", max_std=0.005, duration=1.0),
}


def noisy(sc: Scenario) -> Scenario:
    return replace(sc, noise_std=SIGMA, seed=SEED)


@pytest.mark.parametrize("name", NOISY_SLIDER_RUNS)
def test_a_noisy_lockstep_run_carries_the_offline_runs_standard_deviations_bit_for_bit(name):
    sc = noisy(NOISY_SLIDER_RUNS[name])
    session, run = over_loopback(None, sc, noise_std=SIGMA, seed=SEED, accel_bias=sc.accel_bias)
    offline = simulate_trace(load_plant(), sc, [SEED])
    rec = session.record
    assert np.array_equal(rec["y"], offline.y_meas[0, :, 0])  # the rig sent the offline loop's noisy samples
    assert np.array_equal(run.y[:, 0], offline.y_true[0, :, 0])  # and recorded the truth, without the noise
    valid = np.isfinite(rec["est_window_start"])
    assert np.array_equal(valid, offline.est_valid)  # eps auto too: the estimate starts at the same instant
    assert np.array_equal(rec["est_x"][valid], offline.est_x[0, valid, 0])
    assert np.array_equal(rec["u"], offline.u[0])
    assert session.error_bars and offline.est_x_std is not None
    for field in STD_COLUMNS:
        ours, theirs = rec[field], getattr(offline, field)[0, :, 0]
        assert np.array_equal(ours, theirs, equal_nan=True), field
    assert np.all(rec["est_x_std"][valid] > 0) and np.all(np.isnan(rec["est_x_std"][~valid]))
    if sc.identify:  # the identification and its standard errors, the offline run's; drawn ±2 of them
        for field in ("id_mass", "id_damping", "id_stiffness", "id_mass_std", "id_damping_std", "id_stiffness_std"):
            assert np.array_equal(rec[field], getattr(offline, field)[0], equal_nan=True), field
        series = udp_recording.controller_series(rec, reference_at(load_plant(), sc, rec["t"]), True)
        has = np.isfinite(rec["id_mass_std"]) & (rec["id_mass_std"] > 0)
        assert has.any() and np.array_equal(
            series["identification/mass/plus_2sigma"][1], rec["id_mass"][has] + 2.0 * rec["id_mass_std"][has]
        )
        assert "identification/mass/true" not in series  # the controller's model is not the rig's truth
    if sc.equations == "integral-bias":
        assert np.isfinite(rec["est_bias_std"][valid]).all()
    if sc.estimator.max_std is not None:  # started at a std within M, later than the paper's fixed eps (0.05 s)
        first = int(np.argmax(valid))
        assert rec["t"][first] > 0.05 and rec["est_x_std"][first] <= 0.005


def chain2_auto() -> Scenario:
    """chain2 with --eps auto --max-std 3 mm, as accfb-control makes its scenario from the options."""
    argv = ["--listen", "0", "--out", "x.rrd", "--model", "chain2", "--duration", "2", "--eps", "auto"]
    argv += ["--max-std", "0.003", "--noise-std", "0.05"]
    parser = control.build_parser()
    return control._chain_scenario(parser.parse_args(argv), parser, argv, load_plant(model_file("chain2")))


NOISY_CHAIN2 = replace(CHAIN2_RUN, noise_std=0.05, seed=SEED)
SHARED_CHAIN2 = pytest.mark.xdist_group("test_udp_std_noisy_chain2")  # one worker: the run made once under xdist too


@pytest.fixture(scope="module")
def noisy_chain2():
    """(session, rig run) of NOISY_CHAIN2 over loopback, for the tests that read that one run."""
    return over_loopback(model_file("chain2"), NOISY_CHAIN2, noise_std=0.05, seed=SEED)


@SHARED_CHAIN2
@pytest.mark.parametrize("auto", [False, True], ids=["chain2", "chain2-eps-auto"])
def test_a_noisy_lockstep_chain_run_carries_the_offline_runs_standard_deviations_bit_for_bit(auto, request):
    sc = chain2_auto() if auto else NOISY_CHAIN2
    plant = load_plant(model_file("chain2"))
    if auto:
        session, run = over_loopback(model_file("chain2"), sc, noise_std=0.05, seed=sc.seed)
    else:
        session, run = request.getfixturevalue("noisy_chain2")
    offline = run_chain(plant, sc)
    rec, c = session.record, plant.n_carts
    assert np.array_equal(rec["y"], offline.y_meas[0, :, 0]) and np.array_equal(run.y, offline.y_true[0])
    valid = np.isfinite(rec["est_window_start"])
    assert np.array_equal(valid, offline.est_valid) and valid.any()
    assert np.array_equal(rec["est_x"][valid, :c], offline.est_x[0, valid])
    assert session.error_bars
    for field in STD_COLUMNS:
        ours = rec[field].reshape(rec.rows, -1)
        assert np.array_equal(ours, getattr(offline, field)[0], equal_nan=True), field
    if auto:  # the first estimate: each cart's position std within 3 mm, after the conditioning's guard
        first = int(np.argmax(valid))
        assert np.max(rec["est_x_std"][first]) <= 0.003 and rec["t"][first] > sc.eps


def test_the_recorded_bands_are_twice_the_standard_deviations():
    sc = noisy(Scenario(duration=0.5))
    session, _ = over_loopback(None, sc, noise_std=SIGMA, seed=SEED)
    rec, plant = session.record, load_plant()
    series = udp_recording.controller_series(rec, reference_at(plant, sc, rec["t"]), True)
    valid = np.isfinite(rec["est_window_start"])
    t = rec["t"][valid]
    for path, (field, centre) in BANDS.items():
        mid = 0.0 if centre is None else rec[centre][valid]
        for line, sign in (("plus_2sigma", 1.0), ("minus_2sigma", -1.0)):
            times, values = series[f"{path}/{line}"]
            assert np.array_equal(times, t) and np.array_equal(values, mid + sign * 2.0 * rec[field][valid]), path
    layout = udp_recording.slider_blueprint(series)  # the error panels appear, for their band
    assert layout is not None


@SHARED_CHAIN2
def test_a_chains_recorded_bands_are_twice_each_carts_standard_deviations(noisy_chain2):
    sc = NOISY_CHAIN2
    plant = load_plant(model_file("chain2"))
    session, _ = noisy_chain2
    rec, joints = session.record, plant.params.joint_names
    series = udp_recording.controller_series(
        rec, reference_at(plant, sc, rec["t"]), False, joints, plant.params.sensor_names, 1
    )
    valid = np.isfinite(rec["est_window_start"])
    for k, j in enumerate(joints):
        for entity, field in (("position_error", "est_x_std"), ("velocity_error", "est_xdot_std")):
            times, values = series[f"state/{j}/{entity}/plus_2sigma"]
            assert np.array_equal(times, rec["t"][valid]) and np.array_equal(values, 2.0 * rec[field][valid, k])
            assert np.array_equal(series[f"state/{j}/{entity}/minus_2sigma"][1], -values)
        x0 = rec["est_x0"]
        for entity, est, field in (
            ("initial_position", x0[:, k], "est_x0_std"),
            ("initial_velocity", x0[:, len(joints) + k], "est_xdot0_std"),
        ):
            times, values = series[f"state/{j}/{entity}/plus_2sigma"]
            want = est[valid] + 2.0 * rec[field][valid, k]
            assert np.array_equal(times, rec["t"][valid]) and np.array_equal(values, want)


def test_without_the_sensors_sigma_the_controller_carries_no_standard_deviations():
    plant = load_plant()
    assert not session_for(plant, Scenario()).error_bars  # not stated: none (no sigma to scale them by)
    assert not session_for(plant, Scenario(noise_std=0.0)).error_bars  # stated 0: the estimates are exact
    assert not session_for(plant, Scenario(noise_std=SIGMA, error_bars=False)).error_bars  # --no-error-bars
    # the self-tuning estimator estimates sigma from the samples itself (a run of 10 ms: without a duration
    # the session first steps a throwaway core over 20 s, WARM_UP_S, 3.4 s of CPU that error_bars does not read)
    assert session_for(plant, Scenario(identify=True, probe_rms=0.05), 0.01).error_bars
    sc = Scenario(duration=0.2)
    session, _ = over_loopback(None, sc, noise_std=SIGMA, seed=SEED)  # a noisy rig, its sigma not stated
    series = udp_recording.controller_series(session.record, reference_at(plant, sc, session.record["t"]), True)
    assert not any(path.endswith("2sigma") for path in series)
    assert not any(name in session.record.columns for name in STD_COLUMNS)


@pytest.mark.parametrize(
    "command, argv, message",
    [
        ("accfb-control", ["--noise-std", "-1"], "--noise-std: the noise's standard deviation must be a finite"),
        ("accfb-control", ["--noise-std", "nan"], "--noise-std must be finite"),
        ("accfb-control", ["--eps", "auto", "--max-std", "0.005"], "--eps auto needs the rig's accelerometer"),
        ("accfb-control", ["--model", "chain2", "--eps", "auto", "--max-std", "0.005"], "give --noise-std"),
        ("accfb-control", ["--model", "chain2", "--noise-std", "-0.1"], "--noise-std: the noise's standard"),
        ("accfb-rig", ["--noise-std", "-1"], "--noise-std: the noise's standard deviation must be a finite"),
        ("accfb-rig", ["--noise-std", "nan"], "--noise-std must be finite"),
        ("accfb-rig", ["--noise-std", "inf"], "--noise-std must be finite"),
    ],
)
def test_a_bad_noise_setting_is_refused_in_one_line(command, argv, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    where = ["--listen", "0"] if command == "accfb-control" else ["--connect", "127.0.0.1:9"]
    code, _, err = call(entry_main(command), [*where, "--out", "x.rrd", *argv], capsys)
    assert code == 2 and len(err) == 1 and message in err[0], err
    assert not (tmp_path / "x.rrd").exists()


def test_the_commands_draw_the_bands_of_the_stated_sigma(tmp_path, capsys):
    control_rrd, rig_rrd = tmp_path / "control.rrd", tmp_path / "rig.rrd"
    proc, port = start_controller("--duration", "0.5", "--noise-std", str(SIGMA), "--out", str(control_rrd))
    argv = ["--connect", f"127.0.0.1:{port}", "--duration", "0.5", "--lockstep", "--noise-std", str(SIGMA)]
    code, out, err = call(entry_main("accfb-rig"), [*argv, "--seed", str(SEED), "--out", str(rig_rrd)], capsys)
    stdout, stderr = proc.communicate(timeout=120)
    assert code == 0 and proc.returncode == 0, (err, stderr)
    assert f"standard deviations for the stated accelerometer noise sigma = {SIGMA:g} m/s^2" in stdout
    offline = simulate_trace(load_plant(), noisy(Scenario(duration=0.5)), [SEED])
    c, r = (recording.load(path, recording_id=f"udp-{port}") for path in (control_rrd, rig_rrd))
    v = offline.est_valid
    _, plus = c.series["panels/05_position_estimation_error/plus_2sigma"]
    assert np.array_equal(plus, 2.0 * offline.est_x_std[0, v, 0])
    _, minus = c.series["panels/12_initial_velocity_estimate/minus_2sigma"]
    assert np.array_equal(minus, offline.est_xdot0[0, v, 0] - 2.0 * offline.est_xdot0_std[0, v, 0])
    assert np.array_equal(r.series["panels/10_acceleration/true"][1], offline.y_true[0, :, 0])  # the truth
    assert not any(path.endswith("2sigma") for path in r.series)  # the rig has no estimate, no band
    assert c.config["scenario"]["noise_std"] == SIGMA and c.config["error_bars"].startswith("standard deviations for")


# --- the sensor's sigma not stated: estimated from the samples as they come (the identifier's estimator) ---


def estimating_session(sc: Scenario, model=None, duration=None):
    return session_for(load_plant(model), sc, duration, estimate_sigma=True)


def test_without_a_stated_sigma_the_samples_give_it_and_scale_the_unit_standard_deviations(monkeypatch):
    import test_udp

    sc = Scenario(duration=2.0, seed=SEED)
    monkeypatch.setattr(test_udp, "session_for", lambda plant, sc, d=None: estimating_session(sc, duration=d))
    session, run = over_loopback(None, sc, noise_std=SIGMA, seed=SEED)  # a noisy rig, its sigma not stated
    rec = session.record
    assert session.noise is not None and session.error_bars
    # sigma at each row: the identifier's estimator on the samples up to it, as accfb-estimate runs it on a log
    held = np.concatenate([[0.0], rec["u"][:-1]])  # the force each sample was read under, N
    for k in (39, 200, rec.rows - 1):
        whole = estimated_noise_std(rec["t"][: k + 1], rec["y"][None, : k + 1], held[None, : k + 1], SLIDER)
        assert rec["noise_std"][k] == whole[0]
    # from 40 samples on (8 divided differences); at 2 s 0.963 sigma here (20 seeds: 0.988 ± 0.034)
    assert np.isnan(rec["noise_std"][38]) and abs(rec["noise_std"][-1] / SIGMA - 1) < 0.1
    # the standard deviations: those for unit sigma (the controller told sigma = 1) times that sigma
    unit = session_for(load_plant(), replace(sc, noise_std=1.0))
    for k in range(rec.rows):
        assert feed(unit, k, rec["t"][k], rec["y"][k]) is not None
    valid = np.isfinite(rec["est_window_start"])
    assert np.array_equal(valid, np.isfinite(unit.record["est_window_start"]))
    for field in STD_COLUMNS:
        scale = rec["noise_std"] ** (2 if field == "est_cov_x_xdot" else 1)
        assert np.array_equal(rec[field], unit.record[field] * scale, equal_nan=True), field
    series = udp_recording.controller_series(rec, reference_at(load_plant(), sc, rec["t"]), True)
    assert np.array_equal(series["panels/05_position_estimation_error/plus_2sigma"][1], 2.0 * rec["est_x_std"][valid])
    assert np.array_equal(series[udp_recording.NOISE_STD][1], rec["noise_std"][39:])


def test_a_noise_free_rig_gives_sigma_zero_and_no_band():
    s = estimating_session(Scenario(duration=0.5))
    y = simulate_trace(load_plant(), Scenario(duration=0.5), [SEED]).y_meas[0, :, 0]
    for k, y_k in enumerate(y):
        feed(s, k, k * 1e-3, y_k)
    assert s.sigma == 0.0  # below NOISE_FLOOR at every row: the residue of noise-free samples
    assert np.nanmax(s.record["noise_std"]) == 0.0
    series = udp_recording.controller_series(s.record, reference_at(load_plant(), Scenario(), s.record["t"]), True)
    assert not any(path.endswith("2sigma") for path in series)


def test_sigma_is_estimated_only_where_one_sigma_scales_the_unit_standard_deviations():
    assert sigma_estimable(Scenario(), 1)
    assert not sigma_estimable(Scenario(noise_std=SIGMA), 1)  # stated
    assert not sigma_estimable(Scenario(error_bars=False), 1)  # --no-error-bars
    assert sigma_estimable(Scenario(), 2)  # two accelerometers: each its own sigma-hat, the covariance read for them
    assert not sigma_estimable(Scenario(eps="auto", max_std=0.005), 1)  # eps decided before the samples
    assert not sigma_estimable(Scenario(identify=True), 1)  # the self-tuning estimator estimates its own
    chain = estimating_session(CHAIN2_RUN, model_file("chain2"), 0.1)  # a chain too: the noise level knows its model
    assert chain.noise is not None and chain.error_bars


def chain2_closed_loop(runs: int, duration: float) -> tuple:
    """chain2 at 0.05 m/s^2 in the closed loop accfb-control runs (lock-step: the offline run), seeds 0 ..
    runs - 1: the trace and the sigma-hat at every row, with the model known (accfb-control's) and not."""
    from accfb_mujoco.numerics.identification import NoiseLevel

    plant = load_plant(model_file("chain2"))
    sc = replace(CHAIN2_RUN, duration=duration, noise_std=0.05)
    tr = simulate_trace(load_plant(model_file("chain2"), runs), sc, list(range(runs)))
    y = tr.y_meas[:, :, 0]
    held = np.concatenate([np.zeros((runs, 1)), tr.u[:, :-1]], axis=1)
    sigma_hat = {}
    for name, model in (("known", plant.system), ("regressed", None)):
        noise, rows = NoiseLevel(runs, model=model), []
        for k in range(tr.t.size):
            noise.take(float(tr.t[k]), y[:, k], held[:, k], np.ones(runs, dtype=bool), True)
            rows.append(np.sqrt(noise.variance()))
        sigma_hat[name] = np.array(rows).T  # (runs, instants)
    return tr, sigma_hat


def test_a_chains_sigma_hat_in_closed_loop_is_unbiased_with_its_model_known():
    """The force held after each sample is computed from it (through the estimates), so a regression
    on the force's switches takes part of the noise for the force's: chain2's sigma-hat read 0.80
    sigma at 2 s (10 seeds). With the model known the force's share is subtracted: 0.98 at the first
    estimate (1.05 s) and at 2 s, and the ±2σ of sigma-hat hold what those of sigma stated hold
    (50 runs, 3 s: 94.8 % / 93.5 % of the x / xdot errors, against 95.1 % / 93.8 %)."""
    tr, sigma_hat = chain2_closed_loop(10, 2.0)
    first = int(np.argmax(tr.est_valid))
    assert abs(tr.t[first] - 1.05) < 1e-9
    known, regressed = sigma_hat["known"] / 0.05, sigma_hat["regressed"] / 0.05
    for k in (first, tr.t.size - 1):
        assert 0.95 < known[:, k].mean() < 1.05, (tr.t[k], known[:, k].mean())
    assert regressed[:, -1].mean() < 0.9  # the bias the known model removes
    for est, true, std in ((tr.est_x, tr.x, tr.est_x_std), (tr.est_xdot, tr.xdot, tr.est_xdot_std)):
        err, ok = np.abs(est - true), np.isfinite(std)
        stated = (err <= 2 * std)[ok].mean()
        from_samples = (err <= 2 * std / 0.05 * sigma_hat["known"][:, :, None])[ok].mean()
        assert abs(from_samples - stated) < 0.015, (from_samples, stated)


def test_the_controller_not_told_sigma_draws_the_bands_of_the_sigma_the_samples_give(tmp_path, capsys):
    control_rrd, rig_rrd = tmp_path / "control.rrd", tmp_path / "rig.rrd"
    proc, port = start_controller("--duration", "0.5", "--out", str(control_rrd))
    argv = ["--connect", f"127.0.0.1:{port}", "--duration", "0.5", "--lockstep", "--noise-std", str(SIGMA)]
    code, _, err = call(entry_main("accfb-rig"), [*argv, "--seed", str(SEED), "--out", str(rig_rrd)], capsys)
    stdout, stderr = proc.communicate(timeout=120)
    assert code == 0 and proc.returncode == 0, (err, stderr)
    assert "standard deviations for the accelerometer noise sigma estimated from the samples as they came" in stdout
    c = recording.load(control_rrd)
    _, sigma = c.series[udp_recording.NOISE_STD]
    _, plus = c.series["panels/05_position_estimation_error/plus_2sigma"]
    assert plus.size == 451 and sigma.size == 501 - 39  # from eps (0.05 s) on; sigma from its 40th sample
    assert 0.8 * SIGMA < sigma[-1] < 1.2 * SIGMA


def test_eps_auto_with_identify_needs_no_stated_sigma():
    """--identify brings the identifier's sigma-hat (the live core's gate on it is tested in
    test_selftuning_auto.py): accfb-control takes --eps auto without --noise-std then, and only then."""
    from accfb_mujoco.cli.common import UsageError
    from accfb_mujoco.cli.control import _check_sigma

    _check_sigma(Scenario(identify=True, eps="auto", max_std=0.005))
    with pytest.raises(UsageError, match="give --noise-std M_PER_S2"):
        _check_sigma(Scenario(eps="auto", max_std=0.005))


def two_accelerometers(tmp_path):
    """chain2 with a second accelerometer, on cart 1 (a model from outside the shipped ones)."""
    text = Path(model_file("chain2")).read_text()
    two = '<accelerometer name="accel1" site="cart1_site"/><accelerometer name="accel2" site="imu2"/>'
    path = tmp_path / "chain2_two_accelerometers.xml"
    path.write_text(text.replace('<accelerometer name="accel2" site="imu2"/>', two))
    return path


def test_two_accelerometers_each_give_their_sigma_and_the_covariance_is_read_for_them(monkeypatch, tmp_path):
    """A rig of two accelerometers, their sigma not stated: each row's sigma-hat of each accelerometer is the
    identifier's estimator on that accelerometer's samples up to it (as accfb-estimate runs it on a log), and
    each row's standard deviations are, bit for bit, those of the chain's estimator made with those sigmas
    and fed the same samples (sigma enters only where the covariance is read)."""
    import test_udp

    from accfb_mujoco.simulation.estimators import make_chain_estimator

    path = two_accelerometers(tmp_path)
    plant = load_plant(path)
    sc = Scenario.for_chain(duration=2.5, seed=SEED)
    monkeypatch.setattr(test_udp, "session_for", lambda _, sc, d=None: estimating_session(sc, path, duration=d))
    session, _ = over_loopback(path, sc, noise_std=SIGMA, seed=SEED)
    rec = session.record
    assert session.noise is not None and len(session.noise) == 2 and rec["noise_std"].shape == (rec.rows, 2)
    held = np.concatenate([[0.0], rec["u"][:-1]])  # the force each sample was read under, N
    for k in (39, 1200, rec.rows - 1):
        for r in range(2):
            y = rec["y"][None, : k + 1, r]
            whole = estimated_noise_std(rec["t"][: k + 1], y, held[None, : k + 1], plant.system, output=r)
            assert rec["noise_std"][k, r] == whole[0], (k, r)
    assert np.isnan(rec["noise_std"][38]).all()
    assert np.all(np.abs(rec["noise_std"][-1] / SIGMA - 1) < 0.1)  # both near the rig's 0.1 m/s^2
    valid = np.isfinite(rec["est_window_start"])
    first = int(np.argmax(valid))
    assert first > 39 and np.isfinite(rec["est_x_std"][valid]).all()
    for k in (first, first + 700, rec.rows - 1):  # the chain's estimator made with row k's sigmas
        stated = make_chain_estimator(plant, replace(sc, noise_std=1.0), 1, noise_std=rec["noise_std"][k])
        for i in range(k + 1):
            stated.update(rec["t"][i], rec["y"][i][None], held[i : i + 1])
        s = stated.std
        for field, theirs in (("est_x_std", s.x), ("est_xdot_std", s.xdot), ("est_cov_x_xdot", s.cov_x_xdot)):
            assert np.array_equal(rec[field][k], theirs[0]), (k, field)
    series = udp_recording.controller_series(
        rec, reference_at(plant, sc, rec["t"]), False, plant.params.joint_names, plant.params.sensor_names, 1
    )
    for r, name in enumerate(plant.params.sensor_names):
        t, v = series[f"{udp_recording.NOISE_STD}/{name}"]
        assert np.array_equal(v, rec["noise_std"][39:, r]) and t[0] == rec["t"][39]
    assert udp_recording.NOISE_STD not in series  # one child per accelerometer, none of its own


def test_accfb_control_on_two_accelerometers_says_each_sigma_and_draws_them(tmp_path, capsys):
    path = two_accelerometers(tmp_path)
    control_rrd, rig_rrd = tmp_path / "control.rrd", tmp_path / "rig.rrd"
    proc, port = start_controller("--model", str(path), "--duration", "1.5", "--out", str(control_rrd))
    argv = ["--connect", f"127.0.0.1:{port}", "--model", str(path), "--duration", "1.5", "--lockstep"]
    code, _, err = call(entry_main("accfb-rig"), [*argv, "--noise-std", str(SIGMA), "--out", str(rig_rrd)], capsys)
    stdout, stderr = proc.communicate(timeout=120)
    assert code == 0 and proc.returncode == 0, (err, stderr)
    line = next(x for x in stdout.splitlines() if "standard deviations" in x)
    assert "the accelerometers' noise sigma, each from its own, estimated from the samples as they came" in line
    assert "(accel1), " in line and "(accel2) m/s^2 at the end" in line
    c = recording.load(control_rrd)
    for name in ("accel1", "accel2"):
        _, sigma = c.series[f"{udp_recording.NOISE_STD}/{name}"]
        assert sigma.size == 1501 - 39 and 0.8 * SIGMA < sigma[-1] < 1.2 * SIGMA
    _, plus = c.series["state/slide1/position_error/plus_2sigma"]
    assert plus.size > 0 and np.all(plus > 0)


def test_each_accelerometers_sigma_hat_has_its_colour_and_the_view_title_says_which(monkeypatch):
    from accfb_mujoco.recording import chain as chain_recording
    from accfb_mujoco.recording.styles import COLORS, color_name, line_color, sensor_color

    sensors = ("accel1", "accel2")
    assert line_color(f"{udp_recording.NOISE_STD}/accel2", "accel2", COLORS["u"], sensors) == sensor_color(1)
    assert line_color("state/slide1/position/estimate", "estimate", COLORS["u"], sensors) == COLORS["estimate"]
    assert color_name(sensor_color(0)) != color_name(sensor_color(1))
    asked = []
    monkeypatch.setattr(chain_recording, "blueprint", lambda tr, series, measurements=(): asked.append(measurements))
    series = {f"state/{j}/position/estimate": (np.zeros(2), np.zeros(2)) for j in ("slide1", "slide2")}
    udp_recording.chain_blueprint(
        series | {f"{udp_recording.NOISE_STD}/accel1": (np.zeros(1), np.ones(1))}, ("slide1", "slide2"), sensors, 1, {}
    )
    udp_recording.chain_blueprint(series, ("slide1", "slide2"), sensors, 1, {})  # no sigma-hat: no view
    ((title, entity),) = asked[0]
    assert entity == udp_recording.NOISE_STD and title.endswith("accel1 blue, accel2 orange") and asked[1] == ()
