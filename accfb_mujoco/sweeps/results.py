"""The results of a sweep as a tidy Parquet table: one row per setting and figure, complete at every moment.

Columns: the swept fields (typed as the Scenario's: float64, int64, bool or string; the poles
``a:b:c`` and the model path as strings), ``figure`` (name with unit), ``median``, ``p5``, ``p95``,
``mean`` (float64), ``runs`` (int64) and ``no_estimate`` (int64: the setting's runs without an
estimate in the RMS window, with eps "auto"; the same on each of its rows, as ``runs``; empty for a
setting read from a file written before the column, whose count is unknown). A file without the
column (an older sweep's) is read, and written back with it. Rows come in the grid's order, first axis slowest. The
file's metadata (key ``accfb_sweep``, JSON) holds what every setting shares: the fields that are not
swept, the model, the runs per setting, the package's version; ``--resume`` refuses a file whose
metadata differ from the command's.

The table is rewritten whole (a temporary file next to it, synced, renamed over it) each time
settings finish, at most every :data:`WRITE_EVERY_S` seconds and at the end or at a stop, so the
file at the path is always a complete table of the settings finished so far.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import re
import stat
import tempfile
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from ..interrupts import held
from .grid import KINDS, Axis, format_value, parse_value
from .tasks import STATISTICS, known_figure
from .tasks import complete as complete_figures

META_KEY = b"accfb_sweep"
NO_ESTIMATE = "no_estimate"  # the column of a setting's runs without an estimate in the RMS window
WRITE_EVERY_S = 1.0  # a sweep of many short settings rewrites its table at most this often


class ResultsError(ValueError):
    """A results file that ``--resume`` cannot continue, or that another sweep owns; one line."""


def lock_path(path: Path) -> Path:
    """The lock file of a results file: ``.NAME.lock`` beside it."""
    return path.with_name(f".{path.name}.lock")


@contextlib.contextmanager
def owned(path: Path | None):
    """Own the results file ``path`` for the block: a second sweep on the same file is refused in one line.

    The lock is an advisory ``flock`` on :func:`lock_path`, which the kernel releases when the
    process ends however it ends (SIGKILL included), so a stale lock never blocks a later sweep. The
    lock file is removed at the end of the block; a sweep that finds the file it locked replaced or
    removed meanwhile locks the new one instead.
    """
    if path is None:
        yield
        return
    # the file itself, not a link's name: two names of one results file share one lock
    lock = lock_path(Path(os.path.realpath(path)))
    created = []  # folders made for the lock, removed again at the end if still empty
    folder = lock.parent
    while not folder.exists():
        created.append(folder)
        folder = folder.parent
    lock.parent.mkdir(parents=True, exist_ok=True)
    try:
        with _locked(path, lock):
            yield
    finally:
        for made in created:  # the deepest first
            with contextlib.suppress(OSError):
                made.rmdir()  # only if empty: the results file, once written, keeps its folder


@contextlib.contextmanager
def _locked(path: Path, lock: Path):
    while True:
        try:  # never through a symbolic link: the lock file is truncated and removed
            fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
        except OSError as exc:
            why = "a symbolic link" if lock.is_symlink() else (exc.strerror or str(exc))
            raise _not_a_lock(path, lock, why) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            owner = _owner(lock)
            raise ResultsError(
                f"--results {path} is being written by another accfb-sweep{owner}: wait for it to finish "
                "(then --resume continues its file), or give another --results file"
            ) from None
        try:
            same = os.stat(lock).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)  # the file was removed by its previous owner after we opened it: lock the new one
    try:
        _check_lock_file(path, lock, fd)
    except BaseException:
        os.close(fd)
        raise
    try:
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        yield
    finally:
        with contextlib.suppress(OSError):
            if os.stat(lock, follow_symlinks=False).st_ino == os.fstat(fd).st_ino:  # still ours
                os.unlink(lock)
        os.close(fd)


_LOCK_TEXT = re.compile(rb"\A(\d{1,20}\n)?\Z")  # what a sweep writes in its lock file: its process id, or nothing yet


def _check_lock_file(path: Path, lock: Path, fd: int) -> None:
    """Refuse a lock file that this command did not make (a hard link, another file, a device): it would be emptied."""
    info = os.fstat(fd)
    if not stat.S_ISREG(info.st_mode):
        raise _not_a_lock(path, lock, "not a regular file")
    if info.st_nlink != 1:
        raise _not_a_lock(path, lock, f"a hard link: one of {info.st_nlink} names of a file")
    head = os.pread(fd, 64, 0)
    if not _LOCK_TEXT.match(head):
        raise _not_a_lock(path, lock, f"it holds {head[:20]!r}..., not a process id")


def _not_a_lock(path: Path, lock: Path, why: str) -> ResultsError:
    return ResultsError(
        f"--results {path}: its lock file {lock} exists and is not one accfb-sweep made ({why}); the sweep "
        "would empty and remove it: move it away, or give another --results file"
    )


def _owner(lock: Path) -> str:
    try:
        pid = int(lock.read_text().strip())
    except (OSError, ValueError):
        return ""
    return f" (process {pid})"


def _arrow_type(field: str) -> pa.DataType:
    kind = KINDS[field]
    return {"float": pa.float64(), "float or none": pa.float64(), "int": pa.int64(), "bool": pa.bool_()}.get(
        kind, pa.string()
    )


def _cell(field: str, value):
    return format_value(field, value) if _arrow_type(field) == pa.string() else value


def schema(axes: list[Axis], meta: dict) -> pa.Schema:
    """The table's schema: swept fields, figure, the four statistics, runs, no_estimate; ``meta`` as JSON
    metadata."""
    columns = [pa.field(a.field, _arrow_type(a.field)) for a in axes]
    columns += [pa.field("figure", pa.string())] + [pa.field(s, pa.float64()) for s in STATISTICS]
    columns += [pa.field("runs", pa.int64()), pa.field(NO_ESTIMATE, pa.int64())]
    return pa.schema(columns, metadata={META_KEY: json.dumps(meta, sort_keys=True).encode()})


class ResultsTable:
    """The rows of finished settings, kept in grid order and written to ``path`` (if any) atomically.

    Parameters
    ----------
    path : path or None
        The ``.parquet`` file; None keeps the rows in memory only.
    axes : list of Axis
        The swept fields, in the grid's order.
    meta : dict
        What every setting shares (see the module docstring); stored in the file.
    order : dict
        Swept values (tuple, axis order) -> position in the grid.
    """

    def __init__(self, path, axes: list[Axis], meta: dict, order: dict[tuple, int]) -> None:
        self.path = None if path is None else Path(path)
        self.axes, self.meta, self.order = axes, meta, order
        # swept values -> {"runs": N, "figures": {figure: 4 statistics}}, and "no_estimate" when some runs had
        # none (None: unknown, a setting read from an older file), as summarise gives it
        self.rows: dict[tuple, dict] = {}
        self._foreign: list[tuple] = []  # settings read from the file that are not in this grid, in file order
        self._dirty = False
        self._written = 0.0

    def load(self) -> int:
        """Read the settings already in the file (``--resume``); return how many. A missing file holds none."""
        if self.path is None or not self.path.exists():
            return 0
        try:
            table = pq.read_table(self.path)
        except Exception as exc:  # pyarrow's ArrowInvalid and OSError: not a Parquet file, damaged
            raise ResultsError(f"--resume: {self.path} is not a readable Parquet file: {_first(exc)}") from None
        raw = (table.schema.metadata or {}).get(META_KEY)
        if raw is None:
            raise ResultsError(
                f"--resume: {self.path} is not an accfb-sweep results file (no {META_KEY.decode()} metadata)"
            )
        try:
            theirs = json.loads(raw)
        except (ValueError, RecursionError):  # JSONDecodeError and UnicodeDecodeError are ValueErrors
            theirs = None
        if not isinstance(theirs, dict):
            raise ResultsError(
                f"--resume: {self.path} has damaged {META_KEY.decode()} metadata (not a JSON object): "
                "it cannot be continued; give another --results file"
            )
        if theirs != self.meta:
            diff = sorted(k for k in set(theirs) | set(self.meta) if theirs.get(k) != self.meta.get(k))
            shown = "; ".join(f"{k}: file {theirs.get(k)!r}, now {self.meta.get(k)!r}" for k in diff[:3])
            raise ResultsError(
                f"--resume: {self.path} was made with other settings ({shown}): give the same "
                "options, or another --results file"
            )
        fields = [a.field for a in self.axes]
        expected = schema(self.axes, self.meta)
        if table.schema.names == expected.names[:-1]:  # an older file, without the no_estimate column
            expected = expected.remove(len(expected) - 1)
        if table.schema.names != expected.names:
            tail = 7 if table.schema.names[-1:] == [NO_ESTIMATE] else 6
            raise ResultsError(
                f"--resume: {self.path} sweeps {', '.join(table.schema.names[:-tail])}, this command "
                f"{', '.join(fields)}: the same axes are needed"
            )
        for name, theirs_type, ours in zip(expected.names, table.schema.types, expected.types, strict=True):
            if theirs_type != ours:
                raise _damaged(self.path, f"column {name!r} holds {theirs_type} where accfb-sweep writes {ours}")
        self._check_cells(table, fields)
        data = table.to_pylist()
        for row in data:
            values = tuple(
                parse_value(f, row[f]) if isinstance(row[f], str) and _arrow_type(f) == pa.string() else row[f]
                for f in fields
            )
            entry = self.rows.get(values)
            if entry is None:
                entry = self.rows[values] = {"runs": row["runs"], "figures": {}}
                missing = row.get(NO_ESTIMATE)  # None: an older file's setting, its count unknown
                if missing != 0:
                    entry[NO_ESTIMATE] = missing
                if values not in self.order:
                    self._foreign.append(values)
            entry["figures"][row["figure"]] = tuple(row[s] for s in STATISTICS)
        complete = {v for v, e in self.rows.items() if complete_figures(e["figures"])}
        self.rows = {v: e for v, e in self.rows.items() if v in complete}
        self._foreign = [v for v in self._foreign if v in complete]
        return len(self.rows)

    def _check_cells(self, table: pa.Table, fields: list[str]) -> None:
        """Refuse, naming the column and row, cells that accfb-sweep never writes: empty cells (nulls), a NaN
        swept value (no setting is NaN, and NaN matches no setting), a figure this version does not compute."""
        for name in table.schema.names:
            column = table.column(name)
            if column.null_count and name != NO_ESTIMATE:  # empty there: a count an older file did not keep
                row = pc.index(pc.is_null(column), True).as_py()
                raise _damaged(
                    self.path, f"column {name!r} has {column.null_count} empty cells (the first in row {row})"
                )
            if name in fields and pa.types.is_floating(column.type) and pc.any(pc.is_nan(column)).as_py():
                row = pc.index(pc.is_nan(column), True).as_py()
                raise _damaged(self.path, f"swept column {name!r} holds NaN in row {row}")
        runs = table.column("runs")
        if len(runs) and pc.min(runs).as_py() < 1:
            row = pc.index(pc.less(runs, 1), True).as_py()
            raise _damaged(self.path, f"row {row} counts {runs[row].as_py()} runs")
        if NO_ESTIMATE in table.schema.names:
            blind = table.column(NO_ESTIMATE)
            bad = pc.fill_null(pc.or_(pc.less(blind, 0), pc.greater(blind, runs)), False)
            if pc.any(bad).as_py():
                row = pc.index(bad, True).as_py()
                raise _damaged(
                    self.path, f"row {row} counts {blind[row].as_py()} runs without an estimate of {runs[row].as_py()}"
                )
        figures = table.column("figure")
        names = [f for f in pc.unique(figures).to_pylist() if known_figure(f)]  # a slider's, a chain's per cart
        unknown = pc.invert(pc.is_in(figures, value_set=pa.array(names, pa.string())))
        if pc.any(unknown).as_py():
            row = pc.index(unknown, True).as_py()
            figure = figures[row].as_py()
            raise _damaged(self.path, f"row {row} holds figure {figure!r}, which accfb-sweep does not compute")

    def __contains__(self, values: tuple) -> bool:
        return values in self.rows

    def add(self, values: tuple, summary: dict) -> None:
        """A finished setting: its swept values and its :func:`~accfb_mujoco.sweeps.tasks.summarise`."""
        self.rows[values] = summary
        self._dirty = True

    def flush(self, force: bool = True) -> None:
        """Write the file if rows were added (unless ``force`` is False and the last write was recent)."""
        if self.path is None or not self._dirty:
            return
        if not force and time.monotonic() - self._written < WRITE_EVERY_S:
            return
        write_atomically(self.path, self.table())
        self._dirty = False
        self._written = time.monotonic()

    def settings(self) -> list[tuple]:
        """The finished settings' swept values: the grid's in its order, then the file's others."""
        mine = sorted((v for v in self.rows if v in self.order), key=self.order.__getitem__)
        return mine + [v for v in self._foreign if v in self.rows]

    def table(self) -> pa.Table:
        """Every finished setting as rows of the tidy table."""
        cols: dict[str, list] = {name: [] for name in schema(self.axes, self.meta).names}
        for values in self.settings():
            entry = self.rows[values]
            for figure in entry["figures"]:  # summarise's order: FIGURES for a slider, per cart for a chain
                for a, v in zip(self.axes, values, strict=True):
                    cols[a.field].append(_cell(a.field, v))
                cols["figure"].append(figure)
                for s, x in zip(STATISTICS, entry["figures"][figure], strict=True):
                    cols[s].append(x)
                cols["runs"].append(entry["runs"])
                cols[NO_ESTIMATE].append(entry.get(NO_ESTIMATE, 0))  # None (unknown) stays empty
        return pa.Table.from_pydict(cols, schema=schema(self.axes, self.meta))


def _damaged(path: Path, what: str) -> ResultsError:
    return ResultsError(f"--resume: {path}: {what}: not as accfb-sweep writes it; give another --results file")


def write_atomically(path: Path, table: pa.Table) -> None:
    """Write ``table`` to a temporary file next to ``path``, sync it, rename it over ``path``.

    A failure or a signal at any point leaves the old file as it was and no temporary file.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = None
    try:
        with held():
            fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".parquet.part", dir=path.parent)
        with os.fdopen(fd, "wb") as f:
            umask = os.umask(0)
            os.umask(umask)
            os.fchmod(f.fileno(), 0o666 & ~umask)
            pq.write_table(table, f)
            f.flush()
            os.fsync(f.fileno())
        with held():
            os.replace(tmp, path)
            tmp = None
    finally:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except FileNotFoundError:
                pass


def _first(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__
