"""Numeric options, tried as a tester would: only what reads as the number it says is accepted.

Python's float() reads "1_000" as 1000 and digits of other scripts ("１", "١") as theirs: a
--memory-budget of 1_0 ran with 10 GiB, a --mass of ２ with 2 kg. Logs refuse "1_000" already;
the options now do too, in one line naming the option, exit 2.
"""

from __future__ import annotations

import argparse

import pytest

from accfb_mujoco.cli import estimate as estimate_cli
from accfb_mujoco.cli.common import finite


@pytest.mark.parametrize("text", ["1_0", "1_000.5", "1e1_0", "\uff12", "\u0662.5", "2\u00a0"])
def test_a_number_python_would_read_but_a_reader_would_not_is_refused(text):
    with pytest.raises(argparse.ArgumentTypeError, match=r"--mass must be a number in digits 0-9"):
        finite("--mass")(text)


@pytest.mark.parametrize("text, value", [("2", 2.0), ("-1.5e-3", -1.5e-3), (" 3 ", 3.0), ("+4", 4.0), ("1E2", 100.0)])
def test_plain_numbers_still_read(text, value):
    assert finite("--mass")(text) == value


@pytest.mark.parametrize("option", ["--mass", "--memory-budget", "--eps"])
def test_a_command_refuses_it_in_one_line(option, capsys, tmp_path):
    argv = ["log.csv", "--mass", "1", "--damping", "2", "--stiffness", "4", "--out-csv", str(tmp_path / "e.csv")]
    argv += [option, "1_0"]
    with pytest.raises(SystemExit) as info:
        estimate_cli.main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{option} must be a number in digits 0-9" in err
    assert not (tmp_path / "e.csv").exists()
