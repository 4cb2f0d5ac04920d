"""A sweep's --results lock file, tried as a tester would: the sweep empties and removes only a lock it made.

The lock is ``.NAME.lock`` beside the results file: the sweep truncates it, writes its process
id and removes it at the end. A file already there under that name that is not such a lock (a
symbolic or hard link to another file, the model itself, a FIFO, a folder) used to be emptied
and removed: a symbolic link's target, or the --model file named like the lock, lost its bytes.
"""

from __future__ import annotations

import os

import pytest

from accfb_mujoco.sweeps.results import ResultsError, lock_path, owned

MODEL_TEXT = b'<mujoco model="kept">\n  <option timestep="0.001"/>\n</mujoco>\n'


def _symlink(tmp_path, lock):
    (tmp_path / "victim.xml").write_bytes(MODEL_TEXT)
    lock.symlink_to("victim.xml")
    return tmp_path / "victim.xml", "a symbolic link"


def _hard_link(tmp_path, lock):
    (tmp_path / "victim.xml").write_bytes(MODEL_TEXT)
    os.link(tmp_path / "victim.xml", lock)
    return tmp_path / "victim.xml", "a hard link"


def _model_named_like_the_lock(tmp_path, lock):
    lock.write_bytes(MODEL_TEXT)
    return lock, "not a process id"


def _fifo(tmp_path, lock):
    os.mkfifo(lock)
    return None, "not a regular file"


def _folder(tmp_path, lock):
    lock.mkdir()
    return None, "Is a directory"


@pytest.mark.parametrize("make", [_symlink, _hard_link, _model_named_like_the_lock, _fifo, _folder])
def test_a_file_in_the_lock_files_place_is_refused_and_kept(tmp_path, make):
    results = tmp_path / "r.parquet"
    lock = lock_path(results)
    kept, why = make(tmp_path, lock)
    with pytest.raises(ResultsError, match="is not one accfb-sweep made") as info:
        with owned(results):
            pytest.fail("the sweep ran with a lock file it did not make")
    assert why in str(info.value) and "\n" not in str(info.value)
    assert os.path.lexists(lock), "the file in the lock's place was removed"
    if kept is not None:
        assert kept.read_bytes() == MODEL_TEXT


@pytest.mark.parametrize("left", [b"", b"4242\n"])
def test_a_lock_left_by_an_ended_sweep_is_taken_over_and_removed(tmp_path, left):
    results = tmp_path / "r.parquet"
    lock = lock_path(results)
    lock.write_bytes(left)  # a SIGKILLed sweep leaves its lock file (the kernel dropped the lock itself)
    with owned(results):
        assert lock.read_bytes() == f"{os.getpid()}\n".encode()
    assert not os.path.lexists(lock)


def test_a_lock_file_replaced_meanwhile_is_not_removed(tmp_path):
    results = tmp_path / "r.parquet"
    lock = lock_path(results)
    with owned(results):
        lock.unlink()
        lock.write_bytes(b"someone else's\n")  # not ours any more: left alone at the end
    assert lock.read_bytes() == b"someone else's\n"


# --resume on a results file whose cells accfb-sweep never writes. Before: empty cells in a
# statistic or in runs ended in a TypeError traceback (the summary's format); a NaN swept value,
# or a figure this version does not compute, made every setting look incomplete, so they were
# silently dropped and the file rewritten without them; a negative run count was taken as it was.
SWEEP = ["--snr", "10", "20", "--runs", "2", "--duration", "0.6", "--scheduler", "none"]


@pytest.fixture(scope="module")
def results_file(tmp_path_factory):
    from accfb_mujoco.cli import sweep as sweep_cli

    folder = tmp_path_factory.mktemp("results")
    assert sweep_cli.sweep_main([*SWEEP, "--results", str(folder / "r.parquet"), "--out", str(folder / "r.rrd")]) == 0
    return folder / "r.parquet"


def _column(table, name, values):
    import pyarrow as pa

    return table.set_column(
        table.schema.get_field_index(name), table.schema.field(name), pa.array(values, table.schema.field(name).type)
    )


DAMAGE = {
    "empty median": (lambda t: _column(t, "median", [None] * t.num_rows), "column 'median' has 14 empty cells"),
    "empty runs": (lambda t: _column(t, "runs", [None] * t.num_rows), "column 'runs' has 14 empty cells"),
    "empty swept value": (lambda t: _column(t, "noise_snr_db", [None] * t.num_rows), "'noise_snr_db' has 14 empty"),
    "NaN swept value": (lambda t: _column(t, "noise_snr_db", [float("nan")] * t.num_rows), "holds NaN in row 0"),
    "unknown figure": (lambda t: _column(t, "figure", ["bogus"] * t.num_rows), "holds figure 'bogus'"),
    "negative runs": (lambda t: _column(t, "runs", [-5] * t.num_rows), "row 0 counts -5 runs"),
    "figure as large_string": (
        lambda t: t.set_column(t.schema.get_field_index("figure"), "figure", t.column("figure").cast("large_string")),
        "column 'figure' holds large_string where accfb-sweep writes string",
    ),
}


@pytest.mark.parametrize("case", list(DAMAGE))
def test_resume_refuses_cells_accfb_sweep_never_writes_and_keeps_the_file(results_file, tmp_path, capsys, case):
    import pyarrow.parquet as pq

    from accfb_mujoco.cli import sweep as sweep_cli

    damage, message = DAMAGE[case]
    good = pq.read_table(results_file)
    path = tmp_path / "damaged.parquet"
    pq.write_table(damage(good).replace_schema_metadata(good.schema.metadata), path)
    before = path.read_bytes()
    capsys.readouterr()
    code = sweep_cli.sweep_main([*SWEEP, "--resume", "--results", str(path), "--out", str(tmp_path / "o.rrd")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and message in err[0] and "give another --results file" in err[0], err
    assert path.read_bytes() == before and not (tmp_path / "o.rrd").exists()


def test_resume_still_continues_a_file_as_accfb_sweep_writes_it(results_file, tmp_path, capsys):
    import shutil

    from accfb_mujoco.cli import sweep as sweep_cli

    path = tmp_path / "kept.parquet"
    shutil.copy(results_file, path)
    before = path.read_bytes()
    capsys.readouterr()
    code = sweep_cli.sweep_main([*SWEEP, "--resume", "--results", str(path), "--out", str(tmp_path / "o.rrd")])
    assert code == 0 and "2 settings already in" in capsys.readouterr().err
    assert path.read_bytes() == before
