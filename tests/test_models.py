"""The shipped models: every models/*.xml goes into the wheel, and ``--model NAME`` finds it from any folder.

``scripts/check_wheel.sh`` builds the real wheel, installs it in a fresh virtual environment and
runs every documented command from another folder; these tests check the same promises in the
checkout, fast.
"""

from __future__ import annotations

import re
from pathlib import Path, PurePosixPath

import pytest
from commands import call

from accfb_mujoco.cli import compare as compare_cli
from accfb_mujoco.cli import estimate as estimate_cli
from accfb_mujoco.cli import mc as mc_cli
from accfb_mujoco.cli import sim as sim_cli
from accfb_mujoco.cli import sweep as sweep_cli
from accfb_mujoco.model_files import default_model_file, is_name, model_file, shipped_models
from accfb_mujoco.simulation.plant import default_model_path, load_plant
from accfb_mujoco.sweeps import grid

ROOT = Path(__file__).resolve().parents[1]
SOURCES = sorted((ROOT / "models").glob("*.xml"))
EXAMPLE = ROOT / "docs" / "example" / "slider_log.csv"
PARSERS = {
    "accfb-sim": sim_cli.build_parser,
    "accfb-mc": mc_cli.mc_parser,
    "accfb-sweep": sweep_cli.sweep_parser,
    "accfb-compare": compare_cli.parser,
    "accfb-estimate": estimate_cli.build_parser,
}
MAINS = {
    "accfb-sim": sim_cli.main,
    "accfb-mc": mc_cli.mc_main,
    "accfb-sweep": sweep_cli.sweep_main,
    "accfb-compare": compare_cli.main,
    "accfb-estimate": estimate_cli.main,
}


def wheel_targets() -> dict[str, str]:
    """Where the wheel puts each file of models/: {source relative to the root: path in the wheel}."""
    text = (ROOT / "pyproject.toml").read_text()  # (tomllib is Python 3.11+; the package runs on 3.10)
    table = re.search(r"^\[tool\.hatch\.build\.targets\.wheel\.force-include\]\n(.*?)(^\[|\Z)", text, re.M | re.S)
    forced = dict(re.findall(r'^"([^"]+)" = "([^"]+)"$', table.group(1), re.M))
    targets = {}
    for source in SOURCES:
        rel = PurePosixPath(source.relative_to(ROOT).as_posix())
        for src, dst in forced.items():
            if rel == PurePosixPath(src):
                targets[str(rel)] = dst
            elif PurePosixPath(src) in rel.parents:
                targets[str(rel)] = str(PurePosixPath(dst) / rel.relative_to(src))
    return targets


def test_every_model_is_package_data():
    assert {p.stem for p in SOURCES} >= {"slider", "chain2", "chain3"}
    targets = wheel_targets()
    assert targets == {f"models/{p.name}": f"accfb_mujoco/models/{p.name}" for p in SOURCES}


def test_the_built_wheel_holds_every_model(tmp_path):
    """Builds the wheel with hatchling itself (no network), when hatchling is installed."""
    builder = pytest.importorskip("hatchling.builders.wheel")
    import zipfile

    wheel = next(iter(builder.WheelBuilder(str(ROOT)).build(directory=str(tmp_path), versions=["standard"])))
    names = set(zipfile.ZipFile(wheel).namelist())
    assert {f"accfb_mujoco/models/{p.name}" for p in SOURCES} <= names


def test_names_are_the_files_of_models(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # a folder with no models/ in it
    assert shipped_models() == {p.stem: p for p in SOURCES}
    for source in SOURCES:
        found = Path(model_file(source.stem))
        assert found.is_absolute() and found.read_bytes() == source.read_bytes()
    assert default_model_file() == default_model_path() == shipped_models()["slider"]
    assert load_plant(model_file("slider")).params == load_plant().params


@pytest.mark.parametrize("value", ["models/chain2.xml", "./chain2", "chain2.xml", "/tmp/x/slider.xml", "my_slider.xml"])
def test_paths_are_taken_as_they_are(value):
    assert not is_name(value)
    assert model_file(value) == value
    assert model_file(Path(value)) == str(Path(value))


@pytest.mark.parametrize("command", sorted(PARSERS))
def test_every_command_takes_a_name_from_another_folder(command, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    extra = ["log.csv", "--out-csv", "e.csv"] if command == "accfb-estimate" else []
    for name, path in shipped_models().items():
        args = PARSERS[command]().parse_args([*extra, "--model", name])
        assert args.model == str(path)
    assert PARSERS[command]().parse_args([*extra, "--model", "my.xml"]).model == "my.xml"
    assert "chain2, chain3, slider" in " ".join(PARSERS[command]().format_help().split())


@pytest.mark.parametrize("command", sorted(MAINS))
def test_an_unknown_name_gets_one_line_listing_the_shipped_ones(command, capsys):
    extra = [str(EXAMPLE), "--out-csv", "e.csv"] if command == "accfb-estimate" else []
    code, out, err = call(MAINS[command], [*extra, "--model", "chain9"], capsys)
    assert code == 2 and out == ""
    assert err == [
        f"{command}: error: argument --model: no shipped model named 'chain9': the shipped models are "
        f"chain2, chain3, slider; give a file path for another model (e.g. ./chain9.xml) (see {command} --help)"
    ]


def test_a_sweep_axis_takes_names():
    axes = grid.parse_grid(["model=slider,chain9"])
    with pytest.raises(grid.GridError) as info:
        grid.expand(axes, {}, None)
    assert info.value.lines == [
        "--grid model=chain9: no shipped model named 'chain9': the shipped models are chain2, chain3, slider; "
        "give a file path for another model (e.g. ./chain9.xml)"
    ]
    settings, refused = grid.expand(grid.parse_grid(["model=slider"]), {}, None)
    assert [s.model for s in settings] == [str(shipped_models()["slider"])] and refused == []
    assert [s.values for s in settings] == [("slider",)]  # the table and the tabs keep the name as typed


def test_estimate_by_name_from_another_folder_equals_by_path(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    for model, out in (("slider", "by_name.csv"), (str(default_model_path()), "by_path.csv")):
        code, _, err = call(estimate_cli.main, [str(EXAMPLE), "--model", model, "--out-csv", out], capsys)
        assert code == 0, err
    assert (tmp_path / "by_name.csv").read_bytes() == (tmp_path / "by_path.csv").read_bytes()
