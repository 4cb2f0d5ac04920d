"""The docs as a user reads them: README.md is a front page, every page's commands parse as pasted and
write distinct files, every link lands, and the pages' Python examples print what they show."""

from __future__ import annotations

import contextlib
import io
import re
import shlex
import unicodedata
from pathlib import Path

import pytest
from commands import PAGES, ROOT, call, documented_commands

from accfb_mujoco.cli import compare as compare_cli
from accfb_mujoco.cli import estimate as estimate_cli
from accfb_mujoco.cli import mc as mc_cli
from accfb_mujoco.cli import sim as sim_cli
from accfb_mujoco.cli import sweep as sweep_cli
from accfb_mujoco.simulation.plant import load_plant

README = ROOT / "README.md"
MAX_README_LINES = 250
PARSER_OF = {
    "accfb-sim": sim_cli.build_parser,
    "accfb-mc": mc_cli.mc_parser,
    "accfb-sweep": sweep_cli.sweep_parser,
    "accfb-compare": compare_cli.parser,
    "accfb-estimate": estimate_cli.build_parser,
}
COMMANDS = documented_commands()
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
NUMBER = re.compile(r"[-+]?\d+\.\d+e[-+]\d+")
ROUNDING = 1e-12  # a figure below this is rounding, whose last digits vary with the machine


def is_chain(model) -> bool:
    """Whether --model names a model that is not one cart with one accelerometer (the chains' path)."""
    return model is not None and not load_plant(model).scalar


def parsed(command: str):
    words = shlex.split(command)
    parser = PARSER_OF[words[0]]()
    return words[0], parser, parser.parse_args(words[1:])  # a bad option would exit


def written(prog: str, args) -> set[str]:
    """The files a command writes, as its help promises them."""
    out = {getattr(args, name) for name in ("out", "results", "out_csv") if getattr(args, name, None)}
    if prog == "accfb-sim" and args.out is None:
        if is_chain(args.model):
            out.add(f"{args.out_dir}/{Path(args.model).stem}.rrd")
        elif args.noise_snr is not None:
            out.add(f"{args.out_dir}/run.rrd")
        else:
            out.add(f"{args.out_dir}/<figures>")
    return out


def test_readme_is_a_front_page():
    text = README.read_text(encoding="utf-8")
    assert len(text.splitlines()) <= MAX_README_LINES
    for heading in ("## Set-up", "## Three commands", "## From Python", "## Pages"):
        assert heading in text
    assert "python3 -m venv" in text  # a system Python refuses pip install: say so
    assert [c for p, c in COMMANDS if p == "README.md"] and len([c for p, c in COMMANDS if p == "README.md"]) == 3
    linked = {Path(target.split("#")[0]).name for target in LINK.findall(text)}
    pages = {p.name for p in PAGES if p != README}
    assert pages <= linked, f"pages the README does not link: {sorted(pages - linked)}"


def test_every_command_page_has_commands():
    pages = {p for p, _ in COMMANDS}
    for page in ("simulate", "montecarlo", "sweeps", "compare", "estimate", "chains", "identification"):
        assert f"docs/{page}.md" in pages


@pytest.mark.parametrize("page, command", COMMANDS, ids=[f"{p}:{i}" for i, (p, _) in enumerate(COMMANDS)])
def test_documented_command_parses(page, command):
    prog, parser, args = parsed(command)
    if prog == "accfb-sim" and not is_chain(args.model):
        sim_cli._jobs(args, parser)  # its settings pass every check that needs no run (figures mode too)


def test_distinct_commands_write_distinct_files():
    writers: dict[str, set[str]] = {}
    for _, command in COMMANDS:
        prog, _, args = parsed(command)
        for path in written(prog, args):
            writers.setdefault(path, set()).add(command)
    shared = {path: sorted(commands) for path, commands in writers.items() if len(commands) > 1}
    assert shared == {}


def slug(heading: str) -> str:
    """GitHub's anchor of a Markdown heading: lower case, punctuation dropped, spaces to hyphens."""
    text = heading.strip().lower()
    text = "".join(ch for ch in text if ch in " -_" or unicodedata.category(ch)[0] in "LN")
    return text.replace(" ", "-")


def anchors(page: Path) -> set[str]:
    text = re.sub(r"```.*?```", "", page.read_text(encoding="utf-8"), flags=re.S)
    return {slug(h) for h in re.findall(r"^#+ (.*)$", text, flags=re.M)}


@pytest.mark.parametrize("page", PAGES, ids=[p.relative_to(ROOT).as_posix() for p in PAGES])
def test_every_link_lands(page):
    text = re.sub(r"```.*?```", "", page.read_text(encoding="utf-8"), flags=re.S)
    for target in LINK.findall(text):
        if re.match(r"[a-z]+:", target):
            continue  # a web address
        path, _, anchor = target.partition("#")
        file = (page.parent / path).resolve() if path else page
        assert file.is_file(), f"{page.name}: {target}"
        if anchor:
            assert anchor in anchors(file), f"{page.name}: {target}: no such heading"


def test_no_page_points_at_models_by_path_from_a_command():
    # a shipped model is named (--model chain2), so that the command runs from an installed wheel anywhere
    for _, command in COMMANDS:
        assert "models/" not in command, command


EXAMPLES = [  # (page, code, the output the page shows after it)
    (page, code, shown)
    for page in PAGES
    for code, shown in re.findall(r"```python\n(.*?)```\s*```\n(.*?)```", page.read_text(encoding="utf-8"), flags=re.S)
]


def test_the_readme_has_a_python_example_with_its_output():
    assert [page for page, _, _ in EXAMPLES].count(README) == 1


@pytest.mark.parametrize(
    "page, code, shown", EXAMPLES, ids=[f"{p.relative_to(ROOT).as_posix()}:{i}" for i, (p, _, _) in enumerate(EXAMPLES)]
)
def test_a_python_example_prints_what_its_page_shows(page, code, shown, tmp_path, monkeypatch):
    # the README's runs from an empty folder (an installed wheel); a page's may read the checkout's files
    monkeypatch.chdir(tmp_path if page == README else ROOT)
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        exec(compile(code, str(page), "exec"), {})
    lines, expected = printed.getvalue().splitlines(), shown.splitlines()
    assert [NUMBER.sub("#", s) for s in lines] == [NUMBER.sub("#", s) for s in expected]
    for got, want in zip(lines, expected, strict=True):
        for g, w in zip(NUMBER.findall(got), NUMBER.findall(want), strict=True):
            assert g == w or (float(w) < ROUNDING and float(g) < ROUNDING), (got, want)


def test_sim_names_the_file_of_a_noisy_run_without_out(tmp_path, capsys):
    help_text = " ".join(sim_cli.build_parser().format_help().split())
    assert "with --noise-snr or --noise-std, run.rrd in --out-dir" in help_text
    code, out, err = call(sim_cli.main, ["--noise-snr", "30", "--duration", "0.2", "--out-dir", str(tmp_path)], capsys)
    assert code == 0, err
    assert [p.name for p in tmp_path.iterdir()] == ["run.rrd"] and f"wrote {tmp_path / 'run.rrd'}" in out
