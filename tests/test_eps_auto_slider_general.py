"""eps chosen by the variance with the general estimator on the slider (``--equations general``).

The gate is the shared one (:mod:`accfb_mujoco.numerics.autogate`), as with the slider's equation sets
and on chains. The oracle is the same estimator with the fixed eps = its guard and no gate: the gated
one returns exactly its values (==) where it returns any, NaN elsewhere, and starts at the first sample
at which the oracle's predicted position std is at most M.
"""

import numpy as np
import pytest
from commands import call, entry_main

from accfb_mujoco.numerics.general_estimator import GeneralEstimatorConfig
from accfb_mujoco.numerics.general_slider import GeneralSliderEstimator
from accfb_mujoco.simulation.loop import noise_sigma, simulate_trace
from accfb_mujoco.simulation.plant import load_plant
from accfb_mujoco.simulation.scenario import Scenario

PLANT = load_plant()
P, H = PLANT.params, PLANT.params.timestep
M = 5e-3  # m


def feed(sigma: float, n: int = 2500, runs: int = 3, seed: int = 2):
    """The gated slider estimator and its oracle on the free motion of three initial states
    (x = x0 cos(2t) of m = 1, c = 0, k = 4, no force) under white noise of ``sigma``:
    (t, gated x, oracle x, oracle position std, gated position std, the gated estimator)."""
    auto = GeneralEstimatorConfig(eps="auto", max_std=M, t_max=2.0, windows=1)
    gated = GeneralSliderEstimator(1.0, 0.0, 4.0, H, auto, runs, noise_std=sigma)
    plain_cfg = GeneralEstimatorConfig(eps=gated._est.guard, t_max=2.0, windows=1)
    plain = GeneralSliderEstimator(1.0, 0.0, 4.0, H, plain_cfg, runs, noise_std=sigma)
    rng = np.random.default_rng(seed)
    t = np.arange(n) * H
    amp = np.array([0.1, 0.2, -0.1])[:runs]
    gx, px, ps, gs = (np.full((n, runs), np.nan) for _ in range(4))
    for k, tk in enumerate(t):
        y = -4 * amp * np.cos(2 * tk) + sigma * rng.standard_normal(runs)
        e, p = gated.update(tk, y, np.zeros(runs)), plain.update(tk, y, np.zeros(runs))
        if p is not None:
            px[k], ps[k] = p.x, plain.std.x
        if e is not None:
            gx[k], gs[k] = e.x, gated.std.x
    return t, gx, px, ps, gs, gated


def test_the_gated_estimate_is_the_oracles_from_the_first_sample_its_std_reaches_max_std():
    t, gx, px, ps, gs, gated = feed(0.2)
    used = np.isfinite(gx)
    assert used.any(axis=0).all()
    first = np.argmax(used, axis=0)
    reach = np.argmax(ps <= M, axis=0)  # the oracle's std is the same for every run (the same sigma)
    assert (first == reach).all() and t[first[0]] > 0.1  # measured 0.452 s; the guard is 0.01 s
    assert (gx[used] == px[used]).all() and (gs[used] == ps[used]).all()  # bit for bit where used
    assert (gs[used] <= M).all() and np.isnan(gs[~used]).all()
    for r in range(3):
        assert not used[: first[r], r].any()
    assert gated.auto_warning() is None


def test_a_slider_run_that_never_reaches_max_std_says_so():
    *_, gated = feed(0.2, n=300)  # 0.3 s: the std is still above 5 mm
    warning = gated.auto_warning()
    assert warning.startswith("eps auto: 3 of 3 runs' estimates never reached max_std = 0.005 m")


def run(auto: bool, seeds, **settings):
    sc = Scenario(noise_snr_db=25.0, equations="general", **(dict(eps="auto", max_std=M) if auto else {}), **settings)
    return simulate_trace(load_plant(n_runs=len(seeds)), sc, seeds, sigma=noise_sigma(PLANT, sc))


SEEDS = list(range(1, 7))
SHARED = pytest.mark.xdist_group("test_eps_auto_slider_general_auto")  # one worker: auto_runs made once


@pytest.fixture(scope="module")
def auto_runs():
    """The default run at 25 dB with the general estimator and eps auto (M = 5 mm) on SEEDS."""
    return run(True, SEEDS)


@SHARED
def test_the_closed_loop_starts_later_than_the_fixed_eps_without_the_early_spike(auto_runs):
    """The default run at 25 dB (two windows) on 6 seeds with the general estimator: the fixed eps = 0.05 s
    gives estimates off by up to 0.2 m in its first tenths of a second; eps auto (M = 5 mm) starts at
    0.434 s, within 5 M from there on."""
    seeds = SEEDS
    fixed, auto = run(False, seeds, error_bars=False), auto_runs  # the fixed eps's std is not read
    for tr in (fixed, auto):
        assert tr.config["diverged_runs"] == 0
    rows = np.arange(len(seeds))
    err = {k: np.abs(tr.est_x[:, :, 0] - tr.x[:, :, 0]) for k, tr in (("fixed", fixed), ("auto", auto))}
    has = {k: np.isfinite(e) for k, e in err.items()}
    first = {k: np.argmax(h, axis=1) for k, h in has.items()}
    assert (fixed.t[first["fixed"]] == 0.05).all()
    start = auto.t[first["auto"]]
    assert (start > 0.3).all() and (start < 0.6).all()  # measured 0.434 s in every run (one sigma)
    worst_fixed = np.where(has["fixed"], err["fixed"], 0).max(axis=1)
    assert (worst_fixed > 0.1).all()  # measured 0.107-0.219 m
    assert (err["auto"][rows, first["auto"]] < 2 * M).all()  # measured 2.0e-3-6.4e-3 m (its std 5 mm)
    assert (np.where(has["auto"], err["auto"], 0).max(axis=1) <= 5 * M).all()  # measured 8.7e-3 m
    for r in rows:
        assert np.isnan(auto.est_x[r, : first["auto"][r], 0]).all()
        assert np.isnan(auto.est_x_std[r, : first["auto"][r], 0]).all()
    std = auto.est_x_std[:, :, 0]
    assert (std[has["auto"]] <= M).all()
    assert "eps_auto_warning" not in auto.config
    assert np.abs(auto.x[:, -1, 0] - auto.x_ref[-1, 0]).max() < 5e-3


@SHARED
def test_eps_auto_without_error_bars_gates_the_same_and_records_no_std(auto_runs):
    seeds = [3, 4]  # runs 2 and 3 of auto_runs (a run is the same alone or in a batch)
    bars, none = auto_runs.est_x[2:4], run(True, seeds, error_bars=False)
    assert (np.isfinite(none.est_x) == np.isfinite(bars)).all()
    used = np.isfinite(bars)
    assert (none.est_x[used] == bars[used]).all()
    assert none.est_x_std is None or np.isnan(none.est_x_std).all()


def test_noise_free_the_gate_opens_at_the_guard():
    sc = Scenario(equations="general", eps="auto", max_std=M)
    tr = simulate_trace(load_plant(), sc, [1], sigma=noise_sigma(PLANT, sc))
    first = tr.t[np.argmax(np.isfinite(tr.est_x[0, :, 0]))]
    assert first <= 0.011  # the guard: AUTO_MIN_AGE = 0.01 s, raised to cond P <= COND_MAX


NEVER = "never reached max_std = 1e-05 m"


@pytest.mark.parametrize(
    "command, argv, never",
    [
        ("accfb-sim", ["--noise-snr", "25", "--duration", "1", "--out", "s.rrd"], NEVER),
        ("accfb-mc", ["--runs", "3", "--duration", "1", "--out", "m.rrd"], NEVER),
        (
            "accfb-sweep",
            ["--snr", "25", "--runs", "2", "--duration", "1", "--workers", "1", "--out", "w.rrd"],
            "2 runs in 1 setting had no estimate in the RMS window",
        ),
    ],
)
def test_every_slider_command_takes_eps_auto_with_the_general_estimator(
    command, argv, never, tmp_path, monkeypatch, capsys
):
    monkeypatch.chdir(tmp_path)
    argv = [*argv, "--equations", "general", "--eps", "auto"]
    code, out, err = call(entry_main(command), [*argv, "--max-std", "0.005"], capsys)
    assert code == 0 and not [line for line in err if "warning" in line], (out, err)
    code, out, err = call(entry_main(command), [*argv, "--max-std", "1e-5"], capsys)
    warned = [line for line in err if "eps auto" in line]
    assert code == 0 and len(warned) == 1 and never in warned[0], err
