"""--identify everywhere the estimator is: options, recording, Monte Carlo per run, accfb-compare, the API.

The commands' ``main`` functions run in-process with short runs; the truth is the shipped
slider's own m, c, k (noise-free, the identification is exact to rounding).
"""

from __future__ import annotations

import numpy as np
import pytest

import accfb_mujoco
from accfb_mujoco.cli import mc as mc_cli
from accfb_mujoco.cli import sim as sim_cli
from accfb_mujoco.numerics.identification import Identifier
from accfb_mujoco.recording import blueprint_layout, load
from accfb_mujoco.simulation.compare import AVAILABLE, COLORS, ESTIMATORS, compare
from accfb_mujoco.simulation.loop import TraceRecorder, control_steps, run_batch
from accfb_mujoco.simulation.montecarlo import run_monte_carlo
from accfb_mujoco.simulation.plant import load_plant
from accfb_mujoco.simulation.scenario import Scenario

PARAMS = load_plant().params
TRUTH = {"mass": PARAMS.mass, "damping": PARAMS.damping, "stiffness": PARAMS.stiffness}
WRONG = [
    "--prior-mass",
    str(1.1 * PARAMS.mass),
    "--prior-damping",
    str(1.2 * PARAMS.damping),
    "--prior-stiffness",
    str(1.2 * PARAMS.stiffness),
]
SELF_TUNING = "algebraic, self-tuning"
NYQUIST_HZ = 0.5 / PARAMS.timestep  # a probe's top frequency must stay below it (one control step per timestep)


def _one_line_error(capsys, code: int, *words: str) -> str:
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for word in words:
        assert word in err, err
    return err


@pytest.mark.parametrize("main", [sim_cli.main, mc_cli.mc_main], ids=["sim", "mc"])
@pytest.mark.parametrize(
    "args, words",
    [
        (["--identify", "--prior-mass", "0"], ["--prior-mass", "> 0"]),
        (["--identify", "--prior-mass", "-1"], ["--prior-mass"]),
        (["--identify", "--prior-stiffness", "0"], ["--prior-stiffness", "> 0"]),
        (["--identify", "--prior-damping", "-0.5"], ["--prior-damping", ">= 0"]),
        (["--identify", "--prior-stiffness", "1e11"], ["--prior-stiffness", "1e+10"]),
        (["--identify", "--prior-mass", "nan"], ["--prior-mass", "finite"]),
        (["--identify", "--prior-damping", "inf"], ["--prior-damping", "finite"]),
        (["--identify", "--prior-mass", "heavy"], ["--prior-mass", "number"]),
        (["--prior-mass", "2"], ["--prior-mass", "identifying"]),  # a prior without --identify
        (["--probe-rms", "-0.1"], ["--probe-rms", "from 0"]),
        (["--probe-rms", "nan"], ["--probe-rms", "finite"]),
        (["--probe-rms", "0.1", "--probe-min-hz", "0"], ["--probe-min-hz", "> 0 Hz"]),
        (["--probe-rms", "0.1", "--probe-min-hz", "2", "--probe-max-hz", "1"], ["--probe-max-hz", "go up"]),
        (["--probe-rms", "0.1", "--probe-max-hz", str(1.2 * NYQUIST_HZ)], ["--probe-max-hz", "half the control rate"]),
        (["--probe-min-hz", "0.5"], ["--probe-min-hz", "only with a probe"]),  # a band without --probe-rms
    ],
)
def test_bad_priors_and_probes_get_one_line_and_exit_2(main, args, words, capsys, tmp_path):
    out = tmp_path / "x.rrd"
    try:
        code = main([*args, "--duration", "0.2", "--out", str(out)])
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    _one_line_error(capsys, code, *words)
    assert not out.exists()


def test_the_options_reach_the_scenario_and_its_stored_configuration(tmp_path):
    out = tmp_path / "id.rrd"
    assert sim_cli.main(["--identify", *WRONG, "--duration", "0.3", "--out", str(out)]) == 0
    scenario = load(out).config["scenario"]
    assert scenario["identify"] is True
    assert scenario["prior_mass"] == pytest.approx(1.1 * PARAMS.mass)
    assert scenario["prior_stiffness"] == pytest.approx(1.2 * PARAMS.stiffness)
    assert Scenario(**{k: tuple(v) if k == "poles" else v for k, v in scenario.items()}).identify  # reproducible


def test_a_recording_with_identify_converges_noise_free_from_a_wrong_prior(tmp_path):
    """Rel. error <= 1e-4 at t >= 0.5 s (measured about 5e-7), read back from the file; trusted from the start."""
    out = tmp_path / "id.rrd"
    assert sim_cli.main(["--identify", *WRONG, "--duration", "1.0", "--out", str(out)]) == 0
    rec = load(out)
    for name, true in TRUTH.items():
        t, est = rec.series[f"identification/{name}/estimate"]
        assert rec.timelines[f"identification/{name}/estimate"] == "time"
        assert np.all(np.isfinite(est)) and 0 < t[0] <= 0.1  # from the first time it exists, not before
        late = t >= 0.5
        assert late.sum() > 400
        assert np.max(np.abs(est[late] / true - 1)) <= 1e-4, name
        t_true, values = rec.series[f"identification/{name}/true"]
        assert np.all(values == true) and t_true[0] == 0.0
    t, excited = rec.series["identification/excited"]
    assert set(np.unique(excited)) <= {0.0, 1.0} and np.all(excited[t >= 0.5] == 1.0)
    assert "identification/bias/estimate" not in rec.series  # the integral set estimates no bias
    layout = blueprint_layout(out)
    tabs = [c["name"] for c in layout["containers"].values()]
    assert "Identification of m, c, k" in tabs, tabs
    origins = {v["origin"] for v in layout["views"].values()}
    assert {f"/identification/{n}" for n in TRUTH} <= origins or {f"identification/{n}" for n in TRUTH} <= origins


def test_a_recording_without_identify_has_no_identification(tmp_path):
    out = tmp_path / "plain.rrd"
    assert sim_cli.main(["--duration", "0.3", "--out", str(out)]) == 0
    assert not [p for p in load(out).series if p.startswith("identification")]


def test_the_bias_variant_records_the_identified_bias(tmp_path):
    out = tmp_path / "bias.rrd"
    code = sim_cli.main(
        ["--identify", "--equations", "integral-bias", "--accel-bias", "0.2", "--duration", "1.5", "--out", str(out)]
    )
    assert code == 0
    rec = load(out)
    t, est = rec.series["identification/bias/estimate"]
    assert np.max(np.abs(est[t >= 1.0] - 0.2)) <= 1e-3
    assert np.all(rec.series["identification/bias/true"][1] == 0.2)


def test_an_identification_never_trusted_is_a_warning_not_an_error(capsys, tmp_path):
    """25 dB over 0.3 s: too little data to trust; the run completes with the prior and says so."""
    out = tmp_path / "short.rrd"
    assert sim_cli.main(["--identify", "--noise-snr", "25", "--duration", "0.3", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "warning" in err and "never trusted" in err and "Traceback" not in err
    assert np.all(load(out).series["identification/excited"][1] == 0.0)


def test_mc_identify_records_each_runs_final_estimates_on_the_run_timeline(tmp_path):
    out = tmp_path / "mc.rrd"
    code = mc_cli.mc_main(
        ["--identify", *WRONG, "--runs", "3", "--noise-snr", "60", "--duration", "1.0", "--out", str(out)]
    )
    assert code == 0
    rec = load(out)
    for name, true in TRUTH.items():
        runs, values = rec.series[f"per_run/identification/{name}"]
        assert rec.timelines[f"per_run/identification/{name}"] == "run"
        assert np.array_equal(runs, [0, 1, 2])
        assert np.max(np.abs(values / true - 1)) < 0.02, (name, values)  # 60 dB, 1 s
        assert np.unique(values).size == 3  # three noise streams, three estimates
    assert "rms/x_err" in rec.series  # beside the per-run RMS


def test_mc_per_run_identification_does_not_depend_on_the_blocks():
    """Runs in blocks of 2 (bounded memory) give each run the same final estimate as one block."""
    sc = Scenario(identify=True, noise_snr_db=40.0, duration=0.4, prior_damping=2.4)
    whole, _ = run_monte_carlo(sc, 3)
    split, _ = run_monte_carlo(sc, 3, block_runs=2)
    for name in TRUTH:
        assert np.array_equal(whole.identification[name], split.identification[name], equal_nan=True)
        assert np.all(np.isfinite(whole.identification[name]))


def test_compare_has_a_self_tuning_column_that_removes_the_mismatch():
    """Noise-free, c and k +20 %: the model-based algebraic estimator is off by mm, the self-tuning one is not."""
    assert SELF_TUNING in ESTIMATORS and SELF_TUNING in AVAILABLE and len(COLORS) == len(ESTIMATORS)
    errors = compare(Scenario(duration=0.8), [1], mismatch=0.2)
    late = errors.t >= 0.5
    wrong = np.max(np.abs(errors.err["algebraic"]["x_err"][0, late]))
    tuned = np.max(np.abs(errors.err[SELF_TUNING]["x_err"][0, late]))
    assert wrong > 1e-3
    assert tuned < 1e-5


def test_the_api_exports_the_self_tuning_estimator():
    for name in ("SelfTuningEstimator", "Identifier"):
        assert name in accfb_mujoco.__all__ and hasattr(accfb_mujoco, name)
    assert "NormalisedInput" not in accfb_mujoco.__all__  # the loop's adapter (numerics.selftuning), not the API
    est = accfb_mujoco.SelfTuningEstimator(1.0, 2.0, 4.0)
    assert est.update(0.0, 0.0, 0.0) is None
    with pytest.raises(ValueError, match="prior mass"):
        accfb_mujoco.SelfTuningEstimator(0.0, 2.0, 4.0)


def test_the_memory_budget_counts_the_identification(capsys, tmp_path):
    """The identifier's state per run, the self-tuning tables and the recorded series are in the estimate."""
    from accfb_mujoco.simulation import budget

    plain = budget.mc_bytes(5000, 2001, 2.0, 1e-3, block_runs=1000)
    tuned = budget.mc_bytes(5000, 2001, 2.0, 1e-3, block_runs=1000, identify=True)
    assert tuned - plain >= 1000 * budget.IDENTIFY_RUN_BYTES + 2000 * budget.IDENTIFY_TABLE_ENTRY_BYTES
    assert budget.sim_bytes(2001, 2.0, 1e-3, identify=True) - budget.sim_bytes(2001, 2.0, 1e-3) >= (
        2001 * budget.IDENTIFY_BYTES_PER_SAMPLE
    )
    # a run the plain budget admits, refused once identifying: one line, nothing written
    gib = (budget.sim_bytes(20_001, 2.0, 1e-3) + 2001 * budget.IDENTIFY_BYTES_PER_SAMPLE) / budget.GIB
    out = tmp_path / "x.rrd"
    code = sim_cli.main(["--identify", "--duration", "20", "--memory-budget", f"{gib:.6f}", "--out", str(out)])
    _one_line_error(capsys, code, "memory", "--memory-budget")
    assert not out.exists()


def test_identify_takes_dropped_samples(tmp_path):
    """--drop-rate with --identify: the recording's estimates converge from a wrong prior, noise-free."""
    out = tmp_path / "drops.rrd"
    assert sim_cli.main(["--identify", *WRONG, "--drop-rate", "0.05", "--duration", "0.6", "--out", str(out)]) == 0
    rec = load(out)
    for name, true in TRUTH.items():
        t, est = rec.series[f"identification/{name}/estimate"]
        assert np.max(np.abs(est[t >= 0.3] / true - 1)) < 1e-3  # measured below 2e-4


def test_the_probe_is_added_to_the_recorded_reference(tmp_path):
    out = tmp_path / "probe.rrd"
    assert sim_cli.main(["--probe-rms", "0.2", "--probe-max-hz", "4", "--duration", "0.5", "--out", str(out)]) == 0
    rec = load(out)
    sc = Scenario(**{k: tuple(v) if k == "poles" else v for k, v in rec.config["scenario"].items()})
    assert (sc.probe_rms, sc.probe_max_hz) == (0.2, 4.0)
    t, x_ref = rec.series["panels/04_position/reference"]
    np.testing.assert_allclose(x_ref, sc.reference_trajectory()(t).x, rtol=0, atol=1e-12)
    plain = Scenario(duration=0.5).reference_trajectory()(t).x
    assert np.max(np.abs(x_ref - plain)) > 0.05  # the probe moves the reference by a visible amount


def test_a_probe_adds_information_on_m_and_c_in_the_closed_loop():
    """Identifier on the closed loop's own samples (fixed noise sigma): the probe shrinks the standard errors.

    Measured on a 2 s periodic run, sigma 0.05 m/s^2: relative standard errors m 7.6e-4 -> 4.4e-5,
    c 1.0e-3 -> 3.3e-4, k 3.1e-3 -> 1.4e-3. k gains least: its information comes from slow motion.
    """
    plant = load_plant()
    p = plant.params
    stds = []
    for rms in (0.0, 0.3):
        sc = Scenario(duration=2.0, reference="periodic", probe_rms=rms)
        _, n, h = control_steps(sc, p.timestep)
        recorder = TraceRecorder(1, n + 1)
        run_batch(plant, sc, [1], 0.05, recorder)
        t, y, u = np.arange(n + 1) * h, recorder.cols["y_meas"][0], recorder.cols["u"][0]
        held = np.concatenate([[0.0], u[:-1]])  # row k's sample was read under row k - 1's force
        ident = Identifier(n_runs=1)
        for i in range(n + 1):
            result = ident.update(t[i], y[i], held[i], solve=(i == n))
        assert result.excited[0]
        stds.append(np.sqrt(np.diagonal(result.covariance[0])) / [p.mass, p.damping, p.stiffness])
    without, probed = stds
    assert probed[0] < 0.1 * without[0] and probed[1] < 0.5 * without[1] and probed[2] < 0.6 * without[2]
