"""accfb-sweep with eps auto: a grid over max_std, and the no-estimate count that --resume keeps."""

from __future__ import annotations

import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from commands import call

from accfb_mujoco.cli.sweep import sweep_main

# 6 runs at 25 dB with drops: at M = 0.9 mm no run has an estimate in the RMS window, at 1.01 mm three
# do not (tests/test_eps_auto_rms.py measures the same grid)
AUTO = ["--runs", "6", "--eps", "auto", "--drop-rate", "0.2", "--snr", "25", "--duration", "2", "--scheduler", "none"]
GRID = ["--grid", "max_std=0.0009,0.00101"]


@pytest.fixture(scope="module")
def first_setting(command_once):
    """The sweep of the setting M = 0.9 mm alone, with --results, made once per test run: (status, stdout,
    stderr lines, its results file). Each test resumes from a copy of that file."""
    argv = [*AUTO, "--max-std", "0.001", "--grid", "max_std=0.0009", "--results", "{dir}/r.parquet"]
    code, out, err, folder = command_once("sweep_auto_first", sweep_main, [*argv, "--out", "{dir}/r.rrd"])
    return code, out, err, folder / "r.parquet"


def table_of(out: str) -> str:
    """The printed table (after the "wrote ..." line)."""
    return out.split("\n\n", 1)[1]


def test_a_grid_over_max_std_needs_no_max_std_option(tmp_path, capsys):
    """--eps auto with --grid max_std=...: each setting's M replaces --max-std, as a swept field its option,
    so the table is the same with or without it (==, the printed text)."""
    code, alone, err = call(sweep_main, [*AUTO, *GRID, "--out", str(tmp_path / "a.rrd")], capsys)
    assert code == 0, err
    code, given, _ = call(sweep_main, [*AUTO, *GRID, "--max-std", "0.005", "--out", str(tmp_path / "a.rrd")], capsys)
    assert code == 0 and alone == given
    rows = [line for line in alone.splitlines() if line.startswith("| 0.0")]
    assert [r.split(" | ")[0] for r in rows] == ["| 0.0009", "| 0.00101"]


@pytest.mark.parametrize(
    "argv, line",
    [
        (GRID, "--grid max_std=... is used with --eps auto only (--eps 0.05 is a fixed eps)"),
        ([*GRID, "--eps", "0.02"], "--grid max_std=... is used with --eps auto only (--eps 0.02 is a fixed eps)"),
        (
            ["--eps", "auto", "--max-std", "0.005", "--grid", "eps=0.02,0.05"],
            "--grid eps=... sweeps a fixed eps: not with --eps auto",
        ),
        (["--eps", "auto", "--grid", "max_std=none,0.005"], "--grid max_std=none: eps='auto' needs max_std"),
        (["--eps", "auto", "--grid", "max_std=-1"], "--grid max_std=-1: max_std must be a finite length > 0 m"),
        (["--eps", "auto"], "--eps auto needs --max-std M"),  # neither the option nor an axis
    ],
)
def test_an_incoherent_max_std_or_eps_axis_is_refused_in_one_line(argv, line, tmp_path, capsys):
    code, _, err = call(sweep_main, [*argv, "--runs", "2", "--out", str(tmp_path / "x.rrd")], capsys)
    assert code == 2 and len(err) == 1 and err[0].startswith("accfb-sweep: error: ") and line in err[0], err
    assert list(tmp_path.iterdir()) == []


def test_resume_keeps_the_no_estimate_count_and_reads_an_older_file(tmp_path, capsys, first_setting, eps_auto_sweep):
    """The results file keeps each setting's runs without an estimate (its no_estimate column), so a
    resumed sweep's warning counts every setting; a file written before the column is still read, its
    settings' count unknown and said so, and written back with the column empty there."""
    results = tmp_path / "r.parquet"
    argv = [*AUTO, "--max-std", "0.001", "--results", str(results), "--out", str(tmp_path / "r.rrd")]
    code, _, err, made = first_setting  # argv with --grid max_std=0.0009
    shutil.copyfile(made, results)
    assert code == 0 and "eps auto: 6 runs in 1 setting had no estimate" in err[-1], err
    first = pq.read_table(results)
    assert first.schema.names[-2:] == ["runs", "no_estimate"] and first.column("no_estimate").to_pylist() == [6] * 7

    code, out, err = call(sweep_main, [*argv, *GRID, "--resume"], capsys)
    assert code == 0 and "1 settings already in" in err[0]
    assert len(err) == 2 and "eps auto: 9 runs in 2 settings had no estimate in the RMS window" in err[1], err
    whole = pq.read_table(results)
    assert whole.column("no_estimate").to_pylist() == [6] * 7 + [3] * 7
    code, fresh_out, _, folder = eps_auto_sweep  # argv[:-4] and GRID, run at once (made once per test run)
    fresh = folder / "r.parquet"
    assert code == 0 and table_of(fresh_out) == table_of(out)  # resumed == run at once: the printed table, every column
    for name in whole.schema.names:  # NaN where no run has a figure: equal as arrays
        np.testing.assert_array_equal(pq.read_table(fresh).column(name).to_numpy(), whole.column(name).to_numpy())

    pq.write_table(first.drop(["no_estimate"]), results)  # as an older accfb-sweep wrote it (metadata kept)
    code, out2, err = call(sweep_main, [*argv, *GRID, "--resume"], capsys)
    assert code == 0 and out2 == out, err
    assert err[1].endswith(
        "eps auto: 3 runs in 1 setting had no estimate in the RMS window (their std never at most --max-std there); "
        "each figure is over the runs that have one; 1 setting read from a results file older than this count is "
        "not counted"
    ), err
    assert pq.read_table(results).column("no_estimate").to_pylist() == [None] * 7 + [3] * 7
    code, _, err = call(sweep_main, [*argv, *GRID, "--resume"], capsys)  # the empty cells read back as unknown
    assert (
        code == 0
        and "2 settings already in" in err[0]
        and err[1].endswith("1 setting read from a results file older than this count is not counted")
    ), err


def test_resume_refuses_a_damaged_no_estimate_count_in_one_line(tmp_path, capsys, first_setting):
    results = tmp_path / "r.parquet"
    argv = [*AUTO, "--max-std", "0.001", "--grid", "max_std=0.0009", "--results", str(results)]
    argv += ["--out", str(tmp_path / "r.rrd")]
    assert first_setting[0] == 0  # argv's sweep
    shutil.copyfile(first_setting[3], results)
    table = pq.read_table(results)
    bad = table.set_column(table.schema.get_field_index("no_estimate"), "no_estimate", pa.array([7] * 7, pa.int64()))
    pq.write_table(bad.replace_schema_metadata(table.schema.metadata), results)
    code, _, err = call(sweep_main, [*argv, "--resume"], capsys)
    assert code == 2 and len(err) == 1 and "row 0 counts 7 runs without an estimate of 6" in err[0], err
