"""Reading a recording back: every scalar series as numpy arrays, the configuration, the blueprint."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass

import numpy as np
import pyarrow as pa
from rerun.chunk import RrdReader

from .writer import CONFIG_ENTITY, SUMMARY_ENTITY, TIMELINE


def _index_column(batch: pa.RecordBatch) -> np.ndarray | None:
    """The "time" timeline in s, or else the first other timeline (a sequence) as it is."""
    if TIMELINE in batch.schema.names:
        return batch.column(TIMELINE).cast(pa.int64()).to_numpy() * 1e-9
    for field in batch.schema:
        if (field.metadata or {}).get(b"rerun:kind") == b"index":
            return batch.column(field.name).cast(pa.int64()).to_numpy().astype(float)
    return None


@dataclass(frozen=True)
class Recording:
    """A recording read back: ``series[path] = (t in s, values)`` and the stored ``config``."""

    series: dict[str, tuple[np.ndarray, np.ndarray]]
    config: dict
    summary: str

    def __getitem__(self, path: str) -> tuple[np.ndarray, np.ndarray]:
        return self.series[path]


def load(path: str | os.PathLike) -> Recording:
    """Read every scalar series of an .rrd file as numpy arrays, sorted by time.

    Returns a :class:`Recording`; its ``series`` is keyed by entity path without the leading
    slash (for example ``"panels/05_position_estimation_error/error"``). Series on the ``time``
    timeline come with times in s; others (``run``, ``snr_db``) with their sequence numbers.
    """
    parts: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    texts: dict[str, str] = {}
    for chunk in RrdReader(str(path)).stream():
        batch = chunk.to_record_batch()
        names = batch.schema.names
        entity = str(chunk.entity_path).lstrip("/")
        if "Scalars:scalars" in names:
            index = _index_column(batch)
            if index is None:
                continue
            values = pa.compute.list_flatten(batch.column("Scalars:scalars")).to_numpy(zero_copy_only=False)
            parts.setdefault(entity, []).append((index, values))
        elif "TextDocument:text" in names:
            texts[entity] = pa.compute.list_flatten(batch.column("TextDocument:text")).to_pylist()[-1]
    series = {}
    for entity, chunks in parts.items():
        t = np.concatenate([c[0] for c in chunks])
        values = np.concatenate([c[1] for c in chunks])
        order = np.argsort(t, kind="stable")
        series[entity] = (t[order], values[order])
    config = json.loads(texts[CONFIG_ENTITY]) if CONFIG_ENTITY in texts else {}
    return Recording(series=series, config=config, summary=texts.get(SUMMARY_ENTITY, ""))


def blueprint_layout(path: str | os.PathLike) -> dict:
    """The default blueprint stored in an .rrd file, as plain data.

    Returns ``{"views": {id: {"kind", "name", "origin"}}, "containers": {id: {"kind", "contents",
    "grid_columns"}}}``; container kinds follow Rerun's ContainerKind (4 is a grid).
    """
    reader = RrdReader(str(path))
    views: dict[str, dict] = {}
    containers: dict[str, dict] = {}

    def first(batch: pa.RecordBatch, name: str):
        if name not in batch.schema.names:
            return None
        value = batch.column(name).to_pylist()[-1]
        return value[0] if isinstance(value, list) and len(value) == 1 else value

    for store in reader.blueprints():
        for chunk in reader.stream(store=store):
            entity = str(chunk.entity_path).lstrip("/")
            batch = chunk.to_record_batch()
            if entity.startswith("view/") and entity.count("/") == 1:
                views[entity] = {
                    "kind": first(batch, "ViewBlueprint:class_identifier"),
                    "name": first(batch, "ViewBlueprint:display_name"),
                    "origin": first(batch, "ViewBlueprint:space_origin"),
                }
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
                }
    return {"views": views, "containers": containers}
