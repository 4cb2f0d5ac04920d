"""accfb-sweep on Dask: the same bits in process, on a local cluster and on an external one; faults; the table.

The cluster tests share one session cluster of two workers (``dask_cluster``), on one pytest
worker (``xdist_group``); the runs are tiny (0.6 s of closed loop, a handful per setting).
"""

from __future__ import annotations

import json
import os
import signal
import urllib.error
import urllib.request

import numpy as np
import psutil
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from rerun.chunk import RrdReader
from viewer_layout import cut_titles

from accfb_mujoco import recording
from accfb_mujoco.cli import sweep as sweep_cli
from accfb_mujoco.interrupts import Interrupted
from accfb_mujoco.simulation.montecarlo import run_monte_carlo
from accfb_mujoco.simulation.scenario import Scenario
from accfb_mujoco.sweeps import engine as engine_mod
from accfb_mujoco.sweeps import grid
from accfb_mujoco.sweeps.results import schema
from accfb_mujoco.sweeps.tasks import FIGURES, STATISTICS

pytestmark = pytest.mark.xdist_group("dask")
GRID = ["--grid", "noise_snr_db=20,30", "equations=paper,integral", "--runs", "5", "--duration", "0.6"]
SETTINGS = [(20.0, "paper"), (20.0, "integral"), (30.0, "paper"), (30.0, "integral")]


def run(tmp_path, name, *extra, capsys=None):
    """accfb-sweep GRID into tmp_path/name.{parquet,rrd}: (exit status, table, stdout's table, stderr lines)."""
    results, out = tmp_path / f"{name}.parquet", tmp_path / f"{name}.rrd"
    code = sweep_cli.sweep_main([*GRID, "--results", str(results), "--out", str(out), *extra])
    text = capsys.readouterr() if capsys is not None else None
    table = pq.read_table(results) if results.exists() else None
    stdout = text.out.split("\n\n", 1)[-1] if text else None
    return code, table, stdout, (text.err.strip().splitlines() if text else [])


def sweep_series(path) -> dict:
    rec = recording.load(path)
    return {p: v for p, v in rec.series.items() if p.startswith("sweep")}


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The grid in this process, blocks of 2 runs: the table, the Markdown, the recording's series."""
    folder = tmp_path_factory.mktemp("reference")
    out = folder / "ref.rrd"
    argv = [
        *GRID,
        "--runs-per-task",
        "2",
        "--scheduler",
        "none",
        "--results",
        str(folder / "ref.parquet"),
        "--out",
        str(out),
    ]
    assert sweep_cli.sweep_main(argv) == 0
    return pq.read_table(folder / "ref.parquet"), sweep_series(out), out


def descendants() -> set[int]:
    """Our child processes, without multiprocessing's fork server and resource tracker (they live with us)."""
    keep = set()
    for p in psutil.Process().children(recursive=True):
        try:
            line = " ".join(p.cmdline())
        except psutil.Error:
            continue
        if "forkserver import main" not in line and "resource_tracker import main" not in line:
            keep.add(p.pid)
    return keep


# ---- identical results ---------------------------------------------------------------------------


def test_an_external_cluster_of_two_workers_gives_the_same_bits(tmp_path, capsys, reference, dask_cluster):
    table, series, ref_out = reference
    code, theirs, text, _ = run(
        tmp_path, "ext", "--runs-per-task", "3", "--scheduler", dask_cluster.scheduler_address, capsys=capsys
    )
    assert code == 0
    assert theirs.equals(table, check_metadata=True)  # every statistic, bit for bit (other blocks, other workers)
    assert sweep_series(tmp_path / "ext.rrd").keys() == series.keys()
    for path, (x, values) in sweep_series(tmp_path / "ext.rrd").items():
        np.testing.assert_array_equal(x, series[path][0], err_msg=path)
        np.testing.assert_array_equal(values, series[path][1], err_msg=path)
    assert text.strip() == recording.load(ref_out).summary.strip()


def test_a_setting_equals_accfb_mc_of_the_same_runs(reference):
    rows = reference[0].to_pylist()
    result, _ = run_monte_carlo(Scenario(noise_snr_db=30.0, equations="integral", duration=0.6), 5)
    for name, rms in result.rms.items():
        row = next(
            r
            for r in rows
            if r["noise_snr_db"] == 30.0 and r["equations"] == "integral" and r["figure"].startswith(f"{name} RMS")
        )
        assert (row["median"], row["p5"], row["p95"], row["mean"]) == (
            np.median(rms),
            np.percentile(rms, 5),
            np.percentile(rms, 95),
            np.mean(rms),
        )


def test_a_stop_keeps_what_finished_and_resume_completes_it(tmp_path, capsys, monkeypatch, reference, dask_cluster):
    """Ctrl-C on the command's own local cluster of one worker; then --resume on the external one."""
    seen = {}

    class StopAfterTwo(sweep_cli.ProgressBar):
        def __call__(self, fraction, detail=None):
            if detail and detail.startswith("2/"):
                raise Interrupted(signal.SIGINT)  # what Ctrl-C raises, here after two settings

    real = engine_mod.open_engine

    def spy(*args, **kwargs):
        context = real(*args, **kwargs)
        engine = context.__enter__()
        seen["info"] = engine.client.scheduler_info()
        port = seen["info"]["services"]["dashboard"]
        try:
            urllib.request.urlopen(f"http://127.0.0.1:{port}/status", timeout=10)
            seen["status"] = 200
        except urllib.error.HTTPError as exc:
            seen["status"] = exc.code

        class Wrapped:
            def __enter__(self):
                return engine

            def __exit__(self, *exc):
                return context.__exit__(*exc)

        return Wrapped()

    before = descendants()
    monkeypatch.setattr(sweep_cli, "ProgressBar", StopAfterTwo)
    monkeypatch.setattr(sweep_cli, "open_engine", spy)
    code, kept, _, err = run(tmp_path, "stop", "--runs-per-task", "5", "--workers", "1", capsys=capsys)
    assert code == 130 and any("SIGINT" in line for line in err) and "Traceback" not in "\n".join(err)
    assert len(kept) == 2 * len(FIGURES) and any("--resume continues" in line for line in err)
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".part")] == []
    assert descendants() <= before  # the cluster it started is stopped, its workers with it
    info = seen["info"]  # bound to loopback; its HTTP server (Dask always has one) serves no dashboard
    assert info["address"].startswith("tcp://127.0.0.1:") and len(info["workers"]) == 1
    assert all(w.startswith("tcp://127.0.0.1:") for w in info["workers"])
    assert seen["status"] == 404

    monkeypatch.undo()
    code, table, _, err = run(
        tmp_path, "stop", "--resume", "--scheduler", dask_cluster.scheduler_address, capsys=capsys
    )
    assert code == 0 and any("2 settings already in" in line for line in err), err
    assert table.equals(reference[0], check_metadata=True)


def test_the_local_cluster_keeps_its_housekeeping_slow_and_its_profiler_off(dask_cluster):
    """The workers get the cluster's settings (through their nannies): what keeps Dask's own CPU small."""
    import dask
    from distributed import Client

    keys = [*engine_mod.HOUSEKEEPING, "distributed.worker.profile.enabled"]
    with Client(dask_cluster, set_as_default=False) as client:
        seen = client.run(lambda: [dask.config.get(k) for k in keys])
    assert len(seen) == 2 and all(v == [*engine_mod.HOUSEKEEPING.values(), False] for v in seen.values())


# ---- faults and bad input --------------------------------------------------------------------------


def test_a_failing_setting_is_one_line_and_the_rest_complete(tmp_path, capsys, monkeypatch, reference):
    real = engine_mod.run_block

    def fails_at_30_paper(scenario, model, first, size):
        if scenario.noise_snr_db == 30.0 and scenario.equations == "paper":
            raise ValueError("a bad setting, for the test")
        return real(scenario, model, first, size)

    monkeypatch.setattr(engine_mod, "run_block", fails_at_30_paper)
    code, table, _, err = run(tmp_path, "fail", "--scheduler", "none", capsys=capsys)
    assert code == sweep_cli.EXIT_SOME_FAILED
    assert err == ["accfb-sweep: setting noise_snr_db=30 equations=paper failed: a bad setting, for the test"]
    ref = [r for r in reference[0].to_pylist() if (r["noise_snr_db"], r["equations"]) != (30.0, "paper")]
    assert table.to_pylist() == ref


def test_a_refused_setting_is_one_line_and_the_rest_complete(tmp_path, capsys):
    argv = [
        "--grid",
        "eps=0.05,0.2",
        "t_max=0.25,0.6",
        "--runs",
        "2",
        "--duration",
        "1",
        "--scheduler",
        "none",
        "--results",
        str(tmp_path / "r.parquet"),
        "--out",
        str(tmp_path / "r.rrd"),
    ]
    assert sweep_cli.sweep_main(argv) == sweep_cli.EXIT_SOME_FAILED
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("accfb-sweep: setting eps=0.2 t_max=0.25 refused: "), err
    rows = pq.read_table(tmp_path / "r.parquet").to_pylist()
    assert {(r["eps"], r["t_max"]) for r in rows} == {(0.05, 0.25), (0.05, 0.6), (0.2, 0.6)}


def test_the_model_is_an_axis_like_any_field(tmp_path, capsys):
    from accfb_mujoco.simulation.plant import default_model_path

    stiff = tmp_path / "stiff.xml"
    stiff.write_text(default_model_path().read_text().replace('stiffness="4"', 'stiffness="9"', 1))
    argv = [
        "--grid",
        f"model={default_model_path()},{stiff}",
        "--runs",
        "2",
        "--duration",
        "0.6",
        "--scheduler",
        "none",
        "--results",
        str(tmp_path / "m.parquet"),
        "--out",
        str(tmp_path / "m.rrd"),
    ]
    assert sweep_cli.sweep_main(argv) == 0
    rows = pq.read_table(tmp_path / "m.parquet").to_pylist()
    assert [r["model"] for r in rows[:: len(FIGURES)]] == [str(default_model_path()), str(stiff)]
    tracking = [r["median"] for r in rows if r["figure"].startswith("tracking_err")]
    assert tracking[0] != tracking[1]  # another plant, other runs
    capsys.readouterr()


BAD = [
    (["--grid", "eps=abc"], ["--grid eps=abc: eps must be a number in s"]),
    (
        ["--grid", "eps=-1,0.05,x", "drop_rate=2", "nosuch=1"],
        ["--grid eps=x", "--grid nosuch: no such field", "--grid eps=-1: eps must be", "--grid drop_rate=2: the drop"],
    ),
    (["--grid", "equations=paper,foo"], ["--grid equations=foo: equations must be one of"]),
    (["--grid", "eps=0.02,0.02"], ["--grid eps lists 0.02 more than once"]),
    (["--grid", "eps"], ["--grid eps: an axis is FIELD=V1,V2"]),
    (["--grid", "eps=0.02", "eps=0.05"], ["--grid eps is given more than once"]),
    (
        ["--grid", "model=models/chain2.xml,slider"],
        [["--grid model: slider and chain models in one grid", "sweep each alone"]],
    ),
    (["--grid", "model=no/such.xml"], [["--grid model=no/such.xml", "not found"]]),
    (["--grid", "poles=-5:-5"], ["--grid poles=-5:-5: poles must be three numbers"]),
    (["--grid", "identify=maybe"], ["--grid identify=maybe: identify must be true or false"]),
    (["--grid", "windows=2.5"], ["--grid windows=2.5: windows must be a whole number"]),
    (["--grid", "noise_snr_db=10", "--snr", "20"], ["--snr and --grid noise_snr_db=... sweep the same field"]),
    (["--grid", f"seed={2**63}"], ["--grid seed=9223372036854775808: the seed must be a whole number from 0 to"]),
    (
        ["--grid", "identify=false", "prior_stiffness=4.8"],
        ["--grid prior_stiffness=4.8: a prior stiffness is used only when identifying m, c, k"],
    ),
    (["--scheduler", "http://x"], ["--scheduler must be none, local or a scheduler address tcp://HOST:PORT"]),
    (["--resume"], ["--resume needs --results"]),
]


@pytest.mark.parametrize("argv, lines", BAD, ids=[" ".join(a)[:50] for a, _ in BAD])
def test_bad_grid_values_get_one_line_each(tmp_path, monkeypatch, capsys, argv, lines):
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    monkeypatch.chdir(root if any("models/" in a for a in argv) else tmp_path)
    out = tmp_path / "x.rrd"
    code = sweep_cli.sweep_main([*argv, "--runs", "2", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == len(lines) and "Traceback" not in "\n".join(err), err
    for line, words in zip(err, lines, strict=True):
        assert line.startswith("accfb-sweep: error: "), line
        for w in [words] if isinstance(words, str) else words:
            assert w in line, (line, w)
    assert list(tmp_path.iterdir()) == []


# ---- the table and the recording ------------------------------------------------------------------


def test_the_parquet_table_is_tidy_and_typed(reference):
    table = reference[0]
    assert table.schema.names == ["noise_snr_db", "equations", "figure", *STATISTICS, "runs", "no_estimate"]
    assert table.schema.types == [pa.float64(), pa.string(), pa.string()] + [pa.float64()] * 4 + [pa.int64()] * 2
    rows = table.to_pylist()
    assert len(rows) == len(SETTINGS) * len(FIGURES)
    assert [(r["noise_snr_db"], r["equations"]) for r in rows[:: len(FIGURES)]] == SETTINGS  # the grid's order
    assert [r["figure"] for r in rows[: len(FIGURES)]] == list(FIGURES) and "x_err RMS (m)" in FIGURES
    assert all(r["runs"] == 5 and r["no_estimate"] == 0 and r["p5"] <= r["median"] <= r["p95"] for r in rows)
    meta = json.loads(table.schema.metadata[b"accfb_sweep"])
    assert meta["runs"] == 5 and meta["fields"]["duration"] == 0.6 and meta["axes"] == ["noise_snr_db", "equations"]
    every = grid.parse_grid(
        ["eps=0.05", "windows=2", "identify=false", "poles=-5:-5:-5", "model=a.xml", "prior_mass=none,1"]
    )
    types = dict(zip(schema(every, {}).names, schema(every, {}).types, strict=True))
    assert [types[f] for f in ("eps", "windows", "identify", "poles", "model", "prior_mass")] == [
        pa.float64(),
        pa.int64(),
        pa.bool_(),
        pa.string(),
        pa.string(),
        pa.float64(),
    ]


def test_the_recording_draws_each_figure_against_each_swept_field(reference):
    table, series, out = reference
    rows = table.to_pylist()
    for j, eq in enumerate(("paper", "integral")):  # against the SNR: one series per equation set, in dB
        x, median = series[f"sweep/noise_snr_db/x_err/s{j}/median"]
        np.testing.assert_array_equal(x, [20, 30])
        want = [r["median"] for r in rows if r["equations"] == eq and r["figure"] == "x_err RMS (m)"]
        np.testing.assert_array_equal(median, want)
        lx, logged = series[f"sweep_log10/noise_snr_db/x_err/s{j}/p95"]
        np.testing.assert_array_equal(logged, np.log10(series[f"sweep/noise_snr_db/x_err/s{j}/p95"][1]))
    x, _ = series["sweep/equations/x_err/s1/median"]  # against the equation set: 0 paper, 1 integral; 30 dB
    np.testing.assert_array_equal(x, [0, 1])
    layout = recording.blueprint_layout(out)
    tabs = sorted(c["name"] for c in layout["containers"].values() if c["kind"] == 4)
    assert tabs == ["equations", "noise_snr_db"]  # short: every tab shows in the row; the key is a text view
    assert cut_titles(layout) == []
    keys = {v["origin"].lstrip("/"): v["name"] for v in layout["views"].values() if v["kind"] == "TextDocument"}
    assert keys.get("sweep_key/noise_snr_db") == keys.get("sweep_key/equations") == "Axis and colours"
    texts = {}
    for chunk in RrdReader(str(out)).stream():
        batch = chunk.to_record_batch()
        if str(chunk.entity_path).startswith("/sweep_key/") and "TextDocument:text" in batch.schema.names:
            texts[str(chunk.entity_path).lstrip("/")] = batch.column("TextDocument:text").to_pylist()[-1][0]
    assert "noise_snr_db, in dB" in texts["sweep_key/noise_snr_db"]
    assert "(equations): red paper, blue integral" in texts["sweep_key/noise_snr_db"]
    assert "0 paper, 1 integral" in texts["sweep_key/equations"] and "red 20, blue 30" in texts["sweep_key/equations"]
    names = {v["name"] for v in layout["views"].values() if v.get("name")}
    assert "position estimation error x − x̂: RMS (log10 m); median line, p5 ▼, p95 ▲" in names
    assert "position estimation error x − x̂: RMS (log10 m); median dots, p5 ▼, p95 ▲" in names
    assert layout["time_panel"]["timeline"] == "swept value"


@pytest.mark.parametrize(
    "numbers, unit, places, caption",
    [
        ((0.02, 0.05, 0.1), "s", [20, 50, 100], "in ms"),
        ((0.0005, 0.001), "s", [500, 1000], "in µs"),
        ((10.0, 25.0), "dB", [10, 25], "in dB"),
        ((12.5, 20.0), "dB", [125, 200], "in 0.1 dB"),
        ((0.0, 0.001, 0.01), "", [0, 1, 10], "in 0.001"),
        ((None, 20.0), "dB", [None, 20], "in dB; none not drawn"),
        ((1, 2, 4), "", [1, 2, 4], "as it is"),
    ],
)
def test_swept_numbers_sit_on_whole_steps_named_in_the_title(numbers, unit, places, caption):
    field = recording.SweptField("eps", unit, tuple(str(n) for n in numbers), numbers)
    assert recording.sweep.positions(field) == (places, caption)


# ---- accfb-mc --scheduler: one large setting, memory bounded in N ----------------------------------


def test_a_split_monte_carlo_merges_its_blocks_as_one_process_does(dask_cluster):
    from distributed import Client

    from accfb_mujoco.simulation.montecarlo import run_monte_carlo as in_one_process
    from accfb_mujoco.sweeps.large_mc import run_split_monte_carlo

    sc = Scenario(noise_snr_db=25.0, seed=4, duration=0.6)
    here = in_one_process(sc, 7, block_runs=3)[0]  # three blocks: histograms merged, edges from the first
    with Client(dask_cluster.scheduler_address, set_as_default=False) as client:
        split = run_split_monte_carlo(engine_mod.Engine(client), sc, 7, block_runs=3)
    alone = run_split_monte_carlo(engine_mod.Engine(), sc, 7, block_runs=3)
    for name, band in here.bands.items():
        np.testing.assert_array_equal(split.bands[name], band, err_msg=name)  # the same bits as in one process
        np.testing.assert_array_equal(alone.bands[name], band, err_msg=name)
        assert split.rms_summary[name] == alone.rms_summary[name]
        median, p5, p95, mean = split.rms_summary[name]
        bound = split.config["rms_error_bound"][name]
        exact = here.rms[name]
        assert abs(median - np.median(exact)) <= bound["p50"] and abs(p95 - np.percentile(exact, 95)) <= bound["p95"]
        assert mean == pytest.approx(np.mean(exact), rel=1e-14)
    assert split.rms is None and split.config["n_runs"] == 7 and split.config["blocks_of_runs"] == 3


# ---- last: it kills a worker of the shared cluster (its nanny starts another) ---------------------


def test_a_killed_worker_changes_nothing(tmp_path, capsys, monkeypatch, reference, dask_cluster):
    from distributed import Client

    with Client(dask_cluster.scheduler_address, set_as_default=False) as client:
        pids = client.run(os.getpid)
    killed = []

    class KillOne(sweep_cli.ProgressBar):
        def __call__(self, fraction, detail=None):
            if fraction > 0 and not killed:  # after the first task, with 11 to go
                pid = pids[sorted(pids)[0]]
                os.kill(pid, signal.SIGKILL)  # what the out-of-memory killer does
                killed.append(pid)

    monkeypatch.setattr(sweep_cli, "ProgressBar", KillOne)
    code, table, _, _ = run(
        tmp_path, "killed", "--runs-per-task", "2", "--scheduler", dask_cluster.scheduler_address, capsys=capsys
    )
    assert code == 0 and killed
    assert table.equals(reference[0], check_metadata=True)  # its tasks ran again elsewhere: the same bits
    with Client(dask_cluster.scheduler_address, set_as_default=False) as client:
        assert killed[0] not in client.run(os.getpid).values()
