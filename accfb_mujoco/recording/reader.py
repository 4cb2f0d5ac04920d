"""Reading a recording back: every scalar series as numpy arrays, the configuration, the blueprint.

Run:  python -c "from accfb_mujoco.recording import load; print(sorted(load('recordings/mc.rrd').series))"
"""

from __future__ import annotations

import json
import os
import warnings
from dataclasses import dataclass, field

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
from rerun.chunk import RrdReader
from rerun.error_utils import RerunWarning

from .writer import CONFIG_ENTITY, SUMMARY_ENTITY, TIMELINE

SCALARS = "Scalars:scalars"
TEXT = "TextDocument:text"


class RecordingError(ValueError):
    """The file is not a recording that :func:`load` can read without guessing."""


@dataclass(frozen=True)
class Recording:
    """A recording read back: ``series[path] = (t, values)``, the stored ``config`` and ``summary``.

    ``timelines[path]`` names the timeline of each series: ``"time"`` (t in s), or a sequence
    timeline such as ``"run"`` or ``"snr_db"`` (t as its integers, as floats).
    """

    series: dict[str, tuple[np.ndarray, np.ndarray]]
    config: dict
    summary: str
    timelines: dict[str, str] = field(default_factory=dict)
    application_id: str = ""

    def __getitem__(self, path: str) -> tuple[np.ndarray, np.ndarray]:
        return self.series[path]

    def trace(self):
        """The run's arrays, as a trace for :func:`accfb_mujoco.numerics.metrics.error_figures`
        (a :class:`~accfb_mujoco.recording.figure.RecordedTrace`); RecordingError if not a run."""
        from .figure import trace_of

        try:
            return trace_of(self.series, self.config)
        except ValueError as exc:
            raise RecordingError(str(exc)) from None


def _reader(path: str | os.PathLike) -> RrdReader:
    if not os.path.isfile(path):
        raise RecordingError(f"{path}: no such file")
    try:
        with warnings.catch_warnings():
            # Rerun only warns of a file without a footer (cut short, or files joined): refuse it
            warnings.simplefilter("error", RerunWarning)
            return RrdReader(str(path))
    except (RuntimeError, ValueError, RerunWarning) as exc:
        text = " ".join(str(exc).split())
        raise RecordingError(
            f"{path}: not a complete Rerun recording (truncated, joined from several files, or another format): {text}"
        ) from None


def _store(reader: RrdReader, path, recording_id: str | None):
    stores = reader.recordings()
    if recording_id is not None:
        chosen = [s for s in stores if s.recording_id == recording_id]
        if not chosen:
            raise RecordingError(f"{path}: holds no recording with id {recording_id}")
        return chosen[0]
    if len(stores) != 1:
        listed = ", ".join(f"{s.application_id} {s.recording_id}" for s in stores) or "none"
        raise RecordingError(f"{path}: holds {len(stores)} recordings ({listed}); pass recording_id= to choose one")
    return stores[0]


def _index(batch: pa.RecordBatch, entity: str, path) -> tuple[str, np.ndarray]:
    """The chunk's timeline and its values: ``time`` (a duration, in s) if present, else its only
    other timeline (a sequence, as floats). Anything else is refused, not guessed."""
    indexes = [f for f in batch.schema if (f.metadata or {}).get(b"rerun:kind") == b"index"]
    names = [f.name for f in indexes]
    if TIMELINE in names:
        column = batch.column(TIMELINE)
        if not pa.types.is_duration(column.type):
            raise RecordingError(f"{path}: {entity}: the {TIMELINE!r} timeline holds {column.type}, not durations")
        return TIMELINE, column.cast(pa.int64()).to_numpy(zero_copy_only=False) * 1e-9
    if not names:
        raise RecordingError(f"{path}: {entity}: static scalars have no time; only series over time are read")
    if len(names) > 1:
        listed = ", ".join(names)
        raise RecordingError(
            f"{path}: {entity}: its scalars lie on several timelines ({listed}), none of them {TIMELINE!r}"
        )
    column = batch.column(names[0])
    if not pa.types.is_integer(column.type):
        raise RecordingError(f"{path}: {entity}: timeline {names[0]!r} holds {column.type}; only sequences are read")
    return names[0], column.to_numpy(zero_copy_only=False).astype(float)


def _scalars(batch: pa.RecordBatch, entity: str, path) -> tuple[np.ndarray, np.ndarray]:
    """One value per row, and which rows hold one; a row of several values is refused."""
    column = batch.column(SCALARS)
    lengths = pc.list_value_length(column).to_numpy(zero_copy_only=False)
    lengths = np.where(np.isnan(lengths.astype(float)), 0, lengths).astype(int)
    if np.any(lengths > 1):
        raise RecordingError(
            f"{path}: {entity}: holds {int(lengths.max())} scalars at one time; only one value per time is read"
        )
    values = np.full(lengths.size, np.nan)
    values[lengths == 1] = pc.list_flatten(column).to_numpy(zero_copy_only=False)
    return values, lengths == 1


def load(path: str | os.PathLike, recording_id: str | None = None) -> Recording:
    """Read every scalar series of an .rrd file as numpy arrays, sorted by time.

    Returns a :class:`Recording`; its ``series`` is keyed by entity path without the leading
    slash (for example ``"panels/05_position_estimation_error/error"``). Series on the ``time``
    timeline come with times in s; others (``run``, ``snr_db``) with their sequence numbers, and
    ``timelines`` says which. A file holding several recordings needs ``recording_id``.

    Raises
    ------
    RecordingError
        A file that is missing, damaged (Rerun's or Arrow's decoder fails, or it holds no data), cut
        short or joined from several files (a chunk id seen twice); several recordings and
        no ``recording_id``; a stored configuration that is not JSON; several scalars at one
        time; static scalars; a series on more than one timeline, or on several at once
        without ``time``.
    """
    reader = _reader(path)
    try:
        return _load(reader, path, recording_id)
    except (RuntimeError, OSError, pa.ArrowException) as exc:  # Rerun's and Arrow's decoders on a damaged file
        text = " ".join(str(exc).split())
        raise RecordingError(f"{path}: a damaged Rerun recording: {text}") from None


def _load(reader: RrdReader, path, recording_id: str | None) -> Recording:
    store = _store(reader, path, recording_id)
    parts: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    timelines: dict[str, str] = {}
    texts: dict[str, str] = {}
    seen: set[str] = set()
    for chunk in reader.stream(store=store):
        if chunk.id in seen:  # every chunk has its own id: a repeated one is a file joined to itself or a copy
            raise RecordingError(f"{path}: holds chunk {chunk.id} twice: joined from several files (cat a.rrd b.rrd)")
        seen.add(chunk.id)
        batch = chunk.to_record_batch()
        names = batch.schema.names
        entity = str(chunk.entity_path).lstrip("/")
        if SCALARS in names:
            timeline, index = _index(batch, entity, path)
            if timelines.setdefault(entity, timeline) != timeline:
                raise RecordingError(
                    f"{path}: {entity}: its scalars lie on two timelines ({timelines[entity]!r}, {timeline!r})"
                )
            values, ok = _scalars(batch, entity, path)
            parts.setdefault(entity, []).append((index[ok], values[ok]))
        elif TEXT in names:
            texts[entity] = pc.list_flatten(batch.column(TEXT)).to_pylist()[-1]
    if not seen:
        raise RecordingError(f"{path}: holds no data: a damaged recording, or one that was never finished")
    series = {}
    for entity, chunks in parts.items():
        t = np.concatenate([c[0] for c in chunks])
        values = np.concatenate([c[1] for c in chunks])
        order = np.argsort(t, kind="stable")
        series[entity] = (t[order], values[order])
    config = {}
    if CONFIG_ENTITY in texts:
        try:
            config = json.loads(texts[CONFIG_ENTITY])
        except json.JSONDecodeError as exc:
            where = f"{exc.msg}, line {exc.lineno}"
            raise RecordingError(f"{path}: the stored configuration is not JSON ({where})") from None
        except RecursionError:
            raise RecordingError(f"{path}: the stored configuration is nested too deeply to read") from None
        if not isinstance(config, dict):
            raise RecordingError(f"{path}: the stored configuration is JSON but not an object")
    return Recording(
        series=series,
        config=config,
        summary=texts.get(SUMMARY_ENTITY, ""),
        timelines=timelines,
        application_id=store.application_id,
    )


def blueprint_layout(path: str | os.PathLike) -> dict:
    """The default blueprint stored in an .rrd file, as plain data.

    Returns ``{"views": {id: {"kind", "name", "origin", "contents", "y_range", "x_range",
    "legend_visible"}},
    "containers": {id: {"kind", "contents", "grid_columns", "name", "active_tab"}}, "time_panel":
    {"timeline", "play_state"}, "application_id": str}``; container kinds follow Rerun's
    ContainerKind (1 tabs, 4 a grid), play states its PlayState (3 following). ``x_range`` is a
    time axis's fixed range in s (on the ``time`` timeline), where the blueprint sets one.
    """
    reader = _reader(path)
    try:
        return _blueprint_layout(reader)
    except (RuntimeError, OSError, pa.ArrowException) as exc:
        text = " ".join(str(exc).split())
        raise RecordingError(f"{path}: a damaged Rerun recording: {text}") from None


def _blueprint_layout(reader: RrdReader) -> dict:
    views: dict[str, dict] = {}
    containers: dict[str, dict] = {}
    panel: dict = {}
    app = ""

    def first(batch: pa.RecordBatch, name: str):
        if name not in batch.schema.names:
            return None
        value = batch.column(name).to_pylist()[-1]
        return value[0] if isinstance(value, list) and len(value) == 1 else value

    for store in reader.blueprints():
        app = store.application_id
        for chunk in reader.stream(store=store):
            entity = str(chunk.entity_path).lstrip("/")
            batch = chunk.to_record_batch()
            if entity.startswith("view/") and entity.count("/") == 1:
                views.setdefault(entity, {}).update(
                    kind=first(batch, "ViewBlueprint:class_identifier"),
                    name=first(batch, "ViewBlueprint:display_name"),
                    origin=first(batch, "ViewBlueprint:space_origin"),
                )
            elif entity.startswith("view/") and entity.endswith("/ViewContents"):
                views.setdefault(entity.split("/")[0] + "/" + entity.split("/")[1], {})["contents"] = first(
                    batch, "ViewContents:query"
                )
            elif entity.startswith("view/") and entity.endswith("/ScalarAxis"):
                views.setdefault("/".join(entity.split("/")[:2]), {})["y_range"] = first(batch, "ScalarAxis:range")
            elif (
                entity.startswith("view/")
                and entity.endswith("/TimeAxis")
                and "TimeAxis:view_range" in batch.schema.names
            ):
                span = first(batch, "TimeAxis:view_range") or {}
                ends = [span.get(k) for k in ("start", "end")]
                views.setdefault("/".join(entity.split("/")[:2]), {})["x_range"] = (
                    tuple(e * 1e-9 for e in ends) if None not in ends else None
                )
            elif entity.startswith("view/") and entity.endswith("/PlotLegend"):
                views.setdefault("/".join(entity.split("/")[:2]), {})["legend_visible"] = first(
                    batch, "PlotLegend:visible"
                )
            elif entity.startswith("container/") and entity.count("/") == 1:
                contents = (
                    batch.column("ContainerBlueprint:contents").to_pylist()[-1]
                    if ("ContainerBlueprint:contents" in batch.schema.names)
                    else []
                )
                containers[entity] = {
                    "kind": first(batch, "ContainerBlueprint:container_kind"),
                    "contents": contents,
                    "grid_columns": first(batch, "ContainerBlueprint:grid_columns"),
                    "name": first(batch, "ContainerBlueprint:display_name"),
                    "active_tab": first(batch, "ContainerBlueprint:active_tab"),
                }
            elif entity == "time_panel":
                for key in ("timeline", "play_state"):
                    if f"TimePanelBlueprint:{key}" in batch.schema.names:
                        panel[key] = first(batch, f"TimePanelBlueprint:{key}")
    return {"views": views, "containers": containers, "time_panel": panel, "application_id": app}
