"""eps chosen by the variance on chains: GeneralEstimatorConfig(eps="auto", max_std=M), issue 18 section 3.

The gate is the slider's (:mod:`accfb_mujoco.numerics.autogate`); M bounds the largest position std
over the carts. The oracle is the same estimator with the fixed eps = its guard and no gate: the
gated one returns exactly its values (==) where it returns any, NaN elsewhere.
"""

import numpy as np
import pytest
from commands import call, entry_main
from test_estimate_cli_chain import chain_log

from accfb_mujoco.model_files import model_file
from accfb_mujoco.numerics.config import AUTO_MIN_AGE
from accfb_mujoco.numerics.general_estimator import COND_MAX, GeneralEstimator, GeneralEstimatorConfig
from accfb_mujoco.simulation.loop import simulate_trace
from accfb_mujoco.simulation.plant import load_plant
from accfb_mujoco.simulation.scenario import Scenario

PLANT = load_plant(model_file("chain2"))
SYS, H = PLANT.system, PLANT.params.timestep
M = 5e-3  # m
AUTO = GeneralEstimatorConfig(eps="auto", max_std=M, t_max=4.2, windows=2)


def feed(sigma, n=2600, runs=3, seed=1):
    """The gated estimator and the oracle side by side on chain2's free motion from three initial states
    under a sine force (held), with white noise of ``sigma``: (truth, gated state, oracle state, oracle
    position std (largest over the carts), gated position std, the gated estimator)."""
    gated = GeneralEstimator(SYS, H, AUTO, runs, noise_std=sigma)
    plain = GeneralEstimator(
        SYS, H, GeneralEstimatorConfig(eps=gated.guard, t_max=4.2, windows=2), runs, noise_std=sigma
    )
    Phi, Gamma = SYS.zoh(H)
    rng = np.random.default_rng(seed)
    x = np.array([[0.1, -0.05, 0.0, 0.0], [0.0, 0.1, 0.0, 0.0], [0.0, 0.0, 0.2, 0.0]])[:runs]
    truth, gs, ps, pstd, gstd = (np.full((n, runs, SYS.n), np.nan) for _ in range(5))
    for k in range(n):
        held = np.full(runs, np.sin(3 * (k - 1) * H)) if k else np.zeros(runs)  # the force before t_k
        if k:
            x = x @ Phi.T + np.outer(held, Gamma)
        y = x @ SYS.C.T + held[:, None] * SYS.Dy + sigma * rng.standard_normal((runs, SYS.p))
        e, p = gated.update(k * H, y, held), plain.update(k * H, y, held)
        truth[k] = x
        if p is not None:
            ps[k], pstd[k, :, 0] = p.state, plain.std.x.max(axis=1)
        if e is not None:
            gs[k], gstd[k, :, 0] = e.state, gated.std.x.max(axis=1)
    return truth, gs, ps, pstd[:, :, 0], gstd[:, :, 0], gated


def test_config_auto_and_its_refusals():
    assert AUTO.auto and AUTO.eps == AUTO_MIN_AGE and AUTO.max_std == M
    assert not GeneralEstimatorConfig().auto
    for bad, match in ((dict(eps="auto"), "needs max_std"), (dict(eps="auto", max_std=-1.0), "max_std must be")):
        with pytest.raises(ValueError, match=match):
            GeneralEstimatorConfig(**bad)
    with pytest.raises(ValueError, match="needs the noise's standard deviation: give noise_std"):
        GeneralEstimator(SYS, H, AUTO)


def test_noise_free_chain2_gives_the_fixed_eps_estimates_from_the_guard_on():
    truth, gs, ps, *_, gated = feed(0.0, n=600)
    tab = gated.tables
    k_guard = int(round(gated.guard / H))
    assert gated.guard > 0.05  # chain2's P_k is nearly singular early: cond P = 9e15 at 20 ms
    assert tab.cond[k_guard] <= COND_MAX < tab.cond[k_guard - 1]
    used = np.isfinite(gs[:, :, 0])
    assert not used[:k_guard].any() and used[k_guard:].all()  # sigma 0: std 0, used from the guard on
    assert (gs[used] == ps[used]).all()  # the oracle's estimates, bit for bit
    assert np.abs(gs[used] - truth[used]).max() < 1e-8  # and exact (measured 2.3e-10 m over 6 s)
    assert gated.auto_warning() is None


def test_at_25_db_the_used_estimates_std_is_at_most_max_std():
    truth, gs, ps, pstd, gstd, gated = feed(0.05)  # about 25 dB on chain2
    used = np.isfinite(gs[:, :, 0])
    for r in range(used.shape[1]):
        first = np.argmax(pstd[:, r] <= M)
        assert pstd[first, r] <= M and not (pstd[:first, r] <= M).any()
        assert np.argmax(used[:, r]) == first and used[first:, r].all()  # chain2's std keeps falling to 2.6 s
        assert 0.9 < first * H < 1.2  # measured 1.003 s (the fixed eps chosen by conditioning: 1.05 s)
    assert (gs[used] == ps[used]).all() and np.isnan(gs[~used]).all()
    assert (gstd[used] <= M).all() and (gstd[used] == pstd[used]).all() and np.isnan(gstd[~used]).all()
    assert gated.auto_warning() is None


def test_a_chain_that_never_reaches_max_std_says_so():
    gated = GeneralEstimator(SYS, H, GeneralEstimatorConfig(eps="auto", max_std=1e-5, t_max=4.2), 2, noise_std=0.05)
    for k in range(1500):
        assert gated.update(k * H, np.full((2, 1), 0.05 * np.sin(k)), np.zeros(2)) is None
    msg = gated.auto_warning()
    assert msg.startswith("eps auto: 2 of 2 runs' estimates never reached max_std = 1e-05 m") and "\n" not in msg


def test_the_chain_loop_with_eps_auto_is_gated_and_stable():
    sc = Scenario.for_chain(noise_snr_db=25.0, eps="auto", max_std=M, duration=3.0)
    assert sc.t_max is None and sc.eps == AUTO_MIN_AGE  # t_max chosen by conditioning
    tr = simulate_trace(load_plant(model_file("chain2"), n_runs=3), sc, seeds=[1, 2, 3])
    used = np.isfinite(tr.est_x[:, :, 0])
    start = tr.t[np.argmax(used, axis=1)]
    assert (start > 0.9).all() and (start < 1.2).all()  # measured 1.007 s (fixed eps: 1.05 s)
    assert (tr.est_x_std[used] <= M).all()
    assert tr.config["diverged_runs"] == 0  # the flat-output law on its feed-forward before the start
    assert np.abs(tr.x[:, -1, tr.controlled] - tr.x_ref[-1, tr.controlled]).max() < 0.02
    assert tr.config["estimator"]["max_std"] == M


@pytest.mark.parametrize(
    "command, argv, check",
    [
        (
            "accfb-sim",
            ["--model", "chain2", "--noise-snr", "25", "--duration", "1.5", "--out", "c.rrd"],
            "eps auto (max_std = 0.005 m): first used at 1.1",  # measured 1.126 s (sigma from a 1.5 s run)
        ),
        ("accfb-mc", ["--model", "chain2", "--runs", "2", "--duration", "1.5", "--out", "m.rrd"], "; eps auto"),
    ],
)
def test_every_chain_command_takes_eps_auto(command, argv, check, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    code, out, err = call(entry_main(command), [*argv, "--eps", "auto", "--max-std", "0.005"], capsys)
    assert code == 0 and check in out, (out, err)
    assert not [line for line in err if "warning" in line]
    code, out, err = call(entry_main(command), [*argv, "--eps", "auto", "--max-std", "1e-5"], capsys)
    warned = [line for line in err if "eps auto" in line]
    assert code == 0 and len(warned) == 1 and "never reached max_std = 1e-05 m" in warned[0], err


def test_a_chain_sweep_takes_eps_auto(tmp_path, capsys):
    """The sweep's settings carry it (its table differs from the fixed eps's: the estimates start at 1.003 s
    instead of 1.05 s, inside the RMS window 0.75-1.5 s)."""
    main = entry_main("accfb-sweep")
    argv = ["--model", "chain2", "--runs", "2", "--snr", "25", "--duration", "1.5", "--scheduler", "none"]
    tables = []
    for extra in ([], ["--eps", "auto", "--max-std", "0.005"]):
        code, out, err = call(main, [*argv, *extra, "--out", str(tmp_path / f"s{len(extra)}.rrd")], capsys)
        assert code == 0 and "| 25 |" in out, err
        tables.append([line for line in out.splitlines() if line.startswith("| 25 |")])
    assert tables[0] != tables[1]


@pytest.mark.parametrize(
    "command, argv, message",
    [
        ("accfb-sim", ["--model", "chain2", "--eps", "0.3"], "does not honour --eps 0.3 (its eps is chosen by"),
        ("accfb-mc", ["--model", "chain2", "--eps", "auto"], "--eps auto needs --max-std M"),
        ("accfb-sweep", ["--model", "chain2", "--max-std", "0.005"], "--max-std 0.005 is used with --eps auto only"),
        (
            "accfb-estimate",
            ["log.csv", "--model", "chain2", "--eps", "0.2", "--out-csv", "o.csv"],
            "--eps does not (--eps auto with --max-std M does)",
        ),
        (
            "accfb-control",  # the rig's sigma not stated (with --noise-std it is honoured)
            ["--model", "chain2", "--listen", "127.0.0.1:0", "--out", "c.rrd", "--eps", "auto", "--max-std", "0.005"],
            "--eps auto needs the rig's accelerometer noise sigma: give --noise-std",
        ),
    ],
)
def test_a_chain_refuses_a_bad_eps_in_one_line(command, argv, message, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    chain_log(tmp_path / "log.csv")
    code, _, err = call(entry_main(command), argv, capsys)
    assert code == 2 and len(err) == 1 and message in err[0], err


def test_estimate_a_chain_log_with_eps_auto(tmp_path, capsys):
    log, t, u, acc, x = chain_log(tmp_path / "chain.csv", duration=2.0)
    main, out = entry_main("accfb-estimate"), tmp_path / "o.csv"
    base = [str(log), "--model", "chain2", "--noise-std", "0.05", "--out-csv", str(out)]
    code, printed, err = call(main, [*base, "--eps", "auto", "--max-std", "0.005"], capsys)
    assert code == 0 and "eps auto (max_std = 0.005 m)" in printed and not err
    cols = np.genfromtxt(out, delimiter=",", names=True)
    used = np.isfinite(cols["xslide1"])
    first = np.argmax(used)
    assert used.any() and 0.9 < t[first] < 1.2 and used[first:].all()
    std = np.maximum(cols["x_stdslide1"], cols["x_stdslide2"])
    assert (std[used] <= 0.005).all() and np.isnan(std[~used]).all()
    assert (np.abs(cols["xslide2"][used] - x[used, 1]) < 1e-8).all()  # a noise-free log: exact where used
    code, _, err = call(main, [*base, "--eps", "auto", "--max-std", "1e-5"], capsys)
    assert code == 0 and len(err) == 1 and "never reached max_std = 1e-05 m" in err[0]
