"""Opening recordings in the Rerun viewer that ships with rerun-sdk."""

from __future__ import annotations

import os
import subprocess
import sys


def open_viewer(path: str | os.PathLike) -> None:
    """Open the recording in the Rerun viewer that ships with rerun-sdk, without waiting."""
    subprocess.Popen([sys.executable, "-m", "rerun", str(path)])
