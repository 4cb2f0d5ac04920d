"""No command writes over one of its own inputs: the model, the log, or another output of the same run."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from commands import call, entry_main

from accfb_mujoco.model_files import model_file
from accfb_mujoco.simulation.plant import default_model_path

EXAMPLE = Path(__file__).resolve().parents[1] / "docs" / "example" / "slider_log.csv"

# (command, extra arguments, the output option, the input it names: "model" or "data")
CASES = [
    ("accfb-sim", ["--duration", "0.3"], "--out", "model"),
    ("accfb-mc", ["--runs", "2", "--duration", "0.3"], "--out", "model"),
    ("accfb-sim", ["--duration", "1.2", "--chain"], "--out", "model"),
    ("accfb-mc", ["--runs", "2", "--duration", "1.2", "--chain"], "--out", "model"),
    ("accfb-sweep", ["--snr", "20", "--runs", "2", "--duration", "0.3", "--scheduler", "none"], "--out", "model"),
    ("accfb-sweep", ["--snr", "20", "--runs", "2", "--duration", "0.3", "--scheduler", "none"], "--results", "model"),
    ("accfb-compare", ["--seeds", "2"], "--out", "model"),
    ("accfb-estimate", ["LOG"], "--out", "model"),
    ("accfb-estimate", ["LOG"], "--out-csv", "model"),
]


@pytest.mark.parametrize(("command", "extra", "option", "source"), CASES, ids=[f"{c[0]} {c[2]}" for c in CASES])
def test_an_output_naming_an_input_is_refused_and_the_input_kept(tmp_path, capsys, command, extra, option, source):
    suffix = ".parquet" if option == "--results" else ".rrd"
    model = tmp_path / f"model{suffix}"  # an MJCF file named like an output: MuJoCo reads it by content
    shutil.copy(model_file("chain2") if "--chain" in extra else default_model_path(), model)
    extra = [a for a in extra if a != "--chain"]
    before = model.read_bytes()
    if option == "--out-csv":
        model = model.rename(tmp_path / "model.csv")
    extra = [str(EXAMPLE) if a == "LOG" else a for a in extra]
    argv = [*extra, "--model", str(model), option, str(model)]
    if option == "--results":
        argv += ["--out", str(tmp_path / "other.rrd")]
    code, _, err = call(entry_main(command), argv, capsys)
    assert code == 2 and len(err) == 1 and "is the --model input" in err[0], err
    assert model.read_bytes() == before


def test_two_outputs_naming_one_file_are_refused(tmp_path, capsys):
    out = tmp_path / "same.rrd"
    code, _, err = call(
        entry_main("accfb-sweep"),
        ["--snr", "20", "--runs", "2", "--scheduler", "none", "--out", str(out), "--results", str(out)],
        capsys,
    )
    assert code == 2 and len(err) == 1, err


@pytest.mark.parametrize("command", ["accfb-mc", "accfb-compare"])
def test_a_model_not_named_xml_runs_everywhere(tmp_path, capsys, monkeypatch, command):
    """MjSpec.from_file picks its decoder by the suffix; the batched models are built from the text instead."""
    model = tmp_path / "slider.mjcf"
    shutil.copy(default_model_path(), model)
    extra = ["--runs", "2", "--duration", "0.6"] if command == "accfb-mc" else ["--seeds", "2"]
    asked = []
    if command == "accfb-compare":  # its recorded run (one copy) and its error bars' two seeds (a batch) on
        # the .mjcf, for 0.6 s; the metrics table (five fixed 2 s comparisons through the same compare()) is
        # only asked for, with the model
        from accfb_mujoco.cli import compare as compare_cli
        from accfb_mujoco.numerics.metrics import RMS_WINDOW

        monkeypatch.setattr(compare_cli, "metrics_table", lambda each, path, *a, **k: asked.append(path) or "(table)")
        short = compare_cli.scenario
        monkeypatch.setattr(compare_cli, "scenario", lambda **fields: short(duration=RMS_WINDOW[0] + 0.1, **fields))
    code, text, err = call(
        entry_main(command), [*extra, "--model", str(model), "--out", str(tmp_path / "o.rrd")], capsys
    )
    assert code == 0 and "wrote" in text and not err, err
    assert asked == ([str(model)] if command == "accfb-compare" else [])
