"""Signals that end a command: turned into an exception, so that every clean-up runs (stdlib only).

A command ends on SIGINT (Ctrl-C), SIGTERM or SIGHUP. The first such signal raises
:class:`Interrupted` in the main thread wherever it is; :func:`accfb_mujoco.recording.save_atomically`
then removes its temporary file and keeps the old recording, and the command prints one line and
exits with 128 + the signal number. Signals arriving during that clean-up are ignored, and a few
steps that must not be cut in two (creating the temporary file and remembering its name, the
rename) run under :func:`held`, which delivers the signal when they are done. (Blocking the
signal with ``pthread_sigmask`` would not do: MuJoCo's and Rerun's threads would still take it.)
This module imports nothing heavy, so that the console scripts can install the handlers before
they import MuJoCo and Rerun (:mod:`accfb_mujoco.cli.entry`).
"""

from __future__ import annotations

import contextlib
import signal
import sys
from collections.abc import Callable, Iterator

ENDING = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name))


class Interrupted(BaseException):
    """A signal ended the command (a BaseException: no ``except Exception`` swallows it)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name


_held = 0
_pending: int | None = None
_wakers: list[Callable[[], None]] = []  # what the blocks under held() asked to be told of a signal


def _raise(signum: int, frame) -> None:
    global _pending
    for s in ENDING:  # the first signal ends the command; later ones must not interrupt its clean-up
        signal.signal(s, signal.SIG_IGN)
    if _held:
        _pending = signum
        for wake in _wakers:
            wake()
        return
    raise Interrupted(signum)


@contextlib.contextmanager
def held(wake: Callable[[], None] | None = None) -> Iterator[None]:
    """Run the block whole: an ending signal that arrives meanwhile is raised when it ends.

    ``wake``, if given, is called when such a signal arrives, to cut short a wait the block is
    in (an event loop's: its main task cancelled), so that the block ends soon and the signal is
    raised then. It runs in the signal handler: it must only ask, not wait.
    """
    global _held, _pending
    _held += 1
    if wake is not None:
        _wakers.append(wake)
    try:
        yield
    finally:
        if wake is not None:
            _wakers.remove(wake)
        _held -= 1
        if not _held and _pending is not None:
            signum, _pending = _pending, None
            raise Interrupted(signum)


def install() -> Callable[[], None]:
    """Turn the ending signals into :class:`Interrupted`; return a function that restores the old handlers.

    Outside the main thread (signals cannot be handled there) nothing is changed.
    """
    try:
        old = {s: signal.signal(s, _raise) for s in ENDING}
    except ValueError:  # not the main thread
        return lambda: None

    def restore() -> None:
        for s, handler in old.items():
            signal.signal(s, handler)

    return restore


def as_exit(prog: str, exc: BaseException) -> int:
    """Print the one line for an ending signal or Ctrl-C; return the exit status 128 + signal."""
    signum = exc.signum if isinstance(exc, Interrupted) else signal.SIGINT
    name = signal.Signals(signum).name
    print(f"{prog}: stopped by {name}; no partial recording was left behind", file=sys.stderr)
    return 128 + signum
