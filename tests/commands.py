"""The commands as the tests run them: ``main(argv)`` in-process, or the console script in a subprocess;
and the commands the docs show (README.md and docs/*.md), as a user would paste them.

In-process is the default (a subprocess costs about a second of imports); the subprocess form is
kept for what only a process shows: signals, a closed stdout, the imports, the exit status itself.
"""

from __future__ import annotations

import importlib
import os
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]  # every page a user reads
COMMAND = re.compile(r"accfb-(sim|mc|sweep|compare|estimate)(\s|$)")
ENV = dict(os.environ, PYTHONPATH=str(ROOT))
# Rerun's command line (``rerun rrd verify``, ``rerun rrd merge``): ``python -m rerun`` runs the same binary
# but imports the whole SDK first, a second per call; rerun_cli ships with rerun-sdk and imports nothing.
# Not ``python -m rerun_cli``: that discards the binary's exit status (a failed verify would exit 0).
RERUN = [sys.executable, "-c", "import sys; from rerun_cli.__main__ import main; sys.exit(main())"]


def declared(command: str) -> tuple[str, str]:
    """(module, function) of the console script ``command``, as pyproject.toml declares it."""
    text = (ROOT / "pyproject.toml").read_text()
    return re.search(rf'^{command} = "([\w.]+):(\w+)"$', text, re.MULTILINE).groups()


def entry(command: str) -> list[str]:
    """The console script ``command``, run by this interpreter: the argv of a subprocess."""
    module, func = declared(command)
    return [sys.executable, "-c", f"import sys; from {module} import {func}; sys.exit({func}())"]


def entry_main(command: str):
    """The console script ``command``'s function, to call in-process with an argv."""
    module, func = declared(command)
    return getattr(importlib.import_module(module), func)


def call(main, argv, capsys):
    """(exit status, stdout, stderr lines) of ``main(argv)`` run in-process."""
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err.strip().splitlines()


def documented_commands(pages=PAGES) -> list[tuple[str, str]]:
    """(page, command) for every ``accfb-*`` command the pages show, as a user would paste it.

    A command is a line of an indented block (four spaces or a tab) or of a fenced block that starts
    with the command's name (an optional ``$ `` prompt first); a trailing ``# comment`` is dropped.
    Prose that names a command inline (```accfb-sim --spawn```) is not a command.
    """
    found = []
    for page in pages:
        name = page.relative_to(ROOT).as_posix()
        text = page.read_text(encoding="utf-8")
        fenced = re.findall(r"```[a-z]*\n(.*?)```", text, flags=re.S)
        outside = re.sub(r"```[a-z]*\n.*?```", "", text, flags=re.S)
        lines = [line for line in outside.splitlines() if line.startswith(("    ", "\t"))]
        lines += [line for block in fenced for line in block.splitlines()]
        for line in lines:
            stripped = line.strip().removeprefix("$ ")
            if COMMAND.match(stripped):
                found.append((name, re.split(r"\s+# ", stripped)[0].strip()))
    return found
