"""Plumbing shared by the console scripts: one-line errors, number parsing, output checks."""

from __future__ import annotations

import argparse
import math
import os
import signal
import socket
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

from .. import interrupts as signals
from ..model_files import model_file
from ..recording.writer import OutputError
from ..simulation.budget import (  # noqa: F401  (the checks live in the library; the commands import them here)
    MemoryBudgetError,
    check_memory_compare,
    check_memory_mc,
    check_memory_sim,
    check_memory_split_mc,
    check_memory_sweep,
)
from ..simulation.plant import ModelError

# The commands' exit statuses, in one place (their --help and the docs name them from here).
EXIT_DONE = 0
EXIT_WRITE_FAILED = 1  # a recording could not be written: the old file is kept
EXIT_USAGE = 2  # a user's mistake, or a run over the memory budget: one line on stderr
EXIT_DIVERGED = 3  # accfb-sim: the closed loop diverged (the recording is written all the same)
EXIT_SOME_FAILED = 3  # accfb-sweep: settings were refused or failed (one line each); the others' results are written
EXIT_CLOSED_STDOUT = 128 + signal.SIGPIPE  # stdout was closed (``| head``); a signal N that ends a command: 128 + N


class UsageError(Exception):
    """A mistake in the user's input: reported in one line, exit status 2."""


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows each option's default, unless there is none or the help text already says it.

    A default of None is shown as the option's ``absent`` phrase when it has one (see :mod:`.options`)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        absent = getattr(action, "absent", None)
        if action.default is None and absent:
            return f"{text} (default: {absent})"
        if action.default is None or action.default is False or "default:" in text:
            return text
        return super()._get_help_string(action)


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors take one line: no usage block."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def finite(option: str) -> Callable[[str], float]:
    """An argparse type: a finite float, or a one-line error naming ``option``."""

    def parse(text: str) -> float:
        try:
            if "_" in text or not text.isascii():  # float() reads "1_000" as 1000 and "１" or "١" as 1
                raise ValueError
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{option} must be a number in digits 0-9 (no _ between them), got {text!r}"
            ) from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{option} must be finite, got {text!r}")
        return value

    return parse


def model_option(text: str) -> str:
    """An argparse type for ``--model``: a shipped model's name (``chain2``) or a file path, as a file path."""
    try:
        return model_file(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _same_file(a, b) -> bool:
    """Whether two paths name the same file: the same inode where both exist (links too), else the same real path."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.realpath(a) == os.path.realpath(b)


def check_not_inputs(outputs: dict[str, object], inputs: dict[str, object]) -> None:
    """Refuse an output that names one of the command's inputs, or the same file as another output.

    ``outputs`` and ``inputs`` map an option (``"--out"``, ``"--model"``, ``"DATA"``) to its path,
    or to None where it was not given. Nothing a command reads may be written over by it.
    """
    given_out = [(o, p) for o, p in outputs.items() if p is not None]
    for option, path in given_out:
        for source, read in inputs.items():
            if read is not None and _same_file(path, read):
                raise UsageError(f"{option} {path} is the {source} input: it would be overwritten by the output")
    for i, (option, path) in enumerate(given_out):
        for other, second in given_out[i + 1 :]:
            if _same_file(path, second):
                raise UsageError(f"{option} and {other} name the same file, {path}: give each its own")


def _existing_ancestor(folder: Path) -> Path:
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    return folder


def check_writable(path: Path, suffix: str = ".rrd", option: str = "--out") -> None:
    """Refuse an output path that cannot be written. Creates nothing: folders are made when the write begins."""
    if path.suffix != suffix:
        raise UsageError(f"{option} must name a {suffix} file, got {path}")
    if path.is_dir():
        raise UsageError(f"output path is a directory: {path}")
    base = _existing_ancestor(path.parent.absolute())
    if not base.is_dir():
        raise UsageError(f"cannot write to {path.parent}: {base} is not a folder")
    try:
        limit = os.pathconf(base, "PC_NAME_MAX")
    except (OSError, ValueError):
        limit = 255
    # the temporary file is .NAME.XXXXXXXX.rrd.part (see save_atomically): 15 characters more than NAME.rrd
    names = [*path.parent.absolute().relative_to(base).parts, path.name]
    for name in names:
        longest = len(os.fsencode(name)) + (15 if name == path.name else 0)
        if longest > limit:
            raise UsageError(
                f"file name too long for {base} ({longest} > {limit} bytes with the temporary suffix): {name}"
            )
    try:
        with tempfile.TemporaryFile(dir=base):
            pass
    except OSError as exc:
        raise UsageError(f"cannot write to {path.parent}: {exc.strerror or exc}") from None


def checked(make: Callable, *args, **kwargs):
    """``make(*args, **kwargs)``, its ValueError (a bad setting) turned into a one-line UsageError."""
    try:
        return make(*args, **kwargs)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def check_scenarios(scenarios, model) -> float:
    """Load the model and check every scenario against its timestep, before anything runs; return the timestep."""
    from ..simulation.loop import control_steps  # the loop imports MuJoCo; only the commands need it
    from ..simulation.plant import load_plant

    timestep = load_plant(model).params.timestep
    for sc in scenarios:
        checked(control_steps, sc, timestep)
    return timestep


def viewer_url(spawn: bool, address: str | None, option: str) -> str:
    """The gRPC URL of the Rerun viewer a command streams to: the one ``--spawn`` starts here, or the one
    listening at ``address`` (HOST:PORT, given as ``option``), checked to answer; a
    :class:`UsageError` (one line) otherwise."""
    from ..recording import live  # Rerun's SDK: only for a command that streams
    from ..recording.viewer import ViewerError

    try:
        url = live.spawn_viewer()[1] if spawn else live.grpc_url(address)
    except ViewerError as exc:
        raise UsageError(f"--spawn: {exc}") from None
    except ValueError as exc:
        raise UsageError(str(exc).replace("--connect", option)) from None
    if not spawn:
        try:
            live.check_viewer(url)
        except ViewerError as exc:
            raise UsageError(f"{option}: {exc}") from None
    return url


def check_connect_timeout(seconds: float) -> None:
    if not 0 < seconds <= 3600:
        raise UsageError(f"--connect-timeout must be a time in (0, 3600] s, got {seconds!r}")


def check_workers(workers: int | None) -> int:
    """The local cluster's worker count: at most the usable cores (one thread each, CPU-bound tasks)."""
    cores = len(os.sched_getaffinity(0))
    if workers is not None and workers > cores:
        raise UsageError(
            f"--workers {workers}: this process may use {cores} core{'s' if cores > 1 else ''}; each worker runs one "
            "CPU-bound task at a time, so more workers than cores only add processes and memory"
        )
    return workers or cores


def run_command(prog: str, body: Callable[[], str]) -> int:
    """Run a command's body; print what it returns.

    Exit status (the EXIT_ constants above): 0 done; 1 a recording could not be written (the old
    file is kept); 2 a user's mistake or a run over the memory budget (one line on stderr); 128 + N
    a signal N ended it (SIGINT 130, SIGTERM 143, SIGHUP 129), leaving no partial recording; 141
    stdout was closed (SIGPIPE).
    """
    restore = signals.install()
    try:
        text = body()
        print(text, flush=True)
    except BrokenPipeError:  # the reader of stdout went away (``| head``): what was written is complete
        return _closed_stdout()
    except (UsageError, ModelError, MemoryBudgetError) as exc:
        for line in str(exc).splitlines():  # one line per bad value
            print(f"{prog}: error: {line}", file=sys.stderr)
        return EXIT_USAGE
    except OutputError as exc:
        print(f"{prog}: error: {exc}; nothing was replaced", file=sys.stderr)
        return EXIT_WRITE_FAILED
    except OSError as exc:  # a path the file system refuses (too long, not a folder, ...): the user's input
        name = str(exc.filename or "")
        name = name if len(name) <= 80 else name[:40] + "…" + name[-20:]
        print(f"{prog}: error: {name + ': ' if name else ''}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_USAGE
    except MemoryError:
        print(f"{prog}: error: out of memory: fewer runs, a shorter run or fewer windows need less", file=sys.stderr)
        return EXIT_USAGE
    except (signals.Interrupted, KeyboardInterrupt) as exc:
        return signals.as_exit(prog, exc)
    finally:
        restore()
    return EXIT_DONE


def _closed_stdout() -> int:
    """Exit status 128 + SIGPIPE, quietly: stdout is redirected so that the exit's flush cannot fail again."""
    os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return EXIT_CLOSED_STDOUT


def udp_socket(option: str, host: str, port: int, *, listen: bool) -> socket.socket:
    """A UDP socket bound to (``listen``) or connected to host:port; a name that does not resolve, or an
    address that cannot be taken, is a :class:`UsageError` naming ``option``."""
    try:
        info = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
    except socket.gaierror as exc:
        raise UsageError(f"{option}: cannot resolve {host}: {exc.strerror}") from None
    sock = socket.socket(info[0], socket.SOCK_DGRAM)
    try:
        if listen:
            sock.bind(info[4])
        else:
            sock.connect(info[4])
    except OSError as exc:
        sock.close()
        what = "cannot listen on" if listen else "cannot reach"
        raise UsageError(f"{option}: {what} {host}:{port}: {exc.strerror or exc}") from None
    return sock
