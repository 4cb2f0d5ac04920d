"""Output safety: a full disk, signals, empty folders, two writers, the memory budget.

The disk-full cases run on a small tmpfs mounted in a private mount namespace (``unshare -m``,
as root); they are skipped, saying why, where that is not possible. What only a process shows (a
signal, a closed stdout, the imports, two processes writing one file, a full disk) runs the console
script in a subprocess; the one-line refusals call it in-process.
"""

from __future__ import annotations

import os
import shlex
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from commands import ENV, call, entry, entry_main

from accfb_mujoco import recording
from accfb_mujoco.cli import mc as mc_cli
from accfb_mujoco.cli import sim as sim_cli
from accfb_mujoco.cli.common import UsageError, check_writable
from accfb_mujoco.recording.writer import OutputError, check_complete, save_atomically
from accfb_mujoco.simulation import budget
from accfb_mujoco.simulation.plant import default_model_path

TIMEOUT = 180  # s: a hung command fails the test instead of hanging it
RUN = ["--duration", "0.5", "--seed", "2"]


def parts(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".part"))


@pytest.fixture(scope="module")
def old_file(tmp_path_factory) -> Path:
    """A good recording that every failed write must leave untouched."""
    path = tmp_path_factory.mktemp("old") / "old.rrd"
    assert sim_cli.main(["--out", str(path), "--duration", "0.5", "--seed", "9"]) == 0
    return path


@pytest.fixture(scope="module")
def new_size(tmp_path_factory) -> int:
    """The size in bytes of the recording that ``accfb-sim --out ... RUN`` writes where there is room."""
    roomy = tmp_path_factory.mktemp("roomy") / "roomy.rrd"
    assert sim_cli.main(["--out", str(roomy), *RUN]) == 0
    return roomy.stat().st_size


# --- the writer ----------------------------------------------------------------------------------


def test_check_complete_refuses_a_file_cut_inside_its_footer(old_file, tmp_path):
    check_complete(old_file)
    data = old_file.read_bytes()
    for cut in (1, 10, len(data) // 2):
        bad = tmp_path / f"cut{cut}.rrd"
        bad.write_bytes(data[:-cut])
        with pytest.raises(OutputError):
            check_complete(bad)


def test_a_failure_inside_the_writer_keeps_the_old_file_and_leaves_nothing(old_file, tmp_path):
    out = tmp_path / "out.rrd"
    shutil.copy(old_file, out)
    seen = []

    def log(rec):
        rec.log("x", recording.writer.rr.TextDocument("begun"), static=True)
        seen.append(parts(tmp_path))  # the writer has begun: its temporary file exists
        raise RuntimeError("failed while logging")

    with pytest.raises(RuntimeError, match="failed while logging"):
        save_atomically(out, recording.mc_blueprint({}), log)
    assert seen and len(seen[0]) == 1
    assert parts(tmp_path) == [] and out.read_bytes() == old_file.read_bytes()


def test_folders_are_created_only_by_the_write_and_removed_when_it_fails(tmp_path):
    target = tmp_path / "a" / "b" / "x.rrd"
    check_writable(target)
    assert list(tmp_path.iterdir()) == []  # the check creates nothing

    def log(rec):
        assert (tmp_path / "a" / "b").is_dir()
        raise RuntimeError("failed")

    with pytest.raises(RuntimeError):
        save_atomically(target, recording.mc_blueprint({}), log)
    assert list(tmp_path.iterdir()) == []
    save_atomically(target, recording.mc_blueprint({}), lambda rec: None)
    check_complete(target)


def test_check_writable_refuses_a_name_too_long_for_the_temporary_file(tmp_path):
    limit = os.pathconf(tmp_path, "PC_NAME_MAX")
    with pytest.raises(UsageError, match="too long"):
        check_writable(tmp_path / ("n" * (limit - 8) + ".rrd"))
    assert list(tmp_path.iterdir()) == []


def test_a_failed_run_leaves_no_folder(tmp_path, capsys):
    target = tmp_path / "new" / "deep" / "x.rrd"
    code, _, err = call(entry_main("accfb-sim"), ["--out", str(target), *RUN, "--memory-budget", "1e-6"], capsys)
    assert code == 2 and "memory" in "\n".join(err)
    assert list(tmp_path.iterdir()) == []


# --- a full disk ---------------------------------------------------------------------------------


def _namespace_available() -> str | None:
    if shutil.which("unshare") is None:
        return "unshare is not installed"
    if os.geteuid() != 0:
        return "mounting a tmpfs in a private namespace needs root"
    probe = subprocess.run(["unshare", "-m", "--propagation", "private", "true"], capture_output=True)
    if probe.returncode != 0:
        return f"unshare -m is not permitted here: {probe.stderr.decode().strip()}"
    return None


FILL = """
import os, sys
folder, free = sys.argv[1], int(sys.argv[2])
st = os.statvfs(folder)
size = (st.f_bavail * st.f_frsize - free) // 4096 * 4096
with open(os.path.join(folder, "filler"), "wb") as f:
    f.write(bytes(size))
"""


@pytest.mark.parametrize("where", ["near the end", "early"])
def test_a_full_disk_fails_the_write_and_keeps_the_old_file(old_file, new_size, tmp_path, where):
    reason = _namespace_available()
    if reason:
        pytest.skip(reason)
    sim = entry("accfb-sim")
    free = new_size - 16 * 1024 if where == "near the end" else 8 * 1024
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    out = mnt / "out.rrd"
    fill = tmp_path / "fill.py"
    fill.write_text(FILL)
    script = "\n".join(
        [
            "set -e",
            f"mount -t tmpfs -o size=3000k tmpfs {mnt}",
            f"cp {old_file} {out}",
            f"{sys.executable} {fill} {mnt} {free}",
            "set +e",
            f"{shlex.join(sim)} --out {out} {shlex.join(RUN)}",
            "echo rc=$?",
            f"ls -A {mnt}",
            f"cmp {out} {old_file} && echo UNCHANGED",
        ]
    )
    done = subprocess.run(
        ["unshare", "-m", "--propagation", "private", "bash", "-c", script],
        capture_output=True,
        text=True,
        env=ENV,
        timeout=TIMEOUT,
    )
    lines = done.stdout.split()
    rc = int(next(w for w in lines if w.startswith("rc="))[3:])
    assert rc == 1, done.stdout + done.stderr
    err = [line for line in done.stderr.splitlines() if line.strip()]
    assert len(err) == 1 and "No space left on device" in err[0] and "Traceback" not in done.stderr, done.stderr
    assert "wrote" not in done.stdout
    assert sorted(w for w in lines if not w.startswith(("rc=", "UNCHANGED"))) == ["filler", "out.rrd"]
    assert "UNCHANGED" in lines  # the old file, byte for byte


# --- signals -------------------------------------------------------------------------------------


WRITE_HOOK = """
import os, signal
import accfb_mujoco.recording.writer as writer
real = writer._write_all
def write_all(fd, data):  # the signal arrives halfway through writing the temporary file
    real(fd, data[: len(data) // 2])
    os.kill(os.getpid(), signal.{name})
    real(fd, data[len(data) // 2 :])
writer._write_all = write_all
"""


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT])
def test_a_signal_during_the_write_keeps_the_old_file_and_leaves_no_part(old_file, tmp_path, sig):
    """The signal is sent by a hook inside the write itself, after half the temporary file is written:
    no sleep and no race with the clock, whatever the machine's speed."""
    out = tmp_path / "out.rrd"
    shutil.copy(old_file, out)
    wrapper = entry("accfb-sim")
    wrapper[-1] = WRITE_HOOK.format(name=signal.Signals(sig).name) + wrapper[-1].replace("; ", "\n")
    done = subprocess.run([*wrapper, "--out", str(out), *RUN], capture_output=True, text=True, env=ENV, timeout=TIMEOUT)
    assert done.returncode == 128 + sig, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and signal.Signals(sig).name in lines[0] and "Traceback" not in done.stderr, done.stderr
    assert "wrote" not in done.stdout
    assert parts(tmp_path) == [] and sorted(p.name for p in tmp_path.iterdir()) == ["out.rrd"]
    assert out.read_bytes() == old_file.read_bytes()


HOOK = """
import builtins, os, signal, sys
real = builtins.__import__
def hook(name, *args, **kwargs):
    if name == "mujoco":  # a Ctrl-C while the heavy modules are being imported
        builtins.__import__ = real
        os.kill(os.getpid(), signal.SIGINT)
    return real(name, *args, **kwargs)
builtins.__import__ = hook
"""


@pytest.mark.parametrize("command", ["accfb-sim", "accfb-mc", "accfb-sweep", "accfb-compare"])
def test_ctrl_c_during_the_imports_prints_one_line(tmp_path, command):
    wrapper = entry(command)
    wrapper[-1] = HOOK + wrapper[-1].replace("; ", "\n")
    out = subprocess.run(
        [*wrapper, "--out", str(tmp_path / "x.rrd")], capture_output=True, text=True, env=ENV, timeout=TIMEOUT
    )
    assert out.returncode == 130, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "SIGINT" in lines[0] and "Traceback" not in out.stderr, out.stderr
    assert list(tmp_path.iterdir()) == []


# --- two writers ---------------------------------------------------------------------------------


def test_two_writers_of_the_same_file_leave_one_complete_recording(tmp_path):
    out = tmp_path / "same.rrd"
    procs = [
        subprocess.Popen(
            [*entry("accfb-sim"), "--out", str(out), "--duration", "0.5", "--seed", str(seed), "--noise-snr", "30"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            env=ENV,
        )
        for seed in (3, 4)
    ]
    for proc in procs:
        proc.communicate(timeout=TIMEOUT)
        assert proc.returncode == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["same.rrd"]
    check_complete(out)
    assert recording.load(out).config["scenario"]["seed"] in (3, 4)


# --- the memory budget ---------------------------------------------------------------------------


def _model_with_timestep(tmp_path: Path, timestep: str) -> str:
    text = default_model_path().read_text()
    start = text.index('timestep="') + len('timestep="')
    path = tmp_path / "tiny_step.xml"
    path.write_text(text[:start] + timestep + text[text.index('"', start) :])
    return str(path)


@pytest.mark.parametrize(
    "command, args, hint",
    [
        ("accfb-sim", ["--duration", "1e6"], "--duration"),
        # a 1 ns timestep: 2 s is past the 1e9-step range (one line from the option check), 0.5 s is in range
        # but needs terabytes
        ("accfb-sim", ["--model", "TINY", "--duration", "0.5"], "--control-period"),
        ("accfb-mc", ["--runs", "100000", "--keep-runs"], "--runs"),
        ("accfb-mc", ["--runs", "100000", "--memory-budget", "0.01"], "--runs"),
        (
            "accfb-sweep",
            ["--runs-per-task", "1000", "--runs", "1000", "--duration", "100", "--memory-budget", "0.1"],
            "--runs-per-task",
        ),
        # --seeds 1000000000 is past the option's range (1 to 100 000), refused in one line by the option check
        ("accfb-compare", ["--seeds", "100000", "--memory-budget", "1"], "--seeds"),
    ],
)
def test_over_the_memory_budget_is_one_line_before_allocating(tmp_path, monkeypatch, capsys, command, args, hint):
    args = [_model_with_timestep(tmp_path, "1e-9") if a == "TINY" else a for a in args]
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    code, _, lines = call(entry_main(command), [*args, "--out", str(work / "x" / "y.rrd")], capsys)
    assert code == 2, lines
    assert len(lines) == 1 and "Traceback" not in lines[0], lines
    assert "memory" in lines[0] and "iB" in lines[0] and hint in lines[0] and "--memory-budget" in lines[0]
    assert list(work.iterdir()) == []


def test_the_budget_comes_from_meminfo_and_the_option():
    available = budget.available_bytes()
    assert available is not None and available > 0
    default, source = budget.budget_bytes()
    assert abs(default - budget.DEFAULT_FRACTION * available) < 0.05 * available and "available" in source
    assert budget.budget_bytes(2.0) == (2 * budget.GIB, "--memory-budget")
    with pytest.raises(budget.MemoryBudgetError):
        budget.budget_bytes(0.0)


def test_a_hundred_thousand_runs_fit_and_the_statistics_stay_bounded():
    small = budget.mc_bytes(1000, 2001, 2.0, 1e-3, block_runs=1000)
    large = budget.mc_bytes(100_000, 2001, 2.0, 1e-3, block_runs=1000)
    assert large < 1 * budget.GIB  # fits on a small machine: one block of 1000 sliders at a time
    # beyond one block only the per-run RMS and its recording grow: a few hundred bytes per run
    assert (budget.mc_bytes(200_000, 2001, 2.0, 1e-3, 1000) - large) / 100_000 < 500
    assert large < 3 * small


def test_mc_accepts_a_raised_budget():
    args = mc_cli.mc_parser().parse_args(["--memory-budget", "64"])
    assert args.memory_budget == 64.0


def test_a_closed_stdout_is_no_traceback_and_the_recording_is_complete(tmp_path):
    out = tmp_path / "x.rrd"
    proc = subprocess.Popen(
        [*entry("accfb-sim"), "--out", str(out), *RUN],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
    )
    proc.stdout.close()  # the reader went away (`accfb-sim | head -1`) before anything was printed
    stderr = proc.stderr.read()
    proc.wait(timeout=TIMEOUT)
    assert proc.returncode == 128 + signal.SIGPIPE and stderr == ""
    check_complete(out)
