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
