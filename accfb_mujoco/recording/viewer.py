"""Opening recordings in the Rerun viewer that ships with rerun-sdk: one viewer, loopback only.

Run:  python -c "from accfb_mujoco.recording import open_viewer; open_viewer(['recordings/fig2_noise_free.rrd'])"
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterable
from pathlib import Path

BIND = "127.0.0.1"  # the viewer's gRPC server listens on loopback only, never on every interface


class ViewerError(RuntimeError):
    """The viewer cannot be opened here (no display, or the viewer does not start)."""


def viewer_command(paths: Iterable[str | os.PathLike]) -> list[str]:
    """The command that opens every recording of ``paths`` in one viewer.

    The viewer binds to loopback (``--bind 127.0.0.1``) and takes a free port if the default one
    is held (``--new``), so it never streams the recordings to whatever listens there. Paths are
    made absolute, so that a file named like an option (``--new.rrd``) or a URL stays a file.
    """
    files = [str(Path(p).absolute()) for p in paths]
    if not files:
        raise ValueError("no recording to open")
    return [sys.executable, "-m", "rerun", "--bind", BIND, "--new", *files]


def has_display() -> bool:
    """Whether a window can be opened: always on macOS and Windows, on Linux with X11 or Wayland."""
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def check_display() -> None:
    """Raise :class:`ViewerError` with one clear line where no window can be opened."""
    if not has_display():
        raise ViewerError(
            "no display to open the viewer on (neither DISPLAY nor WAYLAND_DISPLAY is set); "
            f"open the recordings elsewhere with: rerun --bind {BIND} FILE.rrd"
        )


def open_viewer(paths: Iterable[str | os.PathLike]) -> subprocess.Popen:
    """Open all the recordings in ``paths`` in one Rerun viewer, without waiting for it.

    Each recording opens with its own layout (they have distinct application ids, see
    :mod:`accfb_mujoco.recording.writer`). The viewer's own log lines are kept out of the terminal.

    Raises
    ------
    ViewerError
        Where there is no display, or the viewer cannot be started.
    """
    command = viewer_command(paths)
    check_display()
    try:
        return subprocess.Popen(
            command,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,  # a Ctrl-C meant for the command does not close the viewer
        )
    except OSError as exc:
        raise ViewerError(f"cannot start the Rerun viewer: {exc.strerror or exc}") from None
