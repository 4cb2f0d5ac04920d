"""eps chosen by the variance (EstimatorConfig(eps="auto", max_std=M)): issue 18, section 3.

The oracle is the same estimator with the fixed eps = AUTO_MIN_AGE (the guard) and no gate: the gated
estimator must return exactly its values (==) where it returns any, NaN elsewhere, and start using
a window's estimate at the first sample where that oracle's predicted position std is <= M.
"""

import numpy as np
import pytest

from accfb_mujoco.numerics.config import AUTO_MIN_AGE, EstimatorConfig
from accfb_mujoco.numerics.estimator import AlgebraicEstimator, AutoGate
from accfb_mujoco.simulation.loop import noise_sigma, simulate_trace
from accfb_mujoco.simulation.plant import load_plant
from accfb_mujoco.simulation.scenario import Scenario, SettingError

A, B = -2.0, -4.0  # 1/s, 1/s^2: the shipped slider's
H = 1e-3  # s
M = 5e-3  # m


def feed(cfg, sigma, n=2500, seed=4, t_max_restart=None):
    """The gated estimator and the oracle side by side: (t, gated x, oracle x, oracle std x, weights)."""
    R = np.size(sigma)
    gated = AlgebraicEstimator.normalised(A, B, cfg, n_runs=R, noise_std=sigma)
    plain_cfg = EstimatorConfig(
        eps=cfg.eps, t_max=cfg.t_max, equations=cfg.equations, quadrature=cfg.quadrature, windows=cfg.windows
    )
    plain = AlgebraicEstimator.normalised(A, B, plain_cfg, n_runs=R, noise_std=sigma)
    rng = np.random.default_rng(seed)
    t = np.arange(n) * H
    gx, px, ps, gs, weight = (np.full((n, R), np.nan) for _ in range(5))
    for k, tk in enumerate(t):
        y = -0.4 * np.cos(2 * tk) + np.asarray(sigma) * rng.standard_normal(R)
        e, p = gated.update(tk, y, 0.0), plain.update(tk, y, 0.0)
        if p is not None:
            px[k], ps[k] = p.x, plain.std.x
            weight[k] = plain._schedule.supplied[2]
        if e is not None:
            gx[k], gs[k] = e.x, gated.std.x
    return t, gx, px, ps, gs, weight, gated


def test_config_auto_and_its_refusals():
    cfg = EstimatorConfig(eps="auto", max_std=M)
    assert cfg.auto and cfg.eps == AUTO_MIN_AGE and cfg.max_std == M
    assert not EstimatorConfig().auto and EstimatorConfig().max_std is None
    for bad, match in (
        (dict(eps="auto"), "needs max_std"),
        (dict(eps="auto", max_std=0.0), "max_std must be"),
        (dict(eps="auto", max_std=float("nan")), "max_std must be"),
        (dict(eps="soon"), "or 'auto'"),
    ):
        with pytest.raises(ValueError, match=match):
            EstimatorConfig(**bad)
    with pytest.raises(ValueError, match="needs the noise's standard deviation"):
        AlgebraicEstimator.normalised(A, B, cfg)


@pytest.mark.parametrize("equations", ["paper", "integral"])
def test_one_window_starts_where_its_std_reaches_max_std(equations):
    cfg = EstimatorConfig(eps="auto", max_std=M, equations=EstimatorConfig.paper().equations, windows=1)
    if equations == "integral":
        cfg = EstimatorConfig(eps="auto", max_std=M, windows=1)
    sigma = np.array([0.05, 0.18, 0.3])
    t, gx, px, ps, gs, _, _ = feed(cfg, sigma, n=1900)
    for r in range(sigma.size):
        used = np.isfinite(gx[:, r])
        first = np.argmax(ps[:, r] <= M)  # the oracle's first good instant
        assert ps[first, r] <= M and not (ps[:first, r] <= M).any()
        assert used.any() and np.argmax(used) == first
        above = np.flatnonzero(ps[first:, r] > M)  # the paper set's std grows again after about 1 s
        until = first + above[0] if above.size else ps.shape[0]  # the first instant above M after that
        assert used[first:until].all() and not used[until:].any()  # then given up, not reopened
        if equations == "paper":
            assert until < ps.shape[0]  # given up before the window restarts (at 2 s)
        else:
            assert until == ps.shape[0]  # the integral set's std keeps falling
        assert (gx[used, r] == px[used, r]).all()  # the window's own estimate, bit for bit
        assert np.isnan(gs[~used, r]).all() and (gs[used, r] == ps[used, r]).all()
    starts = [np.argmax(np.isfinite(gx[:, r])) for r in range(sigma.size)]
    assert starts[0] < starts[1] < starts[2]  # a noisier run waits longer


@pytest.mark.parametrize("n_runs", [1, 2])
def test_the_gate_gives_a_supplier_up_once_and_never_reopens_it(n_runs):
    """The rule itself on a made-up std sequence: used from the first std <= M to the first above M
    after it, then not even where the std dips again (no flicker), until the next supplier reaches M;
    in a cross-fade (weight < 1) a supplier may stay used but not start. A single run takes the
    float path, two runs the array path: the same answers."""
    gate = AutoGate(M, n_runs)
    steps = [  # (supplier, weight, std in units of M, used?)
        ((0, 0.0), 1.0, 3.0, False),
        ((0, 0.0), 1.0, 0.9, True),
        ((0, 0.0), 1.0, 1.0, True),  # at most M
        ((0, 0.0), 1.0, 1.1, False),  # given up
        ((0, 0.0), 1.0, 0.5, False),  # not reopened
        ((0, 1.0), 1.0, 2.0, False),  # the next supplier (a restart)
        ((0, 1.0), 0.5, 0.5, False),  # a fade: it cannot start there
        ((0, 1.0), 1.0, 0.5, True),
        ((0, 1.0), 0.5, 0.8, True),  # the fade's blend, good enough
        ((0, 1.0), 0.4, 1.5, False),  # the blend above M: given up for the rest of the fade
        ((0, 1.0), 0.3, 0.5, False),
        ((1, 1.5), 1.0, 0.5, True),  # the next window alone
    ]
    for k, (supplier, weight, std, expected) in enumerate(steps):
        value = std * M if n_runs == 1 else np.array([std * M, np.nan])  # run 1: unknown sigma, never used
        used = gate.update(0.1 * k, supplier, weight, value)
        assert bool(used[0]) == expected, k
        assert n_runs == 1 or not used[1]
    assert (gate.given_up[:1] == 2).all() and gate.given_up_t[0] == pytest.approx(0.3)
    msg = gate.warning()
    assert "\n" not in msg
    if n_runs == 1:
        assert msg == (
            "eps auto: the run's estimate was given up at 0.3 s (2 times), its predicted position std above "
            "max_std = 0.005 m: none until the next window reaches it"
        )
    else:
        assert msg.startswith("eps auto: 1 of 2 runs' estimates never reached max_std = 0.005 m")
        assert msg.endswith(
            "; eps auto: 1 of 2 runs' estimates were given up, their predicted position std above "
            "max_std = 0.005 m (first at 0.3 s, run 0, 2 times): none until the next window reaches it"
        )


def test_restart_gap_lasts_until_the_new_window_is_good():
    cfg = EstimatorConfig(eps="auto", max_std=M, windows=1, t_max=1.0)
    t, gx, px, ps, gs, _, _ = feed(cfg, 0.1, n=2600)
    used = np.isfinite(gx[:, 0])
    for start in (0.0, 1.0, 2.0):  # the window's starts (its restarts at t_max)
        span = (t > start + 1e-9) & (t < start + 1.0 + 1e-9)  # its samples (the sample at a restart is the old one's)
        good = span & (ps[:, 0] <= M)
        first = np.flatnonzero(good)[0]
        assert t[first] - start > 0.1  # a real gap, longer than the guard
        assert not used[span & (t < t[first] - 1e-9)].any()
        assert used[span & (t >= t[first] - 1e-9)].all()
        assert ps[first - 1, 0] > M
    assert (gx[used, 0] == px[used, 0]).all()


def test_several_windows_use_only_good_enough_estimates():
    # t_max = 0.6 s, 3 windows: a hand-over starts at the next window's age 0.15 s, where its std is
    # above M at this sigma: the blend is used only where its own std is <= M
    cfg = EstimatorConfig(eps="auto", max_std=M, windows=3, t_max=0.6)
    t, gx, px, ps, gs, weight, _ = feed(cfg, 0.2, n=2000)
    used = np.isfinite(gx[:, 0])
    assert (gx[used, 0] == px[used, 0]).all()
    fading = weight[:, 0] < 1.0
    assert (ps[used & fading, 0] <= M).all()
    assert (fading & ~used & np.isfinite(px[:, 0])).any()  # some fade samples were not good enough: a gap
    assert used[t > 1.0].mean() > 0.5


def test_noise_free_starts_at_the_guard():
    cfg = EstimatorConfig(eps="auto", max_std=M)
    est = AlgebraicEstimator.normalised(A, B, cfg, noise_std=0.0)
    plain = AlgebraicEstimator.normalised(A, B, EstimatorConfig(eps=AUTO_MIN_AGE))
    first = None
    for k in range(100):
        y = -0.4 * np.cos(2 * k * H)
        e, p = est.update(k * H, y, 0.0), plain.update(k * H, y, 0.0)
        assert (e is None) == (p is None)
        if e is not None:
            first = k * H if first is None else first
            assert e == p
    assert first == pytest.approx(AUTO_MIN_AGE)
    assert est.auto_warning() is None


def test_a_run_that_never_reaches_max_std_says_so():
    cfg = EstimatorConfig(eps="auto", max_std=M, windows=1)
    *_, gated = feed(cfg, np.array([0.05, 20.0]), n=1500)
    msg = gated.auto_warning()
    assert msg is not None and "\n" not in msg
    assert "1 of 2 runs" in msg and "max_std = 0.005 m" in msg and "(run 1)" in msg
    best = float(msg.split("supplying alone is ")[1].split(" m")[0])
    assert 5 * M < best < 1.0  # sigma 20 m/s^2: hundreds of times 0.05's best std


@pytest.mark.parametrize("runs", [1, 3])
def test_the_best_std_named_is_one_a_window_could_have_started_at(runs):
    """A blend's std below max_std during a cross-fade cannot start a supplier (it must reach max_std alone):
    the warning names the best std of a window supplying alone, never one below max_std."""
    from accfb_mujoco.numerics.autogate import AutoGate

    gate = AutoGate(M, runs)

    def std(value):
        return value if runs == 1 else np.full(runs, value)

    for k, (supplier, weight, s) in enumerate([("A", 1.0, 2 * M), ("A", 0.5, 0.5 * M), ("B", 1.0, 1.5 * M)]):
        used = gate.update(0.1 * k, (supplier, 0.0), weight, std(s))
        assert not np.any(used)
    msg = gate.warning()
    best = float(msg.split("supplying alone is ")[1].split(" m")[0])
    assert best == pytest.approx(1.5 * M, rel=1e-3) and best > M, msg


def test_scenario_settings():
    sc = Scenario(eps="auto", max_std=M, equations="paper", windows=1)
    assert sc.eps == AUTO_MIN_AGE and sc.estimator_config().auto
    with pytest.raises(SettingError, match="needs max_std"):
        Scenario(eps="auto")
    with pytest.raises(SettingError, match="max_std must be"):
        Scenario(eps="auto", max_std=-1.0)
    assert Scenario(eps="auto", max_std=M, identify=True).estimator_config().auto  # tests/test_selftuning_auto.py


def test_fig3_batch_early_spike_gone():
    """Fig. 3's run on 12 seeds: with the fixed eps the first estimates are off by metres; with eps
    auto (M = 5 mm) both sets stay within 5 M from their start on: the paper set's estimate is given
    up once its std grows above M again (at a window age of about 1.1 s), and the loop then runs on
    its feed-forward alone, still stable (docs/estimator.md: 1000 seeds)."""
    seeds = list(range(1, 13))
    fig3 = dict(noise_snr_db=25.0, seed=1, windows=1, law="exact")
    worst, used, final = {}, {}, {}
    for eq in ("paper", "integral"):
        for auto in (False, True):
            sc = Scenario(**fig3, equations=eq, **(dict(eps="auto", max_std=M) if auto else {}))
            sigma = noise_sigma(load_plant(), sc)
            tr = simulate_trace(load_plant(n_runs=len(seeds)), sc, seeds, sigma=sigma)
            err = np.abs(tr.est_x[:, :, 0] - tr.x[:, :, 0])
            has = np.isfinite(err)
            worst[eq, auto] = np.where(has, err, 0).max(axis=1)
            used[eq, auto] = has.mean(axis=1)
            final[eq, auto] = np.abs(tr.x[:, -1, 0] - tr.x_ref[-1, 0])
            start = tr.t[np.argmax(has, axis=1)]
            if auto:
                assert (start > 0.3).all()  # measured: 0.433 s (integral), 0.903 s (paper)
                assert (has[:, np.argmax(has[0]) :].all(axis=1) == (eq == "integral")).all()  # paper: given up
                std = tr.est_x_std[:, :, 0]
                assert (std[has] <= M).all() and np.isnan(std[~has]).all()
                if eq == "paper":
                    assert "given up" in tr.config["eps_auto_warning"]
    assert (worst["paper", False] > 0.5).all() and (worst["integral", False] > 0.05).all()
    assert (worst["integral", True] <= 5 * M).all() and (worst["paper", True] <= 5 * M).all()  # 1000 runs: 100 %
    assert (used["integral", True] > 0.75).all()  # measured 0.784: from 0.433 s to the end
    assert (used["paper", True] < 0.15).all()  # measured 0.109: 0.903 s to about 1.12 s
    assert (final["integral", True] < 5e-3).all()  # measured at most 2.2e-3 m, as the fixed eps's 2.5e-3 m
    assert (final["paper", True] < 0.1).all()  # the cost of the gap: 0.07-0.08 m at 2 s, against 5e-3 m fixed


def test_a_hand_over_that_ends_keeps_its_good_supplier():
    """At the last sample of a window's life (weight 0, restarting after it) the latch still holds:
    the restart must not be read as a new supplier (a regression: the sample at t_max was NaN)."""
    cfg = EstimatorConfig(eps="auto", max_std=M, windows=2, t_max=2.0)
    t, gx, px, ps, *_ = feed(cfg, 0.18, n=2300)
    used = np.isfinite(gx[:, 0])
    first = np.argmax(used)
    assert used[first:].all() and (gx[used, 0] == px[used, 0]).all()


@pytest.mark.parametrize(
    "command, argv, message",
    [
        ("accfb-sim", ["--eps", "auto", "--out", "x.rrd"], "--eps auto needs --max-std M"),
        ("accfb-sim", ["--max-std", "0.005", "--out", "x.rrd"], "--max-std 0.005 is used with --eps auto only"),
        ("accfb-mc", ["--eps", "auto", "--max-std", "0"], "--max-std must be a standard deviation > 0 m"),
        ("accfb-sweep", ["--max-std", "0.005"], "--max-std 0.005 is used with --eps auto only"),
        ("accfb-compare", ["--eps", "auto"], "--eps auto needs --max-std M"),
        ("accfb-estimate", ["log.csv", "--eps", "auto", "--out-csv", "o.csv"], "--eps auto needs --max-std M"),
        (
            "accfb-control",  # a rig's sigma not stated: refused, naming the option that states it
            ["--listen", "127.0.0.1:0", "--out", "c.rrd", "--eps", "auto", "--max-std", "0.005"],
            "--eps auto needs the rig's accelerometer noise sigma: give --noise-std",
        ),
        (
            "accfb-sim",
            ["--eps", "soon"],
            "--eps must be a number in digits 0-9 (no _ between them), a time in s, or 'auto'",
        ),
    ],
)
def test_every_command_refuses_a_bad_pairing_in_one_line(command, argv, message, capsys, tmp_path, monkeypatch):
    from commands import entry_main

    monkeypatch.chdir(tmp_path)
    (tmp_path / "log.csv").write_text("t,acceleration,force\n0,0,0\n0.001,0,0\n")
    with pytest.raises(SystemExit) as exit_:
        code = entry_main(command)(argv)
        raise SystemExit(code)
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err


def test_estimate_cli_writes_gated_columns_and_warns(tmp_path, capsys):
    from commands import entry_main

    t = np.arange(0.0, 2.0, H)
    rng = np.random.default_rng(2)
    y = -0.4 * np.cos(2 * t) + 0.05 * rng.standard_normal(t.size)
    log = tmp_path / "log.csv"
    np.savetxt(log, np.c_[t, y, 0 * t], delimiter=",", header="t,acceleration,force", comments="")
    plant = ["--mass", "1", "--damping", "0", "--stiffness", "4", "--windows", "1", "--noise-std", "0.05"]
    out = tmp_path / "o.csv"
    main = entry_main("accfb-estimate")
    assert main([str(log), *plant, "--eps", "auto", "--max-std", "0.005", "--out-csv", str(out)]) == 0
    cols = np.genfromtxt(out, delimiter=",", names=True)
    used = np.isfinite(cols["x"])
    assert used.any() and not used[: int(0.015 / H)].any()
    assert (cols["x_std"][used] <= 0.005).all() and np.isnan(cols["x_std"][~used]).all()
    assert "warning" not in capsys.readouterr().err
    assert main([str(log), *plant, "--eps", "auto", "--max-std", "1e-5", "--out-csv", str(out)]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "never reached max_std = 1e-05 m" in err[0]


def test_mc_warns_once_for_runs_that_never_reach_max_std(tmp_path, capsys):
    from commands import call, entry_main

    argv = ["--runs", "3", "--eps", "auto", "--max-std", "0.0005", "--duration", "1", "--out", str(tmp_path / "m.rrd")]
    code, _, err = call(entry_main("accfb-mc"), argv, capsys)
    warned = [line for line in err if "eps auto" in line]
    assert code == 0 and len(warned) == 1
    assert warned[0].startswith("accfb-mc: warning: eps auto: 3 of 3 runs' estimates never reached max_std = 0.0005 m")


def test_a_batch_run_without_an_estimate_gets_the_feed_forward_only_when_gated():
    from accfb_mujoco.simulation.controllers import PidTracking, pid_tracking

    plant = load_plant()
    t = np.arange(0.0, 0.01, H)
    for auto in (False, True):
        sc = Scenario(**(dict(eps="auto", max_std=M) if auto else {}))
        ctrl = pid_tracking(plant, sc)
        assert isinstance(ctrl, PidTracking) and ctrl.gated == auto
        _, instants = ctrl.plan(t, 2)
        ref_k = instants[5]
        est = (np.array([np.nan, 0.01]), np.array([np.nan, 0.1]), np.array([np.nan, 0.2]))
        u = ctrl.force(ref_k, est)
        assert np.isfinite(u[1])
        assert (u[0] == ref_k[0]) if auto else np.isnan(u[0])  # the feed-forward alone, or NaN (diverged)
