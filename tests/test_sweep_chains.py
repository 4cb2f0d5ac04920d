"""accfb-sweep on a chain of carts: accfb-mc's runs at each setting, per-cart figures, the slider's table untouched.

The runs are tiny: two runs of 1.2 s of chain2 (its eps, chosen by conditioning, is 1.05 s).
"""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
import pytest

from accfb_mujoco import recording
from accfb_mujoco.cli import mc as mc_cli
from accfb_mujoco.cli import sweep as sweep_cli
from accfb_mujoco.numerics.statistics import SIGNALS
from accfb_mujoco.sweeps.tasks import DIVERGED, FIGURES, STATISTICS, chain_figures, complete, known_figure

pytestmark = pytest.mark.xdist_group("dask")
JOINTS = ("slide1", "slide2")  # chain2's joints, in the model's order
CHAIN = ["--model", "chain2", "--runs", "2", "--duration", "1.2", "--seed", "7"]


def sweep(tmp_path, name, *extra):
    results, out = tmp_path / f"{name}.parquet", tmp_path / f"{name}.rrd"
    code = sweep_cli.sweep_main([*CHAIN, "--results", str(results), "--out", str(out), *extra])
    return code, (pq.read_table(results) if results.exists() else None), out


@pytest.fixture(scope="module")
def mc_runs(tmp_path_factory):
    """accfb-mc --model chain2 of the same runs at 20 and 30 dB: each run's RMS per signal, stable or not."""
    kept = {}
    real = mc_cli.run_monte_carlo

    def keep(sc, *args, **kwargs):
        result, traces = real(sc, *args, **kwargs)
        kept[sc.noise_snr_db] = result
        return result, traces

    folder = tmp_path_factory.mktemp("mc")
    mp = pytest.MonkeyPatch()
    mp.setattr(mc_cli, "run_monte_carlo", keep)
    try:
        for snr in (20, 30):
            argv = [*CHAIN, "--noise-snr", str(snr), "--out", str(folder / f"mc{snr}.rrd")]
            assert mc_cli.mc_main(argv) == 0
    finally:
        mp.undo()
    return kept


def test_a_chain_sweep_has_accfb_mc_s_runs_figure_by_figure(tmp_path, capsys, mc_runs):
    code, table, out = sweep(tmp_path, "chain", "--snr", "20", "30", "--scheduler", "none", "--runs-per-task", "1")
    assert code == 0, capsys.readouterr().err
    rows = table.to_pylist()
    names = list(chain_figures(JOINTS))
    assert names[:2] == ["slide1/x_err RMS (m)", "slide1/xdot_err RMS (m/s)"] and names[-1] == DIVERGED
    assert len(names) == 2 * len(SIGNALS) + 1
    assert [r["figure"] for r in rows] == names * 2 and [r["noise_snr_db"] for r in rows[:: len(names)]] == [20, 30]
    for row in rows:
        result = mc_runs[row["noise_snr_db"]]
        signal = chain_figures(JOINTS)[row["figure"]]
        runs = (~result.final["stable"]).astype(float) if signal is None else result.rms[signal]
        exact = (np.median(runs), np.percentile(runs, 5), np.percentile(runs, 95), np.mean(runs))
        assert tuple(row[s] for s in STATISTICS) == exact and row["runs"] == 2  # the same bits, two blocks of one
    text = capsys.readouterr().out
    assert "| noise_snr_db | slide1/x_err RMS (m) median / p95 |" in text and "slide2/xdot0_hat RMS (m/s)" in text
    series = {p for p in recording.load(out).series if p.startswith("sweep")}
    for j in JOINTS:  # every cart's figures are drawn, per swept field
        assert {f"sweep/noise_snr_db/{j}/{s}/s0/mean" for s in SIGNALS} <= series, sorted(series)[:5]
    # --resume reads a chain's per-cart figures back: every setting is complete, none runs again
    code, again, _ = sweep(tmp_path, "chain", "--snr", "20", "30", "--scheduler", "none", "--resume")
    assert code == 0 and again.equals(table)
    assert "2 settings already in" in capsys.readouterr().err


def test_a_chain_sweep_on_dask_gives_the_same_bits(tmp_path, capsys, dask_cluster):
    here = sweep(tmp_path, "here", "--scheduler", "none", "--snr", "25")
    there = sweep(tmp_path, "there", "--scheduler", dask_cluster.scheduler_address, "--snr", "25")
    assert here[0] == there[0] == 0, capsys.readouterr().err
    assert here[1].equals(there[1], check_metadata=True)


@pytest.mark.parametrize(
    ("extra", "line"),
    [
        (["--grid", "model=chain2,slider"], "--grid model: slider and chain models in one grid"),
        (["--eps", "0.1"], "is not a single slider: the general path does not honour --eps"),
        (["--equations", "paper", "integral"], "does not honour --equations"),
        (["--grid", "eps=0.1,0.2"], "--grid eps: a chain model's settings sweep only duration, noise_snr_db"),
        (["--duration", "1"], "--duration: duration must exceed eps = 1.05 s (chosen by conditioning), got 1"),
    ],
)
def test_what_a_chain_sweep_refuses_in_one_line(tmp_path, capsys, extra, line):
    argv = [*CHAIN, *extra, "--scheduler", "none", "--out", str(tmp_path / "x.rrd")]
    if extra[0] == "--grid" and extra[1].startswith("model="):
        argv = argv[2:]  # the models of the grid, no --model
    assert sweep_cli.sweep_main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and line in err[0], err
    assert not (tmp_path / "x.rrd").exists()


def test_the_figures_of_each_kind_of_model():
    assert list(FIGURES) == [
        "x_err RMS (m)",
        "xdot_err RMS (m/s)",
        "x_int_err RMS (m·s)",
        "tracking_err RMS (m)",
        "x0_hat RMS (m)",
        "xdot0_hat RMS (m/s)",
        DIVERGED,
    ]  # the slider's table keeps its figures and their order
    assert complete(FIGURES) and complete(chain_figures(JOINTS)) and complete(chain_figures(["a"]))
    assert not complete(list(FIGURES)[:-1]) and not complete(list(chain_figures(JOINTS))[1:])
    assert known_figure("slide2/x_err RMS (m)") and known_figure(DIVERGED)
    assert not known_figure("slide2/other RMS (m)") and not known_figure("x_err")


def test_the_slider_s_markdown_is_unchanged(tmp_path, capsys):
    code = sweep_cli.sweep_main(
        ["--snr", "20", "--equations", "integral", "--runs", "2", "--duration", "0.6", "--scheduler", "none"]
        + ["--out", str(tmp_path / "s.rrd")]
    )
    assert code == 0
    shown = {"/".join(p.split("/")[:3]) for p in recording.load(tmp_path / "s.rrd").series}
    fields = ("equations", "noise_snr_db")
    rms = {f"{root}/{f}/{name}" for root in ("sweep", "sweep_log10") for f in fields for name in SIGNALS}
    diverged = {f"{root}/{f}/diverged" for root in ("sweep", "sweep_linear") for f in fields}
    assert shown == rms | diverged  # the slider's recording keeps its entity paths (no joint in them)
    head = capsys.readouterr().out.split("\n\n", 1)[1].splitlines()[:2]
    assert head == [
        "| equations | noise_snr_db | x_err RMS (m) median / p95 | xdot_err RMS (m/s) median / p95 | "
        "x_int_err RMS (m·s) median / p95 | tracking_err RMS (m) median / p95 | x0_hat RMS (m) median / p95 | "
        "xdot0_hat RMS (m/s) median / p95 | diverged runs |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]


def test_chains_of_different_carts_share_a_grid(tmp_path, capsys):
    """chain3 and chain2 in one grid: each setting has its own carts' figures; a cart a chain lacks is – ."""
    argv = ["--grid", "model=chain3,chain2", "--runs", "1", "--duration", "3", "--snr", "30", "--scheduler", "none"]
    results = tmp_path / "r.parquet"
    argv += ["--results", str(results), "--out", str(tmp_path / "r.rrd")]
    assert sweep_cli.sweep_main(argv) == 0
    rows = pq.read_table(results).to_pylist()
    three = list(chain_figures(("slide1", "slide2", "slide3")))
    assert [r["figure"] for r in rows] == three + list(chain_figures(JOINTS))
    table = capsys.readouterr().out.split("\n\n", 1)[1].splitlines()
    assert "slide3/x_err RMS (m) median / p95" in table[0] and table[2].startswith("| chain3 | 30 |")
    assert table[3].startswith("| chain2 | 30 |") and table[3].count("| – ") == len(SIGNALS)
    assert sweep_cli.sweep_main([*argv, "--resume"]) == 0  # both settings complete: nothing runs again
    assert "2 settings already in" in capsys.readouterr().err
