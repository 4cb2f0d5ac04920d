"""accfb-sweep's results file: owned by one sweep at a time, and refused in one line when damaged."""

from __future__ import annotations

import subprocess
import sys

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from accfb_mujoco.cli import sweep as sweep_cli
from accfb_mujoco.sweeps.results import ResultsError, lock_path, owned

ARGS = ["--snr", "20", "--runs", "2", "--duration", "0.3", "--scheduler", "none"]


def test_a_results_file_has_one_owner_at_a_time(tmp_path):
    path = tmp_path / "r.parquet"
    with owned(path):
        assert lock_path(path).is_file()
        with pytest.raises(ResultsError, match=r"being written by another accfb-sweep \(process \d+\)"):
            with owned(path):
                pass
    assert not lock_path(path).exists()  # removed with the lock
    with owned(path):  # and free again
        pass


def test_a_killed_owner_leaves_no_lock_that_blocks(tmp_path):
    path = tmp_path / "r.parquet"
    code = (
        "import sys; from pathlib import Path; from accfb_mujoco.sweeps.results import owned\n"
        f"with owned(Path({str(path)!r})):\n    print('locked', flush=True); sys.stdin.readline()\n"
    )
    child = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "locked"
        with pytest.raises(ResultsError, match=f"process {child.pid}"):
            with owned(path):
                pass
        child.kill()  # SIGKILL: no finally runs, the lock file stays, the kernel drops the lock
        child.wait(timeout=30)
        assert lock_path(path).exists()
        with owned(path):
            pass
    finally:
        child.kill()
        child.wait(timeout=30)


def test_a_second_sweep_on_an_owned_file_is_refused_and_the_file_kept(tmp_path, capsys):
    results = tmp_path / "r.parquet"
    results.write_bytes(b"what the first sweep wrote")
    with owned(results):
        code = sweep_cli.sweep_main([*ARGS, "--results", str(results), "--out", str(tmp_path / "b.rrd")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "being written by another accfb-sweep" in err[0], err
    assert results.read_bytes() == b"what the first sweep wrote" and not (tmp_path / "b.rrd").exists()


@pytest.mark.parametrize("meta", [b"{not json", b"[1, 2]", b"3", b"\xff\xfe", b"[" * 100_000 + b"]" * 100_000])
def test_resume_refuses_damaged_metadata_in_one_line(tmp_path, capsys, meta):
    results = tmp_path / "r.parquet"
    table = pa.table({"x": [1.0]}).replace_schema_metadata({b"accfb_sweep": meta})
    pq.write_table(table, results)
    code = sweep_cli.sweep_main([*ARGS, "--resume", "--results", str(results), "--out", str(tmp_path / "b.rrd")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "damaged accfb_sweep metadata" in err[0], err


def test_two_names_of_one_results_file_share_one_lock(tmp_path):
    real = tmp_path / "r1.parquet"
    real.write_bytes(b"")
    alias = tmp_path / "alias.parquet"
    alias.symlink_to(real)
    with owned(real):
        with pytest.raises(ResultsError, match="being written by another accfb-sweep"):
            with owned(alias):
                pass


def test_folders_made_for_the_lock_are_removed_when_nothing_was_written(tmp_path):
    with pytest.raises(KeyboardInterrupt):
        with owned(tmp_path / "nd1" / "nd2" / "r.parquet"):
            raise KeyboardInterrupt  # a stop before the first write
    assert list(tmp_path.iterdir()) == []
    with owned(tmp_path / "kept" / "r.parquet"):
        (tmp_path / "kept" / "r.parquet").write_bytes(b"a finished setting")
    assert sorted(p.name for p in (tmp_path / "kept").iterdir()) == ["r.parquet"]
