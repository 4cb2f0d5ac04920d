"""How the shared standard-deviation tables grow: a bounded number of rows per call, kept ahead of
a live run a row or two per sample.

The slider's :class:`~.uncertainty.StdTable` and the chains' :class:`~.general_uncertainty.StdTable`
each fill a table of per-sample rows by feeding a reference estimator zeros. Built in one go, a block
of 1024 rows costs about 40 ms on the slider and more on a chain: a live run at 1 kHz would miss 40
deadlines at every block. Both grow through :class:`GrowingTable` instead: :meth:`~GrowingTable.ensure`
builds at most :attr:`~GrowingTable.AHEAD` rows past the one asked for, and
:meth:`GrowingTable.prefetch_shared`, called by a live loop after each sample, keeps every table the
run uses :attr:`~GrowingTable.BLOCK` rows ahead, at most :attr:`~GrowingTable.STEP` rows per call.
The rows are the same bits however many are built at a time (the reference takes the same samples
in the same order).
"""

from __future__ import annotations


class GrowingTable:
    """Rows per sample index, built on demand by :meth:`_build` (a subclass's), ``built`` of them.

    A subclass sets :attr:`limit` (rows tabled at most) and keeps its process-wide tables in a
    ``_shared`` dict; :meth:`prefetch_shared` walks every subclass's.
    """

    SHARED = 8  # tables a process keeps per kind (the least recently used one makes way for a new one)
    BLOCK = 1024  # rows a live run's table is kept ahead of its sample (prefetch)
    AHEAD = 64  # rows a call of ensure builds at most past the one asked for (a multiple of AHEAD)
    STEP = 2  # rows one prefetch builds at most
    uses = 0  # calls of ensure and prefetch in this process, on any table: when a table was last used
    kinds: list[type] = []  # the subclasses, whose shared tables a live run keeps ahead
    limit: int

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        GrowingTable.kinds.append(cls)

    def __init__(self) -> None:
        self.built = 0  # rows built
        self.used = 0  # GrowingTable.uses at this table's latest ensure or prefetch
        self.started = False  # whether a row was ever asked for (a prefetch grows only a table in use)

    def _build(self, n: int) -> None:  # pragma: no cover - every subclass has its own
        raise NotImplementedError

    @classmethod
    def _shared_table(cls, key: tuple, make):
        """The process's table of ``key`` in this kind's ``_shared``, made by ``make()`` the first time.
        With :attr:`SHARED` tables kept already, the least recently used (or made) one is let go first (an
        estimator still reading it keeps its own reference): a sweep that alternates between settings
        keeps the tables it goes back to."""
        shared = cls._shared
        table = shared.get(key)
        if table is None:
            if len(shared) >= cls.SHARED:
                del shared[min(shared, key=lambda k: shared[k].used)]
            table = shared[key] = make()
            table._touch()  # as recent as any: not the next to go before its first row is asked for
        return table

    def _touch(self) -> None:
        GrowingTable.uses += 1
        self.used = GrowingTable.uses

    def use(self) -> None:
        """Mark the table as in use without building a row: a live run's :meth:`prefetch` grows it from
        now on (a chain's estimator reads its first row at its first estimate, about a thousand samples
        in: prefetched from its first sample, those rows are built by then, a row or two per sample)."""
        self._touch()
        self.started = True

    def ensure(self, k: int) -> None:
        """Rows up to sample index k, and up to the next multiple of :attr:`AHEAD` past it: at most
        AHEAD rows past k per call (about 3 ms on the slider), so that a run that reads its rows one
        by one pays a bounded time per sample; a live run's :meth:`prefetch` keeps them ahead of it."""
        self._touch()
        self.started = True
        if k < self.built:
            return
        self._build((k // self.AHEAD + 1) * self.AHEAD)

    def prefetch(self, k: int) -> int:
        """Keep the rows :attr:`BLOCK` ahead of sample index k, building at most :attr:`STEP` of
        them (a live run's table, so that it never builds a block at once: one row per sample
        once ahead). Nothing before the table's first use, nor past :attr:`limit`. Returns the rows built."""
        if not self.started:
            return 0
        self._touch()
        lo = self.built
        target = min(k + self.BLOCK, lo + self.STEP, self.limit)
        if target <= lo:
            return 0
        self._build(target)
        return target - lo

    @staticmethod
    def prefetch_shared(k: int, since: int) -> int:
        """:meth:`prefetch` of every shared table (slider's and chains') used since ``since``
        (:attr:`uses` when the live run began: its own tables, not those earlier runs of the process
        left), for a live run at sample index k (a run's table is indexed by its samples); the rows built."""
        built = 0
        for kind in GrowingTable.kinds:
            for table in kind._shared.values():
                if table.used > since and table.built < k + table.BLOCK:
                    built += table.prefetch(k)
        return built
