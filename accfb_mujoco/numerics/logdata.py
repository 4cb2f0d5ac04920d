"""Logs of acceleration and force: reading CSV and NPZ files, checking samples, writing CSV.

A log holds one row per sample. Row k holds

* ``t`` (s): the time t_k of the sample;
* ``acceleration`` (m/s^2): the acceleration read at t_k; empty or ``nan`` marks a dropped sample;
* ``force`` (N): the force applied from t_k until t_(k+1) (zero-order hold);
* optionally ``position`` (m) and ``velocity`` (m/s): the true state at t_k, to compute errors.

So the acceleration of row k was read under the force of row k - 1, and that of row 0 under zero
force; the force of the last row is never used. Time must increase, not necessarily evenly.

A chain's log (a model of several carts or accelerometers) has one acceleration column per
accelerometer, ``acceleration:<sensor>`` with the sensor's name in the model, and optionally the
truth per cart, ``position:<joint>`` and ``velocity:<joint>``; ``t`` and ``force`` as above.

A CSV file has a header line naming its columns, in any order and any case, optionally with the
unit in brackets (``t (s)``, ``acceleration [m/s^2]``; another unit is refused). Other columns are
ignored, and lines that start with ``#`` are comments. An NPZ file holds one 1-D array per column, with the
same names. Every mistake raises :class:`LogError`, a ValueError whose one-line message names the
file, the row and the column.

Everything here is numpy and the standard library.
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
import tempfile
import zipfile
import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

REQUIRED = ("t", "acceleration", "force")
TRUTH = ("position", "velocity")
UNITS = {"t": "s", "acceleration": "m/s^2", "force": "N", "position": "m", "velocity": "m/s"}


class LogError(ValueError):
    """A log that cannot be used: the message is one line naming the file, row and column."""


def check_samples(
    t: np.ndarray, acceleration: np.ndarray, force: np.ndarray, where: Callable[[str, tuple], str]
) -> None:
    """Refuse samples the estimator cannot use; raise ValueError naming the first bad entry.

    Each array has the samples along its last axis. ``where(column, index)`` names an entry in
    the message (``index`` is a numpy index into that column's array). Checks: at least two
    samples, finite increasing time, finite force, and acceleration finite or NaN (NaN is a
    dropped sample; the first sample of a run must be read).
    """
    if t.shape[-1] < 2:
        raise ValueError(f"need at least 2 samples, got {t.shape[-1]}")
    bad = np.argwhere(~np.isfinite(t))
    if bad.size:
        i = tuple(bad[0])
        raise ValueError(f"{where('t', i)}: time must be finite, got {t[i]}")
    steps = np.diff(t, axis=-1)
    bad = np.argwhere(~(steps > 0))
    if bad.size:
        i = tuple(bad[0])
        after = i[:-1] + (i[-1] + 1,)
        raise ValueError(f"{where('t', after)}: time must increase, got {t[after]:.17g} s after {t[i]:.17g} s")
    bad = np.argwhere(~np.isfinite(force))
    if bad.size:
        i = tuple(bad[0])
        raise ValueError(f"{where('force', i)}: the force must be finite, got {force[i]}")
    bad = np.argwhere(np.isinf(acceleration))
    if bad.size:
        i = tuple(bad[0])
        raise ValueError(
            f"{where('acceleration', i)}: acceleration must be finite or NaN (a dropped sample), got {acceleration[i]}"
        )
    bad = np.argwhere(np.isnan(acceleration[..., 0]))
    if len(bad):  # (with 1-D samples, one empty index)
        i = tuple(bad[0]) + (0,)
        raise ValueError(f"{where('acceleration', i)}: the first sample must be read, not dropped (NaN)")


@dataclass(frozen=True, eq=False)
class Log:
    """One run's samples, each a 1-D float array (see the module docstring for the pairing).

    ``position`` and ``velocity`` are None when the file has no such column; ``ignored`` names the
    file's other columns. A chain's log (read with ``sensors``) has ``acceleration`` (n, p) in the
    order of ``sensors``, and ``position``, ``velocity`` (n, c) in the order of ``joints``, NaN in
    the columns of the joints the file has no truth for.
    """

    t: np.ndarray
    acceleration: np.ndarray
    force: np.ndarray
    position: np.ndarray | None = None
    velocity: np.ndarray | None = None
    ignored: tuple[str, ...] = ()
    sensors: tuple[str, ...] = ()
    joints: tuple[str, ...] = ()

    def __len__(self) -> int:
        return self.t.size


def read_log(
    path: str | os.PathLike,
    max_bytes: int | None = None,
    sensors: tuple[str, ...] | None = None,
    joints: tuple[str, ...] = (),
) -> Log:
    """Read a CSV or NPZ log (told apart by content, not by name) and check it.

    Parameters
    ----------
    path : str or path-like
        The file. A zip archive is read as NPZ, any other text file as CSV.
    max_bytes : int, optional
        Memory budget in bytes for reading the log and estimating over it: a log whose cost
        (:func:`csv_bytes`, or its NPZ arrays' declared shapes) exceeds it is refused before it is
        parsed, and a pipe or device that sends more than it could hold is refused while reading.
    sensors : tuple of str, optional
        A chain's accelerometers: the log must have a column ``acceleration:<sensor>`` for each
        (instead of ``acceleration``), read in this order.
    joints : tuple of str
        A chain's joints: the optional truth columns ``position:<joint>`` and ``velocity:<joint>``.

    Returns
    -------
    Log

    Raises
    ------
    LogError
        One line naming the file, and the row and column where there is one.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> folder = pathlib.Path(tempfile.mkdtemp())
    >>> _ = (folder / "log.csv").write_text("t,acceleration,force\\n0,0.1,1\\n0.001,,1\\n0.002,0.3,0\\n")
    >>> log = read_log(folder / "log.csv")
    >>> log.acceleration            # the empty cell is a dropped sample
    array([0.1, nan, 0.3])
    >>> _ = (folder / "bad.csv").write_text("t,acceleration,force\\n0,0.1,1\\n0.001,0.2,x\\n")
    >>> try:
    ...     read_log(folder / "bad.csv")
    ... except LogError as exc:
    ...     print(str(exc).replace(str(folder), "DIR"))
    DIR/bad.csv line 3 (row 1), column 'force': not a number: 'x'
    """
    path = Path(path)
    limit = None if max_bytes is None else int(max_bytes)
    try:
        with open(path, "rb") as f:
            raw = _read_bounded(path, f, limit)  # once: the file may be a pipe (a shell's process substitution)
    except OSError as exc:
        raise LogError(f"cannot read {path}: {exc.strerror or exc}") from None
    if not raw:
        raise LogError(f"{path} is empty: expected a CSV or NPZ log with columns {', '.join(REQUIRED)}")
    scheme = _Scheme(sensors, tuple(joints))
    if raw.startswith(_ZIP_MAGIC):
        return _read_npz(path, raw, limit, scheme)
    if limit is not None and (need := csv_bytes(len(raw), max(raw.count(b"\n"), raw.count(b"\r")) + 1)) > limit:
        raise LogError(
            f"{path}: a CSV log of {_human(len(raw))} needs about {_human(need)} of memory to read and estimate, "
            f"over the budget of {_human(limit)}; split the log, or raise --memory-budget GIB if the memory is there"
        )
    return _read_csv(path, raw, scheme)


@dataclass(frozen=True)
class _Scheme:
    """The columns a log must have and may have: the slider's (``sensors`` None), or a chain's."""

    sensors: tuple[str, ...] | None = None
    joints: tuple[str, ...] = ()

    @property
    def required(self) -> tuple[str, ...]:
        if self.sensors is None:
            return REQUIRED
        return ("t", *(f"acceleration:{s}" for s in self.sensors), "force")

    @property
    def truth(self) -> tuple[str, ...]:
        if self.sensors is None:
            return TRUTH
        return tuple(f"{q}:{j}" for q in TRUTH for j in self.joints)

    def missing(self, where: str, missing: list[str], present: list[str], what: str) -> LogError:
        """The one-line error for missing required columns (or arrays), with a hint for a chain's log."""
        s = "s" if len(missing) > 1 else ""
        text = (
            f"{where}: missing {what}{s} {', '.join(repr(c) for c in missing)} "
            f"(the {'header' if what == 'column' else 'file'} has {', '.join(repr(h) for h in present) or 'none'}; "
            f"required: {', '.join(self.required)})"
        )
        if self.sensors is not None:
            text += ": one acceleration column per accelerometer of the model, named acceleration:<sensor>"
        return LogError(text)


# A zip archive's first local header (NPZ files are zip archives); a CSV header that merely starts
# with "PK" is still read as CSV.
_ZIP_MAGIC = b"PK\x03\x04"

# Memory to read a log and estimate over it. A CSV file is held as bytes and as text (2 bytes per
# byte, and room for a third while it is decoded); per row, the parsed columns, the estimates, the
# output table (its CSV text, and its recording when one is asked for) and the estimator's blocks.
# Measured peak resident memory (accfb-estimate, CSV and .rrd out): 790 B per row from 10^5 to 10^6
# rows (534 B without the recording), over a fixed 150 MB of the interpreter and its imports.
LOG_BYTES_PER_FILE_BYTE = 3
LOG_BYTES_PER_ROW = 1_000
LOG_FIXED_BYTES = 200 << 20
READ_CHUNK = 1 << 20


def csv_bytes(file_bytes: int, rows: int) -> int:
    """Peak memory in bytes to read a CSV log of ``file_bytes`` and ``rows`` rows and estimate over it (high side)."""
    return LOG_BYTES_PER_FILE_BYTE * int(file_bytes) + LOG_BYTES_PER_ROW * int(rows) + LOG_FIXED_BYTES


def _human(n: float) -> str:
    for unit, size in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20), ("kiB", 2**10)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{int(n)} B"


def _read_bounded(path: Path, f, limit: int | None) -> bytes:
    """The whole file, refusing one larger than the budget could hold before reading it.

    A regular file's size is known; a pipe or device (``/dev/zero``) is read in chunks and refused
    as soon as what it sent would not fit.
    """
    cap = None if limit is None else max(1, (limit - LOG_FIXED_BYTES) // LOG_BYTES_PER_FILE_BYTE)
    try:
        size = os.fstat(f.fileno()).st_size if os.path.isfile(path) else None
    except OSError:
        size = None
    zipped = size is not None and cap is not None and _is_zip_file(f)
    if zipped and size + LOG_FIXED_BYTES > limit:  # an NPZ is read whole before its headers are checked
        raise LogError(
            f"{path}: an NPZ log of {_human(size)} does not fit the memory budget of {_human(limit)}; "
            "split the log, or raise --memory-budget GIB if the memory is there"
        )
    if size is not None and cap is not None and size > cap and not zipped:
        raise LogError(
            f"{path}: a log of {_human(size)} needs more memory to read and estimate than the budget of "
            f"{_human(limit)}; split the log, or raise --memory-budget GIB if the memory is there"
        )
    if size is not None:
        return f.read()
    chunks, total = [], 0
    while chunk := f.read(READ_CHUNK):
        chunks.append(chunk)
        total += len(chunk)
        if cap is not None and total > cap:
            raise LogError(
                f"{path} sent more than {_human(cap)} and had not ended: over what the memory budget of "
                f"{_human(limit)} can read and estimate; split the log, or raise --memory-budget GIB"
            )
    return b"".join(chunks)


def _is_zip_file(f) -> bool:
    """Whether the open file starts as a zip archive (its size is then checked from its declared arrays)."""
    head = f.read(len(_ZIP_MAGIC))
    f.seek(0)
    return head == _ZIP_MAGIC


def _column_name(cell: str, where: str, qualified: bool = False) -> str:
    """A header cell as a column name: case is ignored, and a unit in brackets must be the SI one.

    ``"t (s)"``, ``"T [s]"`` and ``"acceleration (m/s^2)"`` are accepted; ``"t (ms)"`` is refused,
    since the values would be read in the wrong unit. Cells that name no known column are kept.
    With ``qualified`` (a chain's log), ``acceleration:<sensor>``, ``position:<joint>`` and
    ``velocity:<joint>`` are known columns too (the name after the colon as written).
    """
    m = (_QUALIFIED_CELL if qualified else _UNIT_CELL).match(cell)
    name, unit = (m.group(1), m.group(2).strip()) if m else (cell, None)
    base, colon, qualifier = name.strip().partition(":") if qualified else (name, "", "")
    key = base.strip().lower()
    if key not in UNITS:
        return cell
    if unit is not None and unit.replace(" ", "").replace("²", "^2") not in _UNIT_SPELLINGS[key]:
        raise LogError(f"{where}: column {cell!r} must be in {UNITS[key]}, not {unit}: convert it, or rename it")
    return f"{key}:{qualifier.strip()}" if colon else key


_UNIT_CELL = re.compile(r"^\s*([A-Za-z_]+)\s*[(\[]([^)\]]*)[)\]]\s*$")
_QUALIFIED_CELL = re.compile(r"^\s*([A-Za-z_]+(?:\s*:[^()\[\]]*?)?)\s*[(\[]([^)\]]*)[)\]]\s*$")
_UNIT_SPELLINGS = {
    "t": {"s"},
    "acceleration": {"m/s^2", "m/s2", "ms^-2", "m*s^-2"},
    "force": {"N"},
    "position": {"m"},
    "velocity": {"m/s", "ms^-1", "m*s^-1"},
}


def _read_csv(path: Path, raw: bytes, scheme: _Scheme) -> Log:
    if b"\0" in raw:
        raise LogError(f"{path} is neither a CSV (text) nor an NPZ (zip) file")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise LogError(f"{path} line {line}: not UTF-8 text, so neither a CSV nor an NPZ file") from None
    del raw
    old_limit = csv.field_size_limit()
    csv.field_size_limit(max(old_limit, len(text) + 1))  # a long cell (an ignored column) is still a cell
    try:
        return _parse_csv(path, text, scheme)
    except csv.Error as exc:
        raise LogError(f"{path}: not a readable CSV file: {exc}") from None
    finally:
        csv.field_size_limit(old_limit)


def _lines(text: str):
    """(line number, line) of every line that is neither blank nor a ``#`` comment, without building a list."""
    for n, s in enumerate(io.StringIO(text, newline=None), start=1):
        s = s.rstrip("\r\n")
        if s.strip() and not s.lstrip().startswith("#"):
            yield n, s


def _parse_csv(path: Path, text: str, scheme: _Scheme) -> Log:
    required, truth = scheme.required, scheme.truth
    lines = _lines(text)
    first = next(lines, None)
    if first is None:
        raise LogError(f"{path} is empty: expected a header line with columns {', '.join(required)}")
    header_line, header_text = first
    chain = scheme.sensors is not None
    header = [_column_name(h.strip(), f"{path} line {header_line}", chain) for h in next(csv.reader([header_text]))]
    if len(header) == 1 and any(sep in header_text for sep in ";\t"):
        raise LogError(f"{path} line {header_line}: columns must be separated by commas, got {header_text!r}")
    seen = set()
    for name in header:
        if name in seen:
            raise LogError(f"{path} line {header_line}: column {name!r} appears twice")
        seen.add(name)
    missing = [c for c in required if c not in seen]
    if missing:
        raise scheme.missing(f"{path} line {header_line}", missing, header, "column")
    wanted = [c for c in required + truth if c in seen]
    col = {c: header.index(c) for c in wanted}
    capacity = text.count("\n") + text.count("\r") + 1  # at least the number of data rows (CR-only lines too)
    values = {c: np.empty(capacity) for c in wanted}
    line_numbers = np.empty(capacity, dtype=np.int64)
    may_be_empty = {c for c in wanted if c.partition(":")[0] in _MAY_BE_EMPTY}  # a dropped sample, or no truth
    numbered = []  # the current line's number, read by the generator that feeds csv.reader

    def rows():
        for n, s in lines:
            numbered[:] = [n]
            yield s

    k = -1
    for k, cells in enumerate(csv.reader(rows())):
        line = numbered[0]
        line_numbers[k] = line
        if len(cells) != len(header):
            raise LogError(f"{path} line {line} (row {k}): {len(cells)} cells, the header has {len(header)}")
        for c in wanted:
            cell = cells[col[c]].strip()
            if not cell and c in may_be_empty:
                values[c][k] = math.nan
                continue
            try:
                if "_" in cell:  # float() reads "1_000" as 1000: not how a log writes a number
                    raise ValueError
                values[c][k] = float(cell)
            except ValueError:
                what = "empty" if not cell else f"not a number: {cell!r}"
                raise LogError(f"{path} line {line} (row {k}), column {c!r}: {what}") from None
    n_rows = k + 1
    if not n_rows:
        raise LogError(f"{path}: no data rows after the header")
    values = {c: a[:n_rows].copy() for c, a in values.items()}
    line_numbers = line_numbers[:n_rows]

    def where(column: str, index: tuple) -> str:
        k = int(index[-1])
        return f"{path} line {line_numbers[k]} (row {k}), column {column!r}"

    return _checked(path, values, where, tuple(h for h in header if h not in wanted), scheme)


_MAY_BE_EMPTY = ("acceleration", "position", "velocity")


def _read_npz(path: Path, raw: bytes, limit: int | None = None, scheme: _Scheme = _Scheme()) -> Log:
    try:
        declared = _npz_declared(raw)
    except (zipfile.BadZipFile, zlib.error, NotImplementedError, OSError, ValueError, EOFError, KeyError) as exc:
        raise LogError(f"{path} is neither a CSV file nor a readable NPZ file: {exc}") from None
    for name, (_, dtype) in declared.items():
        if dtype is None:
            raise LogError(f"{path}: member {name!r} is not a numpy array (.npy): an NPZ log holds arrays only")
    wanted = [c for c in scheme.required + scheme.truth if c in declared]
    # only the wanted members are loaded: each as declared (its own item size) and as float64
    rows = max((math.prod(declared[c][0]) for c in wanted), default=0)
    arrays_bytes = sum((declared[c][1].itemsize + 8) * math.prod(declared[c][0]) for c in wanted)
    need = len(raw) + arrays_bytes + LOG_BYTES_PER_ROW * rows + LOG_FIXED_BYTES
    if limit is not None and need > limit:
        sizes = ", ".join(f"{name} {declared[name][0]}" for name in wanted)
        raise LogError(
            f"{path}: its arrays ({sizes}) need about {_human(need)} of memory to read and estimate, over the "
            f"budget of {_human(limit)}; split the log, or raise --memory-budget GIB if the memory is there"
        )
    try:
        with np.load(io.BytesIO(raw), allow_pickle=False) as npz:
            arrays = {name: npz[name] for name in npz.files if name in wanted}
    except (zipfile.BadZipFile, zlib.error, NotImplementedError, OSError, ValueError, EOFError) as exc:
        raise LogError(f"{path} is neither a CSV file nor a readable NPZ file: {exc}") from None
    missing = [c for c in scheme.required if c not in arrays]
    if missing:
        raise scheme.missing(str(path), missing, list(declared), "array")
    values = {}
    for c in wanted:
        a = arrays[c]
        if a.ndim != 1:
            raise LogError(f"{path}: array {c!r} must be 1-D (one value per row), got shape {a.shape}")
        if a.dtype.kind == "m" and np.datetime_data(a.dtype)[0] == "generic":
            raise LogError(
                f"{path}: array {c!r} holds durations with no unit ({a.dtype}): give them a unit, or seconds"
            )
        if a.dtype.kind == "m":  # timedelta64: its unit is in the dtype
            if c != "t":
                raise LogError(f"{path}: array {c!r} holds durations ({a.dtype}), not {UNITS[c.partition(':')[0]]}")
            values[c] = a / np.timedelta64(1, "s")
            continue
        if a.dtype.kind not in "iuf":  # not bool: True is no acceleration
            raise LogError(f"{path}: array {c!r} must hold real numbers, got dtype {a.dtype}")
        if a.dtype.kind in "iu" and a.size and np.max(np.abs(a.astype(float))) > 2.0**53:
            raise LogError(f"{path}: array {c!r} holds integers beyond 2^53, which a float64 cannot tell apart")
        values[c] = a.astype(float)
    n = values["t"].size
    for c in wanted:
        if values[c].size != n:
            raise LogError(f"{path}: array {c!r} has {values[c].size} rows, 't' has {n}")
    if n == 0:
        raise LogError(f"{path}: the arrays are empty")

    def where(column: str, index: tuple) -> str:
        return f"{path} array {column!r}, row {int(index[-1])}"

    return _checked(path, values, where, tuple(n for n in declared if n not in wanted), scheme)


def _npz_declared(raw: bytes) -> dict[str, tuple[tuple[int, ...], np.dtype | None]]:
    """Each member's declared (shape, dtype) from its .npy header, read without loading the data.

    A member that is not a .npy file gets dtype None.
    """
    out = {}
    with zipfile.ZipFile(io.BytesIO(raw)) as archive:
        for info in archive.infolist():
            name = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
            if name in out:  # np.load would silently keep the last of the two
                raise ValueError(f"member {info.filename!r} appears twice in the archive")
            if not info.filename.endswith(".npy"):
                out[name] = ((), None)
                continue
            with archive.open(info) as f:
                version = np.lib.format.read_magic(f)
                if version == (1, 0):
                    shape, _, dtype = np.lib.format.read_array_header_1_0(f)
                elif version == (2, 0):
                    shape, _, dtype = np.lib.format.read_array_header_2_0(f)
                else:
                    raise ValueError(f"member {name!r}: .npy format version {version} is not supported")
            out[name] = (tuple(int(d) for d in shape), dtype)
    return out


def _checked(path: Path, values: dict, where, ignored: tuple[str, ...], scheme: _Scheme = _Scheme()) -> Log:
    if values["t"].size < 2:
        raise LogError(f"{path}: only one data row; the estimator needs at least 2")
    if scheme.sensors is None:
        acceleration, check_where = values["acceleration"], where
    else:  # one row per accelerometer, the samples last, as check_samples takes them
        acceleration = np.stack([values[f"acceleration:{s}"] for s in scheme.sensors])

        def check_where(column: str, index: tuple) -> str:
            if column == "acceleration":
                column = f"acceleration:{scheme.sensors[int(index[0])]}"
            return where(column, index)

    try:
        check_samples(values["t"], acceleration, values["force"], check_where)
    except ValueError as exc:
        raise LogError(str(exc)) from None
    for c in scheme.truth:
        if c in values:
            bad = np.flatnonzero(np.isinf(values[c]))
            if bad.size:
                raise LogError(f"{where(c, (bad[0],))}: must be finite, or empty where unknown")
    if scheme.sensors is None:
        return Log(
            t=values["t"],
            acceleration=values["acceleration"],
            force=values["force"],
            position=values.get("position"),
            velocity=values.get("velocity"),
            ignored=ignored,
        )

    def per_joint(q: str) -> np.ndarray | None:
        if not any(f"{q}:{j}" in values for j in scheme.joints):
            return None
        nan = np.full(values["t"].size, np.nan)
        return np.stack([values.get(f"{q}:{j}", nan) for j in scheme.joints], axis=1)

    return Log(
        t=values["t"],
        acceleration=np.ascontiguousarray(acceleration.T),
        force=values["force"],
        position=per_joint("position"),
        velocity=per_joint("velocity"),
        ignored=ignored,
        sensors=scheme.sensors,
        joints=scheme.joints,
    )


def integral_of_position(t: np.ndarray, position: np.ndarray, velocity: np.ndarray | None) -> np.ndarray:
    """int x from t_0 at every t_k, in m*s: cubic Hermite with the velocity (O(h^4)), else the trapezoid."""
    h = np.diff(t)
    pieces = 0.5 * h * (position[:-1] + position[1:])
    if velocity is not None:
        pieces = pieces + h * h / 12.0 * (velocity[:-1] - velocity[1:])
    return np.concatenate([[0.0], np.cumsum(pieces)])


def format_csv(columns: Mapping[str, np.ndarray]) -> str:
    """CSV text with a header line; NaN is an empty cell, other values in shortest round-trip form."""
    names = list(columns)
    out = io.StringIO()
    out.write(",".join(names) + "\n")
    cols = [np.asarray(columns[n], dtype=float).tolist() for n in names]
    for row in zip(*cols, strict=True):
        out.write(",".join("" if v != v else repr(v) for v in row) + "\n")
    return out.getvalue()


def write_csv_atomically(
    path: str | os.PathLike, columns: Mapping[str, np.ndarray], before_rename: Callable[[], object] | None = None
) -> Path:
    """Write ``columns`` to ``path`` as CSV (:func:`format_csv`) all at once or not at all.

    The text goes to a temporary file in the same folder, which is synced, checked complete by
    its size, and renamed over ``path`` only then; on any failure it is removed and ``path`` is
    left as it was. ``before_rename()``, if given, runs just before the rename (another output
    written in the same all-or-nothing step): if it raises, nothing is renamed.
    """
    path = Path(path)
    data = format_csv(columns).encode("utf-8")
    path.parent.mkdir(parents=True, exist_ok=True)
    # the temporary name must fit wherever the final one does: shorten the stem
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem[:100]}.", suffix=".csv.part", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        if os.path.getsize(tmp) != len(data):
            raise OSError(f"{path}: the written file is incomplete")
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the file the usual permissions
        if before_rename is not None:
            before_rename()
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path
