"""Plumbing shared by the console scripts: one-line errors, number parsing, output checks."""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

from ..simulation.plant import ModelError


class UsageError(Exception):
    """A mistake in the user's input: reported in one line, exit status 2."""


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows each option's default, unless there is none or the help text already says it."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if action.default is None or action.default is False or "default:" in text:
            return text
        return super()._get_help_string(action)


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors take one line: no usage block."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def finite(option: str) -> Callable[[str], float]:
    """An argparse type: a finite float, or a one-line error naming ``option``."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{option} must be a number, got {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{option} must be finite, got {text!r}")
        return value

    return parse


def check_writable(path: Path) -> None:
    """Refuse an output path that cannot be written, creating its folder if need be."""
    if path.suffix != ".rrd":
        raise UsageError(f"--out must name an .rrd file, got {path}")
    if path.is_dir():
        raise UsageError(f"output path is a directory: {path}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path.parent):
            pass
    except OSError as exc:
        raise UsageError(f"cannot write to {path.parent}: {exc.strerror or exc}") from None


def checked(make: Callable, *args, **kwargs):
    """``make(*args, **kwargs)``, its ValueError (a bad setting) turned into a one-line UsageError."""
    try:
        return make(*args, **kwargs)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def check_scenarios(scenarios, model) -> None:
    """Load the model and check every scenario against its timestep, before anything runs."""
    from ..simulation.loop import control_steps  # the loop imports MuJoCo; only the commands need it
    from ..simulation.plant import load_plant

    timestep = load_plant(model).params.timestep
    for sc in scenarios:
        checked(control_steps, sc, timestep)


def run_command(prog: str, body: Callable[[], str]) -> int:
    """Run a command's body; print what it returns. A user's mistake is one line on stderr, exit 2."""
    try:
        text = body()
        print(text, flush=True)
    except BrokenPipeError:  # the reader of stdout went away (``| head``): nothing more to say to it
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141  # 128 + SIGPIPE, as the shell reports a program a closed pipe ended
    except (UsageError, ModelError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a path the file system refuses (too long, not a folder, ...): the user's input
        name = str(exc.filename or "")
        name = name if len(name) <= 80 else name[:40] + "…" + name[-20:]
        print(f"{prog}: error: {name + ': ' if name else ''}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except MemoryError:
        print(f"{prog}: error: out of memory: fewer runs, a shorter run or fewer windows need less", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"\n{prog}: interrupted; no partial recording was left behind", file=sys.stderr)
        return 130
    return 0
