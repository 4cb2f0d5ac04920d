"""Reading a recording back: every scalar series as numpy arrays, the configuration, the blueprint.

Run:  python -c "from accfb_mujoco.recording import load; print(sorted(load('recordings/mc.rrd').series))"
"""

from __future__ import annotations

import json
import mmap
import os
import struct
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
    _check_payloads(path)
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


# The .rrd framing (Rerun 0.41): a 12-byte file header ("RRF2", version, options), then messages,
# each a header of two little-endian u64 (kind, length) and a protobuf body; kind 0 ends the
# stream (a footer with its own CRC follows). An ArrowMsg (kind 2) holds compression (field 2:
# 1 none, 2 LZ4 block), the uncompressed size (3) and an Arrow IPC stream (5).
_FILE_HEADER = 12
_SET_STORE_INFO = 1
_ARROW_MSG = 2
_END = 0
_LZ4 = 2
_LZ4_MAX_RATIO = 255  # an LZ4 block never expands data more than this
_KINDS = (0, 1, 2, 3)  # End, SetStoreInfo, ArrowMsg, BlueprintActivationCommand: Rerun stops at another, silently


def _check_payloads(path) -> None:
    """Refuse, as a RecordingError, a file whose Arrow payloads do not decode and validate.

    Rerun decodes payloads on a thread of its own, where a damaged one (a flipped bit that makes
    a buffer's declared offset exceed its data) panics and aborts the whole process instead of
    raising; pyarrow checks every buffer against its data and raises. Only the framing is read
    here: a file cut short, or one that is not an .rrd file, is left to Rerun's reader to name.
    """
    with open(path, "rb") as f:
        if os.fstat(f.fileno()).st_size < _FILE_HEADER:
            return
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mapped:  # read where needed, not copied whole
            damage = _damage(mapped)  # returns only once no view of the mapping is left (it can then close)
    if damage is not None:
        raise RecordingError(f"{path}: a damaged Rerun recording: {damage}")


def _damage(mapped: mmap.mmap) -> str | None:
    """What is damaged in the mapped file's Arrow messages (see :func:`_check_payloads`), or None."""
    raw = memoryview(mapped)
    if raw[:4] != b"RRF2":
        return None
    offset = _FILE_HEADER
    infos, stores = [], {}  # the SetStoreInfo bodies; each Arrow message's store id, at its first message
    while offset + 16 <= len(raw):
        kind, length = struct.unpack_from("<QQ", raw, offset)
        offset += 16
        if kind not in _KINDS:  # Rerun would load the messages before it and drop the rest with a log line
            return f"the message at byte {offset - 16} has an unknown kind {kind}"
        if kind == _END or offset + length > len(raw):
            break
        if kind == _SET_STORE_INFO:
            infos.append(bytes(raw[offset : offset + length]))
        elif kind == _ARROW_MSG:
            try:
                store = _check_arrow_msg(raw[offset : offset + length])
            except (ValueError, IndexError, OSError, struct.error, pa.ArrowException) as exc:
                return f"the Arrow message at byte {offset - 16} does not decode: {' '.join(str(exc).split())}"
            stores.setdefault(store, offset - 16)
        offset += length
    for store, at in stores.items():  # a chunk of a store the file never declares: Rerun drops it silently
        if not any(store in info for info in infos):
            return f"the Arrow message at byte {at} belongs to a recording the file does not declare"
    return None


def _varint(body: memoryview, i: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        byte = body[i]
        i += 1
        value |= (byte & 0x7F) << shift
        shift += 7
        if byte < 0x80:
            return value, i
        if shift > 63:
            raise ValueError("a protobuf varint longer than 64 bits")


def _check_arrow_msg(body: memoryview) -> bytes:
    """Check an ArrowMsg's payload (raises ValueError and the like); return its store id's bytes (field 1)."""
    fields: dict[int, object] = {}
    i = 0
    while i < len(body):
        key, i = _varint(body, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            fields[number], i = _varint(body, i)
        elif wire == 2:
            size, i = _varint(body, i)
            if i + size > len(body):
                raise ValueError(f"field {number} declares {size} bytes, past the end of its message")
            fields[number], i = body[i : i + size], i + size
        else:
            raise ValueError(f"protobuf wire type {wire} is not one Rerun writes")
    payload = fields.get(5)
    if not isinstance(payload, memoryview):
        raise ValueError("no payload")
    data: object = payload
    if fields.get(2) == _LZ4:
        size = fields.get(3)
        if not isinstance(size, int) or size > _LZ4_MAX_RATIO * len(payload) + 64:
            raise ValueError(f"an uncompressed size of {size} bytes from {len(payload)} compressed")
        data = pa.Codec("lz4_raw").decompress(payload, decompressed_size=size)
    _check_ipc(pa.py_buffer(data))
    store = fields.get(1)
    return bytes(store) if isinstance(store, memoryview) else b""


def _check_ipc(data: pa.Buffer) -> None:
    """Every message's buffers inside its body, every name free of NUL, every batch valid.

    pyarrow skips what Arrow's Rust reader does not (a validity buffer where no value is null),
    and Rust's export of a schema to Python panics on a name with a NUL in it: both are checked
    here from the bytes.
    """
    source = pa.BufferReader(data)
    schema = None
    first_schema = None  # the metadata bytes of the stream's schema (its first message), once checked
    while True:
        start = source.tell()
        try:
            message = pa.ipc.read_message(source)
        except EOFError:  # the end-of-stream marker, or the end of the bytes
            break
        if message.type == "schema":
            meta = _check_schema_types(data, start)
            if start == 0:
                first_schema = meta
            schema = pa.ipc.read_schema(message)
        if message.type == "record batch":
            buffers = _ipc_buffers(data, start)
            if schema is not None:
                _check_widths(schema, buffers)
            for offset, length in buffers:
                if offset < 0 or length < 0 or offset + length > message.body.size:
                    raise ValueError(
                        f"a buffer of {length} bytes at {offset} lies outside its message's {message.body.size} bytes"
                    )
                if length and offset % 8:  # Arrow aligns buffers to 8 bytes; Rust's reader asserts it
                    raise ValueError(f"a buffer of {length} bytes at {offset}, not aligned to 8 bytes")
    with pa.ipc.open_stream(data) as stream:
        if first_schema is None or first_schema not in _NAMES_CHECKED:
            _check_names(stream.schema)
            _remember(_NAMES_CHECKED, first_schema)
        for batch in stream:
            batch.validate(full=True)


class _Flat:
    """Just enough of a flatbuffer reader for an Arrow IPC message's metadata (Arrow's Message.fbs, Schema.fbs).

    Positions are byte offsets into the metadata; struct.error (a ValueError here: see the caller)
    or IndexError for one that points outside it.
    """

    def __init__(self, data: pa.Buffer, start: int) -> None:
        raw = memoryview(data)
        continuation, size = struct.unpack_from("<Ii", raw, start)
        self.meta = (
            raw[start + 8 : start + 8 + size]
            if continuation == 0xFFFFFFFF
            else raw[start + 4 : start + 4 + continuation]
        )
        self.message = self.table(0)

    def table(self, at: int) -> int:
        """The table (or vector) that the offset stored at ``at`` points to."""
        return at + struct.unpack_from("<I", self.meta, at)[0]

    def field(self, t: int, index: int) -> int | None:
        """Where field ``index`` of table ``t`` is stored, or None if absent (its default)."""
        vtable = t - struct.unpack_from("<i", self.meta, t)[0]
        vsize = struct.unpack_from("<H", self.meta, vtable)[0]
        if 4 + 2 * index + 2 > vsize:
            return None
        rel = struct.unpack_from("<H", self.meta, vtable + 4 + 2 * index)[0]
        return t + rel if rel else None

    def scalar(self, t: int, index: int, fmt: str, default: int) -> int:
        at = self.field(t, index)
        return default if at is None else struct.unpack_from("<" + fmt, self.meta, at)[0]

    def vector(self, t: int, index: int, size: int) -> tuple[int, int]:
        """(first element's position, count) of a vector field of ``size``-byte elements; (0, 0) if absent."""
        at = self.field(t, index)
        if at is None:
            return 0, 0
        v = self.table(at)
        count = struct.unpack_from("<I", self.meta, v)[0]
        if v + 4 + size * count > len(self.meta):
            raise ValueError(f"a vector of {count} elements declared past the end of the message's metadata")
        return v + 4, count

    def header(self) -> int | None:
        """The message's header table (field 2 of Message: a Schema or a RecordBatch)."""
        at = self.field(self.message, 2)
        return None if at is None else self.table(at)


def _ipc_buffers(data: pa.Buffer, start: int) -> list[tuple[int, int]]:
    """The (offset, length) of every buffer that the record batch message at ``start`` declares.

    A RecordBatch table's field 2 is a vector of Buffer structs (two little-endian int64).
    """
    flat = _Flat(data, start)
    batch = flat.header()
    if batch is None:
        return []
    first, count = flat.vector(batch, 2, 16)
    return [struct.unpack_from("<qq", flat.meta, first + 16 * i) for i in range(count)]


# Schema.fbs's Type union: what Arrow's Rust reader panics on rather than refuses, checked before it
# reads a schema: an unknown type, a type without its table, a list without its child, and enum
# values outside their range. (type number: (field index, format, default, allowed values))
_TYPES = 26  # Null = 1 ... LargeListView = 26
_LISTS = {12, 16, 17, 21, 25, 26}  # List, FixedSizeList, Map, LargeList, ListView, LargeListView: one child
_ENUMS = {
    2: [(0, "i", 0, {8, 16, 32, 64})],  # Int.bitWidth
    3: [(0, "h", 0, {0, 1, 2})],  # FloatingPoint.precision: HALF, SINGLE, DOUBLE
    7: [(2, "i", 128, {32, 64, 128, 256})],  # Decimal.bitWidth
    8: [(0, "h", 1, {0, 1})],  # Date.unit: DAY, MILLISECOND
    10: [(0, "h", 0, {0, 1, 2, 3})],  # Timestamp.unit
    11: [(0, "h", 0, {0, 1, 2})],  # Interval.unit
    14: [(0, "h", 0, {0, 1})],  # Union.mode
    18: [(0, "h", 1, {0, 1, 2, 3})],  # Duration.unit
}
_TIME = {(0, 32), (1, 32), (2, 64), (3, 64)}  # Time (9): (unit, bitWidth) pairs that exist


# Schema messages already checked in this process, by their metadata bytes (which hold the whole schema:
# a schema message has no body): a recording repeats its few schemas in every chunk, 34,000 schema
# messages in the test suite's loads
_TYPES_CHECKED: set[bytes] = set()
_NAMES_CHECKED: set[bytes] = set()
_CHECKED_MAX = 4096


def _remember(checked: set[bytes], meta: bytes | None) -> None:
    if meta is not None:
        if len(checked) >= _CHECKED_MAX:
            checked.clear()
        checked.add(meta)


def _check_schema_types(data: pa.Buffer, start: int) -> bytes:
    """Refuse a schema message whose field types Arrow's Rust reader cannot convert (see _TYPES);
    return its metadata bytes (a schema already checked is not walked again)."""
    flat = _Flat(data, start)
    meta = bytes(flat.meta)
    if meta in _TYPES_CHECKED:
        return meta
    schema = flat.header()
    if schema is None:
        raise ValueError("a schema message without its schema")

    def fields(t: int, index: int, depth: int) -> None:
        if depth > 64:
            raise ValueError("fields nested more than 64 deep")
        first, count = flat.vector(t, index, 4)
        for i in range(count):
            check(flat.table(first + 4 * i), depth)

    def check(f: int, depth: int) -> None:
        kind = flat.scalar(f, 2, "B", 0)
        at = flat.field(f, 3)
        if not 1 <= kind <= _TYPES or at is None:
            raise ValueError(f"a field of type {kind}, which Arrow does not define, or without its parameters")
        t = flat.table(at)
        for index, fmt, default, allowed in _ENUMS.get(kind, ()):
            if (value := flat.scalar(t, index, fmt, default)) not in allowed:
                raise ValueError(f"a field of Arrow type {kind} with parameter {value}, not one of {sorted(allowed)}")
        if kind == 9 and (flat.scalar(t, 0, "h", 1), flat.scalar(t, 1, "i", 32)) not in _TIME:
            raise ValueError("a time field whose unit and bit width do not go together")
        if kind in _LISTS and flat.vector(f, 5, 4)[1] != 1:
            raise ValueError(f"a list field of Arrow type {kind} without exactly one child")
        fields(f, 5, depth + 1)

    fields(schema, 1, 0)
    _remember(_TYPES_CHECKED, meta)
    return meta


def _check_widths(schema: pa.Schema, buffers: list[tuple[int, int]]) -> None:
    """Every buffer of fixed-width values (offsets, numbers) a whole number of values long.

    Rust's reader asserts it (pyarrow only needs enough bytes). The buffers follow the schema
    depth first: a validity bitmap per field, then the type's own (Arrow's columnar format). A
    type not listed here ends the check, rather than guess its layout.
    """
    widths: list[int | None] = []  # per buffer: its value width in bytes, None for bits or bytes

    def walk(t: pa.DataType) -> bool:
        widths.append(None)  # validity
        if pa.types.is_struct(t):
            return all(walk(t.field(i).type) for i in range(t.num_fields))
        if pa.types.is_list(t) or pa.types.is_large_list(t):
            widths.append(4 if pa.types.is_list(t) else 8)
            return walk(t.value_type)
        if pa.types.is_fixed_size_list(t):
            return walk(t.value_type)
        if pa.types.is_string(t) or pa.types.is_binary(t):
            widths.extend([4, None])
            return True
        if pa.types.is_large_string(t) or pa.types.is_large_binary(t):
            widths.extend([8, None])
            return True
        if pa.types.is_boolean(t):
            widths.append(None)
            return True
        if pa.types.is_fixed_size_binary(t):
            widths.append(t.byte_width)
            return True
        if pa.types.is_primitive(t) and t.bit_width % 8 == 0:
            widths.append(t.bit_width // 8)
            return True
        return False

    for f in schema:
        if not walk(f.type):
            break
    for (offset, length), width in zip(buffers, widths, strict=False):
        if width and length % width:
            raise ValueError(f"a buffer of {length} bytes at {offset} holds values of {width} bytes")


def _check_names(schema: pa.Schema) -> None:
    def fields(fs):
        for f in fs:
            yield f
            yield from fields(f.flatten()) if pa.types.is_struct(f.type) else ()
            if pa.types.is_list(f.type) or pa.types.is_large_list(f.type) or pa.types.is_fixed_size_list(f.type):
                yield from fields([f.type.value_field])

    texts = [*(schema.metadata or {}).items()]
    for f in fields(schema):
        texts += [(f.name.encode(), b""), *(f.metadata or {}).items()]
    for key, value in texts:
        if b"\0" in key or b"\0" in value:
            raise ValueError(f"a name or metadata entry holds a NUL character: {key[:40]!r}")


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
