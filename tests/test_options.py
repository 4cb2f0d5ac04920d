"""The options the commands share are one definition: the same help text in every command, with units."""

from __future__ import annotations

import re

import pytest

from accfb_mujoco.cli import compare as compare_cli
from accfb_mujoco.cli import estimate as estimate_cli
from accfb_mujoco.cli import mc as mc_cli
from accfb_mujoco.cli import options
from accfb_mujoco.cli import sim as sim_cli
from accfb_mujoco.cli import sweep as sweep_cli
from accfb_mujoco.numerics.estimator import EstimatorConfig

PARSERS = {
    "accfb-sim": sim_cli.build_parser,
    "accfb-mc": mc_cli.mc_parser,
    "accfb-sweep": sweep_cli.sweep_parser,
    "accfb-compare": compare_cli.parser,
    "accfb-estimate": estimate_cli.build_parser,
}
# Options of the same name whose meaning is the command's own: what --out writes, --runs per setting
# (accfb-sweep) or in all, and --scheduler's default (none for accfb-mc, local for accfb-sweep).
OWN = {"-h", "--out", "--runs", "--scheduler"}
# ... and one command's own meaning of a shared name: on a log, --noise-std states the sensor's sigma
# that the estimates' standard deviations use; in a simulation it sets the noise it adds.
OWN_IN = {("accfb-estimate", "--noise-std")}
# The unit a help text must name, by the option's metavar.
UNITS = {
    "S": " s",
    "DB": "dB",
    "M": " m",
    "M_PER_S": "m/s",
    "M_PER_S2": "m/s^2",
    "KG": "kg",
    "N_S_PER_M": "N*s/m",
    "N_PER_M": "N/m",
    "HZ": "Hz",
    "GIB": "GiB",
}


@pytest.fixture(scope="module")
def actions():
    """{option: {command: action}} over every command's parser."""
    found: dict[str, dict] = {}
    for prog, make in PARSERS.items():
        for action in make()._actions:
            for flag in action.option_strings:
                found.setdefault(flag, {})[prog] = action
    return found


def test_every_option_two_commands_share_has_one_help_text(actions):
    shared = {flag: by for flag, by in actions.items() if len(by) > 1 and flag not in OWN}
    for flag in ("--model", "--equations", "--eps", "--t-max", "--windows", "--quadrature", "--noise-snr"):
        assert len(shared[flag]) >= 4, flag
    assert set(shared["--model"]) == set(PARSERS)
    assert set(shared["--eps"]) == {"accfb-sim", "accfb-mc", "accfb-sweep", "accfb-estimate", "accfb-compare"}
    assert set(shared["--max-std"]) == set(shared["--eps"])  # eps "auto" wherever eps is
    for flag, by in shared.items():
        texts = {prog: action.help for prog, action in by.items() if (prog, flag) not in OWN_IN}
        assert len(set(texts.values())) == 1, (flag, texts)
        if flag in options.SHARED:
            assert next(iter(texts.values())) == options.SHARED[flag][1]["help"], flag
    assert set(options.SHARED) <= set(shared)  # every shared definition is used by two commands at least


def test_every_option_with_a_unit_names_it(actions):
    for flag, by in actions.items():
        for prog, action in by.items():
            if action.metavar in UNITS:
                assert UNITS[action.metavar] in action.help, (prog, flag)


def test_the_defaults_each_command_shows(actions):
    def shown(prog: str, flag: str) -> str:
        text = " ".join(PARSERS[prog]().format_help().split())
        return re.search(re.escape(flag) + r" [A-Z_]+ (.*?) --", text).group(1)

    assert shown("accfb-sim", "--noise-snr").endswith("(default: noise-free)")
    assert shown("accfb-compare", "--noise-snr").endswith("(default: noise-free)")
    assert shown("accfb-mc", "--noise-snr").endswith("(default: 25.0)")
    assert shown("accfb-sweep", "--noise-snr").endswith("(default: 25.0)")
    for prog in ("accfb-sim", "accfb-mc", "accfb-sweep", "accfb-compare"):
        assert shown(prog, "--model").endswith(f"(default: {options.SHIPPED_MODEL})"), prog
    assert "default" not in shown("accfb-estimate", "--model")  # it needs --model or --mass, --damping, --stiffness
    recommended = EstimatorConfig.recommended()
    for prog in ("accfb-sim", "accfb-mc", "accfb-estimate"):
        by = {flag: actions[flag][prog].default for flag in options.ESTIMATOR}
        assert by == {
            "--equations": recommended.equations.name,
            "--eps": recommended.eps,
            "--t-max": recommended.t_max,
            "--windows": recommended.windows,
            "--quadrature": recommended.quadrature,
            "--max-std": recommended.max_std,  # None: the fixed eps
        }, prog


def test_the_equation_sets_are_the_same_choices_everywhere_general_where_listed(actions):
    by = {prog: tuple(a.choices) for prog, a in actions["--equations"].items()}
    assert by["accfb-sim"] == by["accfb-mc"] == by["accfb-sweep"] == ("paper", "integral", "integral-bias", "general")
    assert by["accfb-compare"] == by["accfb-estimate"] == ("paper", "integral", "integral-bias")
    assert actions["--equations"]["accfb-sweep"].nargs == "+"  # an axis of the grid there


def test_the_same_range_is_refused_in_every_command(capsys):
    for prog, argv in (("accfb-sim", []), ("accfb-mc", []), ("accfb-estimate", ["data.csv"])):
        with pytest.raises(SystemExit) as stop:
            PARSERS[prog]().parse_args([*argv, "--windows", "1001"])
        assert stop.value.code == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "--windows must be a whole number from 1 to 1000, got 1001" in err, prog


def test_a_command_cannot_change_a_shared_help_or_type():
    parser = sim_cli.build_parser()
    for changes in ({"help": "other words"}, {"type": int}, {"metavar": "SECONDS"}):
        with pytest.raises(TypeError, match="--eps"):
            options.add(parser, "--eps", **changes)


def test_the_exit_statuses_are_named_in_one_place():
    """Every command returns the EXIT_ constants of cli/common.py, never a number of its own."""
    import ast
    from pathlib import Path

    from accfb_mujoco.cli import common

    literal = []
    for path in sorted(Path(common.__file__).parent.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            value = node.value if isinstance(node, ast.Return) else None
            if isinstance(node, ast.Call) and getattr(node.func, "attr", None) in ("exit", "_exit") and node.args:
                value = node.args[0]
            if isinstance(value, ast.Constant) and isinstance(value.value, int) and not isinstance(value.value, bool):
                literal.append(f"{path.name}:{node.lineno}")
    assert literal == []
    assert (common.EXIT_DONE, common.EXIT_WRITE_FAILED, common.EXIT_USAGE) == (0, 1, 2)
    assert common.EXIT_DIVERGED == common.EXIT_SOME_FAILED == 3 and common.EXIT_CLOSED_STDOUT == 141
