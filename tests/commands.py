"""The commands as the tests run them: ``main(argv)`` in-process, or the console script in a subprocess.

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
