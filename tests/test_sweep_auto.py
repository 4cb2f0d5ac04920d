"""accfb-sweep with eps auto: a grid over max_std, and the no-estimate count that --resume keeps."""

from __future__ import annotations

import pytest
from commands import call

from accfb_mujoco.cli.sweep import sweep_main

# 6 runs at 25 dB with drops: at M = 0.9 mm no run has an estimate in the RMS window, at 1.01 mm three
# do not (tests/test_eps_auto_rms.py measures the same grid)
AUTO = ["--runs", "6", "--eps", "auto", "--drop-rate", "0.2", "--snr", "25", "--duration", "2", "--scheduler", "none"]
GRID = ["--grid", "max_std=0.0009,0.00101"]


def test_a_grid_over_max_std_needs_no_max_std_option(tmp_path, capsys):
    """--eps auto with --grid max_std=...: each setting's M replaces --max-std, as a swept field its option,
    so the table is the same with or without it (==, the printed text)."""
    code, alone, err = call(sweep_main, [*AUTO, *GRID, "--out", str(tmp_path / "a.rrd")], capsys)
    assert code == 0, err
    code, given, _ = call(sweep_main, [*AUTO, *GRID, "--max-std", "0.005", "--out", str(tmp_path / "a.rrd")], capsys)
    assert code == 0 and alone == given
    rows = [line for line in alone.splitlines() if line.startswith("| 0.0")]
    assert [r.split(" | ")[0] for r in rows] == ["| 0.0009", "| 0.00101"]


@pytest.mark.parametrize(
    "argv, line",
    [
        (GRID, "--grid max_std=... is used with --eps auto only (--eps 0.05 is a fixed eps)"),
        ([*GRID, "--eps", "0.02"], "--grid max_std=... is used with --eps auto only (--eps 0.02 is a fixed eps)"),
        (
            ["--eps", "auto", "--max-std", "0.005", "--grid", "eps=0.02,0.05"],
            "--grid eps=... sweeps a fixed eps: not with --eps auto",
        ),
        (["--eps", "auto", "--grid", "max_std=none,0.005"], "--grid max_std=none: eps='auto' needs max_std"),
        (["--eps", "auto", "--grid", "max_std=-1"], "--grid max_std=-1: max_std must be a finite length > 0 m"),
        (["--eps", "auto"], "--eps auto needs --max-std M"),  # neither the option nor an axis
    ],
)
def test_an_incoherent_max_std_or_eps_axis_is_refused_in_one_line(argv, line, tmp_path, capsys):
    code, _, err = call(sweep_main, [*argv, "--runs", "2", "--out", str(tmp_path / "x.rrd")], capsys)
    assert code == 2 and len(err) == 1 and err[0].startswith("accfb-sweep: error: ") and line in err[0], err
    assert list(tmp_path.iterdir()) == []
