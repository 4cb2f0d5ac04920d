"""accfb-sim on the command line: help and a single run as subprocess smoke tests; one clear line for every
bad input, in-process (``main(argv)`` with capsys), and one subprocess check that the line is all a user sees."""

import os
import subprocess
import sys

import pytest

from accfb_mujoco.simulation.plant import default_model_path

CLI = [sys.executable, "-m", "accfb_mujoco.cli.sim"]


def run(args, cwd):
    return subprocess.run(CLI + args, capture_output=True, text=True, cwd=cwd)


def test_help_explains_every_option_with_units(tmp_path):
    out = run(["--help"], tmp_path)
    assert out.returncode == 0
    for option in (
        "--out",
        "--noise-snr",
        "--seed",
        "--duration",
        "--model",
        "--x0",
        "--v0",
        "--eps",
        "--t-max",
        "--law",
        "--spawn",
    ):
        assert option in out.stdout
    assert " dB" in out.stdout and " in s" in out.stdout and "m/s" in out.stdout


def test_single_run_writes_one_recording(tmp_path):
    out = run(["--out", "one.rrd", "--noise-snr", "30", "--seed", "5", "--duration", "0.5"], tmp_path)
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "one.rrd").is_file() and "RMS" in out.stdout
    assert [p.name for p in tmp_path.iterdir()] == ["one.rrd"]


def _bad_model(tmp_path, edit):
    path = tmp_path / "m.xml"
    path.write_text(edit(default_model_path().read_text()))
    return str(path)


BAD = {
    "missing-model": (lambda d: ["--model", str(d / "nope.xml")], "not found"),
    "unparsable-model": (lambda d: ["--model", _bad_model(d, lambda s: s[:200])], "cannot compile"),
    "no-accelerometer": (
        lambda d: ["--model", _bad_model(d, lambda s: s.replace("<accelerometer", "<gyro"))],
        "accelerometer",
    ),
    "no-motor": (
        lambda d: [
            "--model",
            _bad_model(d, lambda s: s.replace('<motor name="force"', '<velocity kv="1" name="force"')),
        ],
        "motor",
    ),
    "no-spring": (
        lambda d: ["--model", _bad_model(d, lambda s: s.replace('stiffness="4"', 'stiffness="0"'))],
        "unobservable",
    ),
    "eps-zero": (lambda d: ["--eps", "0"], "eps"),
    "eps-negative": (lambda d: ["--eps", "-0.1"], "eps"),
    "eps-above-tmax": (lambda d: ["--eps", "0.5", "--t-max", "0.5"], "t_max"),
    "snr-inf": (lambda d: ["--noise-snr", "inf"], "--noise-snr must be finite"),
    "snr-nan": (lambda d: ["--noise-snr", "nan"], "--noise-snr must be finite"),
    "unwritable-out": (lambda d: ["--out", "/proc/forbidden/x.rrd"], "cannot write"),
    "out-not-rrd": (lambda d: ["--out", str(d / "x.txt")], ".rrd"),
    "bad-duration": (lambda d: ["--duration", "0"], "duration"),
    "odd-control-period": (lambda d: ["--control-period", "0.0015"], "multiple"),
    "shorter-than-eps": (lambda d: ["--duration", "0.01"], "must exceed eps"),
    "negative-seed": (lambda d: ["--seed", "-1", "--noise-snr", "20"], "seed"),
    "windows-zero": (lambda d: ["--windows", "0"], "windows"),
    "drop-rate-one": (lambda d: ["--drop-rate", "1"], "drop rate"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_gets_one_clear_line(tmp_path, monkeypatch, capsys, case):
    from accfb_mujoco.cli.sim import main

    args, message = BAD[case]
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    argv = args(tmp_path)
    if "--out" not in argv:  # figures mode takes no other option: give the run a file of its own
        argv = [*argv, "--out", "x.rrd"]
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(lines) == 1 and "Traceback" not in lines[0], lines
    assert message in lines[0]
    assert os.listdir(work) == []  # nothing written, nothing half-written


def test_bad_input_in_a_subprocess_is_one_line_only(tmp_path):
    out = run(["--noise-snr", "1e308", "--out", "x.rrd"], tmp_path)
    assert out.returncode == 2 and out.stdout == ""
    assert out.stderr.count("\n") == 1 and "--noise-snr" in out.stderr and "Traceback" not in out.stderr
    assert os.listdir(tmp_path) == []


def test_progress_bar_draws_only_on_a_terminal():
    import io

    from accfb_mujoco.cli.progress import ProgressBar

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    quiet, tty = io.StringIO(), Terminal()
    for stream in (quiet, tty):
        bar = ProgressBar("run", stream=stream)
        for f in (0.0, 0.5, 1.0):
            bar(f)
        bar.close()
    assert quiet.getvalue() == ""
    assert "100%" in tty.getvalue() and tty.getvalue().endswith("\n")
