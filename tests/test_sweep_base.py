"""accfb-sweep's shared Scenario fields come from the shared options' definition (options.scenario_fields)."""

from __future__ import annotations

from accfb_mujoco.cli import options
from accfb_mujoco.cli import sweep as sweep_cli
from accfb_mujoco.simulation.scenario import Scenario

EVERY = [
    *("--duration", "1.5", "--eps", "0.07", "--t-max", "1.5", "--windows", "3", "--quadrature", "trapezoid"),
    *("--law", "paper", "--seed", "9", "--accel-bias", "0.1", "--drop-rate", "0.02", "--noise-snr", "30"),
    *("--equations", "paper", "integral-bias", "--identify"),
]


def test_every_shared_option_reaches_the_settings_and_equations_stays_an_axis():
    base = sweep_cli._base(sweep_cli.sweep_parser().parse_args(EVERY), [])
    expected = dict(
        duration=1.5,
        eps=0.07,
        t_max=1.5,
        windows=3,
        quadrature="trapezoid",
        law="paper",
        seed=9,
        accel_bias=0.1,
        drop_rate=0.02,
        noise_snr_db=30.0,
        equations=Scenario().equations,  # --equations is swept: each setting gets its own
        identify=True,
    )
    assert {k: base[k] for k in expected} == expected
    assert set(base) >= {options.SHARED[flag][0] for flag in sweep_cli.SETTING}
    sc = Scenario(**base)  # a setting's Scenario
    assert (sc.eps, sc.t_max, sc.windows, sc.quadrature, sc.noise_snr_db) == (0.07, 1.5, 3, "trapezoid", 30.0)


def test_a_chain_takes_only_the_fields_it_honours():
    args = sweep_cli.sweep_parser().parse_args(["--model", "chain2", "--noise-snr", "30", "--seed", "4"])
    base = sweep_cli._base(args, [], duration=None, chain=True)
    assert base["noise_snr_db"] == 30.0 and base["seed"] == 4 and base["duration"] == 6.0
    assert base["equations"] == "general" and base["eps"] is None and base["t_max"] is None
