"""--noise-std: the accelerometer noise by its absolute standard deviation in m/s^2, on every model."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from accfb_mujoco.cli import mc as mc_cli
from accfb_mujoco.cli import sim as sim_cli
from accfb_mujoco.cli import sweep as sweep_cli
from accfb_mujoco.simulation.loop import clean_signal, noise_sigma, simulate_trace
from accfb_mujoco.simulation.plant import load_plant
from accfb_mujoco.simulation.scenario import Scenario, SettingError

MODELS = Path(__file__).resolve().parent.parent / "models"


@pytest.mark.parametrize(
    "model, sc, sigma",
    [
        # no standard deviation of the estimates is read: error_bars=False spares its covariance (the
        # samples are the same bits: 0.8 -> 0.2 s of CPU on the slider, 1.4 -> 0.7 s on chain2)
        ("slider.xml", Scenario(noise_std=0.1, duration=20.0, seed=3, error_bars=False), 0.1),
        (
            "chain2.xml",
            Scenario.for_chain(noise_std=0.05, duration=10.0, eps=0.5, t_max=2.0, seed=4, error_bars=False),
            0.05,
        ),
    ],
    ids=["slider", "chain2"],
)
def test_the_standard_deviation_reaches_the_samples(model, sc, sigma):
    """The samples' noise y_meas - y_true over a long seeded run has the given sigma, within 3 %
    (measured: -0.3 % on the slider over 20 001 samples, -0.6 % on chain2 over 10 001), for every
    accelerometer; the configuration records it, and the noise-free run behind an SNR is not run."""
    plant = load_plant(MODELS / model)
    assert np.array_equal(noise_sigma(plant, sc), np.full(plant.system.p, sigma))
    tr = simulate_trace(plant, sc)
    noise = (tr.y_meas - tr.y_true)[0]
    assert noise.shape == (tr.t.size, plant.system.p)
    assert np.all(np.abs(noise.std(axis=0) / sigma - 1) < 0.03)
    assert abs(noise.mean()) < 4 * sigma / np.sqrt(tr.t.size)  # zero-mean
    assert np.asarray(tr.config["noise_sigma"]).reshape(-1).tolist() == [sigma] * plant.system.p
    assert "realised_snr_db" not in tr.runs[0]
    # the clean signal (what an SNR is set against) is the same run without the noise
    quiet = Scenario(duration=sc.duration, seed=sc.seed) if plant.scalar else None
    if quiet is not None:
        np.testing.assert_array_equal(clean_signal(plant, sc), simulate_trace(plant, quiet).y_true[0])
    zero = simulate_trace(plant, Scenario(noise_std=0.0, duration=1.0)) if plant.scalar else None
    if zero is not None:
        np.testing.assert_array_equal(zero.y_meas, zero.y_true)  # sigma 0: no noise at all


def test_the_noise_is_set_by_one_of_snr_and_standard_deviation():
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(SettingError) as info:
            Scenario(noise_std=bad)
        assert info.value.field == "noise_std"
    with pytest.raises(SettingError, match="give one") as info:
        Scenario(noise_std=0.1, noise_snr_db=25.0)
    assert info.value.field == "noise_std"
    assert Scenario(noise_std=0.1).as_dict()["noise_std"] == 0.1 and Scenario().noise_std is None


@pytest.mark.parametrize("prog", ["accfb-sim", "accfb-mc", "accfb-sweep"])
@pytest.mark.parametrize("value", ["-1", "nan", "inf", "abc", "1_0"])
def test_a_bad_standard_deviation_is_one_line_and_exit_2(prog, value, tmp_path, capsys):
    main = {"accfb-sim": sim_cli.main, "accfb-mc": mc_cli.mc_main, "accfb-sweep": sweep_cli.sweep_main}[prog]
    with pytest.raises(SystemExit) as info:
        code = main(["--noise-std", value, "--duration", "0.1", "--out", str(tmp_path / "x.rrd")])
        raise SystemExit(code)
    assert info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--noise-std" in err and "Traceback" not in err
    assert not (tmp_path / "x.rrd").exists()


@pytest.mark.parametrize("prog", ["accfb-sim", "accfb-mc", "accfb-sweep"])
def test_both_noise_options_typed_are_refused_in_one_line(prog, tmp_path, capsys):
    """--noise-std with --noise-snr (typed, even abbreviated) is one line and exit 2 in every command."""
    main = {"accfb-sim": sim_cli.main, "accfb-mc": mc_cli.mc_main, "accfb-sweep": sweep_cli.sweep_main}[prog]
    argv = ["--noise-std", "0.1", "--noise-sn", "20", "--duration", "0.1", "--out", str(tmp_path / "x.rrd")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--noise-std" in err and "give one" in err


def test_the_commands_read_the_standard_deviation_in_place_of_the_default_snr(tmp_path):
    """accfb-mc (default 25 dB) with --noise-std alone runs at that sigma; so does accfb-sim; the
    parsed scenarios carry noise_std and no SNR."""
    from accfb_mujoco.cli.inputs import noise_fields

    parser = mc_cli.mc_parser()
    argv = ["--noise-std", "0.2", "--runs", "2"]
    assert noise_fields(parser.parse_args(argv), parser, argv) == {"noise_snr_db": None, "noise_std": 0.2}
    assert noise_fields(parser.parse_args(["--runs", "2"]), parser, ["--runs", "2"]) == {
        "noise_snr_db": 25.0,
        "noise_std": None,
    }
    out = tmp_path / "one.rrd"
    assert sim_cli.main(["--noise-std", "0.2", "--duration", "0.3", "--out", str(out)]) == 0
    from accfb_mujoco import recording

    cfg = recording.load(out).config
    assert cfg["noise_sigma"] == 0.2 and cfg["scenario"]["noise_std"] == 0.2 and cfg["scenario"]["noise_snr_db"] is None
