"""MuJoCo's own warnings: one line each on stderr, counted, and never a ``MUJOCO_LOG.TXT``.

Without a handler MuJoCo appends each warning to ``MUJOCO_LOG.TXT`` in the current folder.
:func:`install` routes them through the Python bindings' hook (``mujoco.set_mju_user_warning``)
instead; :func:`count` says how many arrived, so that a run can store that number in its
configuration. The commands install it before they load a model; library users may too.

Run:  python -c "from accfb_mujoco.simulation import messages; messages.install(); print(messages.count())"
"""

from __future__ import annotations

import contextlib
import sys
import threading

import mujoco

_state = {"prog": "mujoco", "count": 0, "installed": False}
_local = threading.local()  # each thread's held warnings (a Dask worker runs tasks on several threads)


def _held() -> list | None:
    return getattr(_local, "held", None)


def _show(message: str) -> None:
    _state["count"] += 1
    text = " ".join(str(message).split())  # one line, whatever MuJoCo sent
    if _held() is not None:
        _held().append(text)
        return
    print(f"{_state['prog']}: MuJoCo warning: {text}", file=sys.stderr, flush=True)


@contextlib.contextmanager
def held():
    """Hold the warnings of a block: shown when it ends normally, dropped when it raises.

    A model that is refused gets one error line; MuJoCo's remarks while compiling it would only
    repeat it (for example "XML contains a 'NaN'" before the check that names the bad value).
    Each thread holds its own (MuJoCo calls the hook on the thread that compiles).
    """
    outer = _held()
    _local.held = []
    try:
        yield
    except BaseException:
        _local.held = outer
        raise
    texts, _local.held = _local.held, outer
    for text in texts:
        if outer is not None:
            outer.append(text)
        else:
            print(f"{_state['prog']}: MuJoCo warning: {text}", file=sys.stderr, flush=True)


def install(prog: str = "mujoco") -> None:
    """Show MuJoCo's warnings as ``PROG: MuJoCo warning: ...`` lines on stderr (idempotent)."""
    _state["prog"] = prog
    if not _state["installed"]:
        mujoco.set_mju_user_warning(_show)
        _state["installed"] = True


def count() -> int:
    """How many MuJoCo warnings this process has shown since :func:`install`."""
    return _state["count"]
