"""Writing an .rrd file safely, and the logging helpers every recording uses."""

from __future__ import annotations

import json
import os
import re
import tempfile
import warnings
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

from ..interrupts import held

APP_ID = "accfb_mujoco"
TIMELINE = "time"
CONFIG_ENTITY = "config"
SUMMARY_ENTITY = "summary"


FOOTER_MAGIC = b"RRF2FOOT"  # an .rrd file whose stream was ended ends with this marker and a 4-byte version


class OutputError(OSError):
    """A recording could not be written completely; the file at its path is left as it was."""


def check_complete(path: str | os.PathLike) -> None:
    """Raise :class:`OutputError` unless ``path`` is a complete .rrd file: footer present, every chunk readable.

    Rerun's own ``rrd verify`` accepts a file cut short inside its footer, and its file sink only
    logs an error when the disk fills; so the footer is checked first, then every chunk is decoded.
    """
    with open(path, "rb") as f:
        f.seek(0, os.SEEK_END)
        size = f.tell()
        f.seek(max(0, size - 16))
        tail = f.read()
    if size < 16 or tail[-12:-4] != FOOTER_MAGIC:
        raise OutputError(f"{path}: incomplete recording ({size} bytes, no end-of-stream footer)")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # "RRD file has no footer/manifest" is a warning in Rerun
            for _ in RrdReader(str(path)).stream():
                pass
    except Exception as exc:  # Rerun raises RuntimeError or a RerunWarning for a damaged file
        raise OutputError(f"{path}: unreadable recording: {str(exc).splitlines()[0]}") from None


def _make_parents(folder: Path) -> list[Path]:
    """Create ``folder`` and its missing parents; return those created, deepest first."""
    missing = []
    while not folder.exists():
        missing.append(folder)
        folder = folder.parent
    for d in reversed(missing):
        d.mkdir()
    return missing


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view) :]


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
    path: str | os.PathLike,
    default_blueprint: rrb.Blueprint,
    log,
    application_id: str = APP_ID,
    recording_id: str | None = None,
) -> Path:
    """Create a recording at ``path`` whose contents ``log(rec)`` writes, under ``application_id``.

    ``recording_id`` (default: a fresh one) names the recording: files of the same application
    and recording id open in the viewer as one recording (accfb-control's and accfb-rig's).

    The recording is encoded in memory, written next to ``path`` under a temporary name
    (``.NAME.XXXX.rrd.part``), synced, read back and checked complete (:func:`check_complete`),
    and only then renamed over ``path``. On any failure, including a full disk and a signal
    turned into an exception, the temporary file and any folder created for it are removed, the
    old file at ``path`` is left byte for byte as it was, and :class:`OutputError` is raised
    (other exceptions propagate unchanged). Missing folders are created only here, when the write
    begins. The temporary file exists from the start, so that a concurrent writer never collides
    and an interrupted one leaves nothing.
    """
    path = Path(path)
    created: list[Path] = []
    tmp = rec = stream = None
    try:
        with held():  # what is created here is known to the clean-up, even if a signal comes
            created = _make_parents(path.parent)
            fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".rrd.part", dir=path.parent)
            # a signal inside Rerun's constructor would leave a half-built stream that complains at exit
            # a fresh recording id unless given: runs never merge in the viewer
            rec = rr.RecordingStream(application_id, recording_id=recording_id)
            stream = rec.binary_stream()  # in memory: the file I/O below is ours, so its errors raise
        try:
            umask = os.umask(0)
            os.umask(umask)
            os.fchmod(fd, 0o666 & ~umask)  # mkstemp creates 0600; give the file the usual permissions
            rec.send_blueprint(default_blueprint, make_active=False, make_default=True)
            log(rec)
            rec.flush()
            data = stream.read(flush=True) or b""
            rec.disconnect()
            data += stream.read(flush=False) or b""
            rec = stream = None
            _write_all(fd, data)
            os.fsync(fd)
        finally:
            os.close(fd)
        check_complete(tmp)
        with held():
            os.replace(tmp, path)
            tmp = None
        _sync_folder(path.parent)
    except OSError as exc:
        _clean(tmp, created, rec, stream)
        if isinstance(exc, OutputError):
            raise
        raise OutputError(f"cannot write {path}: {exc.strerror or exc}") from None
    except BaseException:
        _clean(tmp, created, rec, stream)
        raise
    return path


def _clean(tmp: str | None, created: list[Path], rec=None, stream=None) -> None:
    if stream is not None:  # drain what was encoded, or Rerun warns about dropped data on exit
        try:
            rec.flush(timeout_sec=5.0)
            stream.read(flush=False)
            rec.disconnect()
            stream.read(flush=True, flush_timeout_sec=5.0)
        except Exception:
            pass
    if tmp is not None:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
    for d in created:  # deepest first; a folder that something else filled meanwhile stays
        try:
            d.rmdir()
        except OSError:
            break


def _sync_folder(folder: Path) -> None:
    """Make the rename durable (best effort: not every file system lets a folder be opened)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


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
