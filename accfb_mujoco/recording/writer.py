"""Writing an .rrd file safely, and the logging helpers every recording uses."""

from __future__ import annotations

import json
import os
import re
import tempfile
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

APP_ID = "accfb_mujoco"
TIMELINE = "time"
CONFIG_ENTITY = "config"
SUMMARY_ENTITY = "summary"


def app_id(kind: str, path: str | os.PathLike) -> str:
    """The application id of a recording: one per command kind and file name.

    The viewer keeps one blueprint per application id. Recordings opened together that shared
    one would share one layout and one set of fixed axis ranges (the last one loaded wins), so
    each file gets its own, file name first (the viewer's source list shows the start of it):
    ``fig3_snr25 - accfb_mujoco sim``, ``mc - accfb_mujoco mc``, ... Characters that Rerun does
    not keep in an id (``.``, ``/``, ``(``, ...) become ``_``.
    """
    stem = re.sub(r"[^A-Za-z0-9_\- ]", "_", Path(path).stem)
    return f"{stem} - {APP_ID} {kind}"


def save_atomically(
    path: str | os.PathLike, default_blueprint: rrb.Blueprint, log, application_id: str = APP_ID
) -> Path:
    """Create a recording at ``path`` whose contents ``log(rec)`` writes, under ``application_id``.

    The file is first written next to ``path`` under a temporary name and renamed when
    complete, so a failure never leaves a half-written recording behind.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".rrd.part", dir=path.parent)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the file the usual permissions
    try:
        rec = rr.RecordingStream(application_id)  # a fresh recording id: runs never merge in the viewer
        rec.save(tmp, default_blueprint=default_blueprint)
        log(rec)
        rec.flush()
        rec.disconnect()
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def log_config(rec: rr.RecordingStream, config: dict, summary: str = "") -> None:
    """Store the configuration (JSON, with versions) and a Markdown summary in the recording."""
    config = dict(config)
    config["versions"] = dict(config.get("versions", {}), rerun=rr.__version__, numpy=np.__version__)
    rec.log(CONFIG_ENTITY, rr.TextDocument(json.dumps(config, indent=2), media_type="text/plain"), static=True)
    if summary:
        rec.log(SUMMARY_ENTITY, rr.TextDocument(summary, media_type=rr.MediaType.MARKDOWN), static=True)


def log_scalars(
    rec: rr.RecordingStream, path: str, t: np.ndarray, values: np.ndarray, timeline: str = TIMELINE
) -> None:
    """One scalar series as columns; ``timeline`` "time" is a duration in s, any other a sequence."""
    if not t.size:
        return
    index = rr.TimeColumn(timeline, duration=t) if timeline == TIMELINE else rr.TimeColumn(timeline, sequence=t)
    rec.send_columns(path, indexes=[index], columns=rr.Scalars.columns(scalars=values))
