"""Running a sweep's tasks: on a Dask cluster (started here, or an existing one by address) or in this process.

:func:`open_engine` gives the engine, and closes what it started:

* by default a local cluster (``dask.distributed.LocalCluster``): one worker process per core,
  one thread each (the runs hold the GIL), scheduler and workers bound to 127.0.0.1, the
  dashboard off unless asked for (then on 127.0.0.1 too);
* ``tcp://HOST:PORT``: the cluster whose scheduler listens there; its workers must run this
  package at the same version (checked) and read the model files at the same paths;
* ``none``: this process, one task after the other (for debugging).

:meth:`Engine.run` submits each setting as its blocks of runs (:func:`~.tasks.run_block`) and
one summary task (:func:`~.tasks.summarise`) that needs them, so a setting's per-run figures
stay on the workers and only its statistics come back. Settings are submitted a few at a time,
as the workers take them, so the driver's memory does not grow with the number of runs. A
worker that dies takes its tasks with it; Dask reruns them elsewhere (``allowed-failures``,
3 by default, before it gives up on a task) and, every task being a pure function of its
setting and seeds, the results are the same bits. A setting whose task raises is reported and
the others go on.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import re
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass

from .. import __version__
from ..interrupts import held
from .grid import Setting
from .tasks import figures_of, run_block, summarise

ADDRESS = re.compile(r"^tcp://(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.\-]+):(\d{1,5})$")
CONNECT_TIMEOUT_S = 20.0  # an external scheduler that has not answered as one by then is reported (--connect-timeout)
# A worker that has sent no heartbeat for this long is removed by the scheduler and its tasks run
# elsewhere (Dask's default is 5 minutes): a worker stopped (SIGSTOP, a hung machine) no longer
# holds its tasks for ever. Heartbeats go from the worker's event loop, every second or so, also
# while a task runs.
WORKER_TTL = "60s"
TASKS = "accfb_mujoco.sweeps.tasks"  # what the workers import
IN_FLIGHT_PER_THREAD = 3  # tasks submitted ahead per worker thread: enough to keep them busy
# Dask's periodic housekeeping on a local cluster, made less frequent: by default every server
# (scheduler, nanny, worker) checks its event loop's health every 20 ms (for a warning of a loop
# blocked for 3 s), reads the machine's CPU, memory, network and disk counters every 0.5 s (for
# the dashboard's plots) and its process' memory every 0.1 s (to pause, or restart, a worker near
# its memory limit, which a sweep's check of its memory budget keeps it far from). On a sweep of
# tasks of about a second, that was about 10 % of a core: 1.5 s of CPU in the event loops of a
# worker and of the driver over a 15 s sweep on 1 worker, 0.3 s with these (and the profiler off).
HOUSEKEEPING = {
    "distributed.scheduler.worker-ttl": WORKER_TTL,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.admin.system-monitor.disk": False,
    "distributed.worker.memory.monitor-interval": "1s",
}


class EngineError(RuntimeError):
    """The engine cannot be used (bad address, unreachable scheduler, workers without this package): one line."""


@dataclass
class Outcome:
    """A finished setting: its summary, or the one line saying why it failed."""

    setting: Setting
    summary: dict | None
    error: str | None = None


@dataclass(frozen=True)
class Job:
    """A setting and its blocks of runs: (first run, number of runs) each."""

    setting: Setting
    blocks: list


def _version() -> str:
    import accfb_mujoco

    return accfb_mujoco.__version__


def _pid() -> int:
    return os.getpid()


def _one_line(exc: BaseException) -> str:
    name = type(exc).__name__
    if name == "KilledWorker":
        return "its task ended every worker that ran it (out of memory, or killed) and was given up"
    text = " ".join(str(exc).split())
    return text if text else name


class Engine:
    """Runs jobs; ``workers`` is the number of worker threads (1 in process), ``client`` Dask's (None in process)."""

    def __init__(self, client=None, description: str = "in process") -> None:
        self.client = client
        self.description = description

    @property
    def workers(self) -> int:
        if self.client is None:
            return 1
        return max(1, sum(self.client.nthreads().values()))

    def worker_pids(self) -> dict[str, int]:
        """Worker address -> process id (empty in process)."""
        return {} if self.client is None else self.client.run(_pid)

    def share(self, value):
        """``value`` for the arguments of many tasks: sent to the workers once (Dask), or itself (in process)."""
        if self.client is None:
            return value
        return self.client.scatter(value, broadcast=True, hash=False)

    def unordered(self, fn: Callable, calls: list[tuple], window: int | None = None) -> Iterator[tuple[int, object]]:
        """(i, ``fn(*calls[i])``) for every call, as they finish, at most ``window`` running or waiting.

        A failed call raises here. With Dask, ``window`` defaults to three tasks per worker
        thread, so the results held never grow with the number of calls.
        """
        if self.client is None:
            for i, args in enumerate(calls):
                yield i, fn(*args)
            return
        from distributed import as_completed

        window = window or IN_FLIGHT_PER_THREAD * self.workers
        calls = iter(enumerate(calls))
        queue = as_completed([], loop=self.client.loop, with_results=False)
        index = {}

        def submit() -> None:
            item = next(calls, None)
            if item is not None:
                future = self.client.submit(fn, *item[1], pure=False)
                index[future.key] = item[0]
                queue.add(future)

        for _ in range(window):
            submit()
        for future in queue:
            result = future.result()  # raises the task's exception
            i = index.pop(future.key)
            future.release()
            submit()
            yield i, result

    def run(
        self, jobs: Iterator[Job], on_outcome: Callable[[Outcome], None], on_task: Callable[[], None] | None = None
    ) -> None:
        """Run every job; ``on_outcome`` gets each setting as it finishes, ``on_task`` each finished task."""
        if self.client is None:
            self._run_here(jobs, on_outcome, on_task or (lambda: None))
        else:
            self._run_dask(jobs, on_outcome, on_task or (lambda: None))

    @staticmethod
    def _run_here(jobs, on_outcome, on_task) -> None:
        for job in jobs:
            sc, model = job.setting.scenario, job.setting.model
            try:
                parts = []
                for first, size in job.blocks:
                    parts.append(run_block(sc, model, first, size))
                    on_task()
                outcome = Outcome(job.setting, summarise(*parts, figures=tuple(figures_of(model))))
            except Exception as exc:  # a setting that fails is reported; the others go on
                outcome = Outcome(job.setting, None, _one_line(exc))
            on_outcome(outcome)

    def _run_dask(self, jobs, on_outcome, on_task) -> None:
        """Submit blocks in waves: at most ``IN_FLIGHT_PER_THREAD`` per worker thread are waiting or running.

        A setting's summary is submitted once its last block is; the blocks of a large setting
        (100,000 runs) are thus submitted a few at a time as the workers take them, never all at
        once, so the driver's and the scheduler's memory stay bounded, and a stop has few tasks to
        cancel.
        """
        from distributed import as_completed

        client, tag = self.client, uuid.uuid4().hex[:12]
        limit = IN_FLIGHT_PER_THREAD * self.workers
        queue = as_completed([], loop=client.loop, with_results=False)
        kinds: dict[str, tuple[str, Job]] = {}  # future key -> ("block" | "summary", job)
        in_flight = 0
        jobs = iter(jobs)
        current = None  # (job, its blocks still to submit, its submitted block futures)

        def submit_more() -> None:
            nonlocal in_flight, current
            while in_flight < limit:
                if current is None:
                    job = next(jobs, None)
                    if job is None:
                        return
                    current = (job, list(enumerate(job.blocks)), [])
                job, todo, parts = current
                s = job.setting
                if todo:
                    b, (first, size) = todo.pop(0)
                    key = f"accfb-block-{tag}-{s.index}-{b}"
                    future = client.submit(run_block, s.scenario, s.model, first, size, pure=False, key=key)
                    kinds[future.key] = ("block", job)
                    queue.add(future)
                    parts.append(future)
                    in_flight += 1
                if not todo:
                    summary = client.submit(
                        summarise,
                        *parts,
                        figures=tuple(figures_of(s.model)),
                        pure=False,
                        key=f"accfb-summary-{tag}-{s.index}",
                    )
                    kinds[summary.key] = ("summary", job)
                    queue.add(summary)
                    current = None

        submit_more()
        for future in queue:
            kind, job = kinds.pop(future.key)
            if kind == "block":
                in_flight -= 1
                on_task()
                submit_more()
                continue
            if future.status == "finished":
                outcome = Outcome(job.setting, future.result())
            else:
                outcome = Outcome(job.setting, None, _one_line(future.exception()))
            future.release()
            on_outcome(outcome)


def check_address(address: str) -> str:
    """A scheduler address ``tcp://HOST:PORT``, or :class:`EngineError` saying what is allowed."""
    m = ADDRESS.match(address)
    if not m or not 0 < int(m.group(2)) < 65536:
        raise EngineError(f"--scheduler must be none, local or a scheduler address tcp://HOST:PORT, got {address!r}")
    return address


def probe_scheduler(address: str, timeout: float = CONNECT_TIMEOUT_S) -> dict:
    """Ask the scheduler at ``address`` who it is, in at most ``timeout`` seconds; its identity, or EngineError.

    Dask's ``Client(address, timeout=...)`` bounds the TCP connection but not the handshake that
    follows: at a port where something listens that never speaks Dask (a silent socket, an HTTP
    server) it waits for ever. This asks for the scheduler's identity over Dask's own protocol,
    every step under one deadline, before any client is made. Ctrl-C and SIGTERM stop it at once
    (:func:`_run_stoppable`).
    """
    import asyncio
    import socket
    import time

    from distributed.comm import connect

    host, port = ADDRESS.match(address).groups()
    deadline = time.monotonic() + timeout  # one deadline for both steps
    try:  # first the TCP connection alone, so that a closed port is told apart from a silent one
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as exc:
        reason = "nothing accepted a connection in time" if isinstance(exc, TimeoutError) else _one_line(exc)
        raise EngineError(f"--scheduler {address}: cannot reach the scheduler: {reason}") from None

    left = max(deadline - time.monotonic(), 1e-3)  # what the TCP step left of the deadline

    async def identity() -> object:
        comm = await connect(address, timeout=left)  # Dask's handshake: a silent server never completes it
        try:
            await comm.write({"op": "identity", "reply": True})
            return await comm.read()
        finally:
            comm.abort()

    async def bounded() -> object:  # identity() is made only once this runs: never left un-awaited
        return await asyncio.wait_for(identity(), left)

    try:
        answer = _run_stoppable(bounded)
    except (TimeoutError, asyncio.TimeoutError):
        raise EngineError(
            f"--scheduler {address}: no Dask scheduler answered within {timeout:g} s (something that never "
            "speaks Dask listens there, or the network is slow: --connect-timeout S waits longer)"
        ) from None
    except OSError as exc:
        raise EngineError(f"--scheduler {address}: cannot reach the scheduler: {_one_line(exc)}") from None
    except Exception:  # what it sent was not Dask's protocol (garbage can read as a frame of exabytes)
        raise EngineError(
            f"--scheduler {address}: what listens there answers, but not as a Dask scheduler "
            "(what it sent does not decode as Dask's protocol)"
        ) from None
    if not (isinstance(answer, dict) and answer.get("type") == "Scheduler"):
        raise EngineError(f"--scheduler {address}: what listens there answers, but not as a Dask scheduler")
    return answer


def _run_stoppable(make: Callable[[], object]) -> object:
    """Run the coroutine that ``make()`` returns on an event loop of its own; a stopping signal ends it at any point.

    All of it runs under :func:`held`, so the signal never raises inside the loop: raised in one
    of the loop's callbacks (a socket's read, a future's done-callback) asyncio would only log it
    and wait on, with every later signal ignored. Instead the signal cancels the task through the
    loop (``call_soon_threadsafe``, safe in a signal handler: it wakes the loop's wait), the task
    and the loop end, and the signal is raised when the block does. Built under it too: a signal
    that arrives while asyncio builds a loop would leave it half-made, and one that arrives before
    a coroutine first runs leaves it "never awaited".
    """
    import asyncio

    loop = task = None
    asked = False  # a signal arrived before the task was made: cancel it once it is

    def cancel() -> None:
        nonlocal asked
        asked = True
        if task is not None:
            loop.call_soon_threadsafe(task.cancel)

    with held(wake=cancel):
        try:
            loop = asyncio.new_event_loop()
            task = loop.create_task(make())
            if asked:
                task.cancel()
            return loop.run_until_complete(task)
        finally:
            if task is not None and not task.done():
                task.cancel()
                with contextlib.suppress(BaseException):  # its cancellation, or what it raised meanwhile
                    loop.run_until_complete(task)
            if loop is not None:
                loop.close()


@contextlib.contextmanager
def open_engine(
    scheduler: str | None = None,
    workers: int | None = None,
    dashboard: int | None = None,
    connect_timeout: float = CONNECT_TIMEOUT_S,
) -> Iterator[Engine]:
    """The engine of ``--scheduler`` (None or "local": a local cluster of ``workers`` processes), closed on exit.

    ``dashboard`` is the local cluster's dashboard port on 127.0.0.1 (None: no dashboard). An
    external scheduler must answer as one within ``connect_timeout`` s (:func:`probe_scheduler`).
    What this starts is closed however the block ends, Ctrl-C included.
    """
    if scheduler == "none":
        yield Engine()
        return
    cluster = client = None
    with contextlib.ExitStack() as stack:
        try:
            from distributed import Client

            if scheduler in (None, "local"):
                with held():  # a Ctrl-C while the cluster starts waits for it, so that it is stopped whole
                    cluster = stack.enter_context(local_cluster(workers, dashboard))
                    client = Client(cluster, set_as_default=False)
                count = len(cluster.workers)
                description = f"a local cluster of {count} worker process{'es' if count > 1 else ''}"
            else:
                quiet()
                probe_scheduler(check_address(scheduler), connect_timeout)  # bounded; signals stop it
                try:
                    client = Client(scheduler, timeout=connect_timeout, set_as_default=False)
                except OSError as exc:
                    reason = _one_line(exc)
                    raise EngineError(f"--scheduler {scheduler}: cannot reach the scheduler: {reason}") from None
                description = f"the cluster at {scheduler}"
            engine = Engine(client, description)
            if scheduler not in (None, "local"):
                _check_workers(client, scheduler, connect_timeout)
            yield engine
        finally:
            with held():
                if client is not None:
                    client.close()


def quiet() -> None:
    """Dask's own log lines off: the command reports what matters (a lost worker's tasks simply rerun)."""
    logging.getLogger("distributed").setLevel(logging.CRITICAL)


@contextlib.contextmanager
def local_cluster(workers: int | None = None, dashboard: int | None = None):
    """A ``LocalCluster`` on 127.0.0.1: ``workers`` processes (default: the usable cores) of one thread each.

    Dask's scheduler and workers always listen for HTTP too, for their dashboard and status
    pages. Without ``dashboard`` they serve no page at all (no routes), on ports of their own
    on 127.0.0.1; with it, the scheduler serves the dashboard on 127.0.0.1:``dashboard``. The
    workers start from a fork server that has imported the tasks (see :func:`_start_method`).
    Dask's periodic checks run less often (:data:`HOUSEKEEPING`), and without ``dashboard`` the
    workers' statistical profiler, which only feeds it, is off. Closed on exit, its worker
    processes with it.
    """
    import dask
    from distributed import LocalCluster

    quiet()
    count = workers or len(os.sched_getaffinity(0))
    config = {"distributed.worker.multiprocessing-method": _start_method()} | HOUSEKEEPING  # restarts too
    if dashboard is None:  # no pages, and no statistical profiler: it samples the running task's stack
        # every 10 ms for the dashboard's profile page, about 5 % of a worker's core
        config |= {
            "distributed.scheduler.http.routes": [],
            "distributed.worker.http.routes": [],
            "distributed.worker.profile.enabled": False,
        }
    with dask.config.set(config):
        cluster = LocalCluster(
            n_workers=count,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=f"127.0.0.1:{dashboard or 0}",
            scheduler_kwargs={"dashboard": dashboard is not None},
            silence_logs=logging.CRITICAL,
        )
        try:
            yield cluster
        finally:
            with held():
                cluster.close()


def _start_method() -> str:
    """How the local cluster's worker processes start: forked from a server that imported the tasks once.

    A fresh interpreter per worker (``spawn``) imports Dask, numpy and MuJoCo again in each, about
    a second of CPU apiece; a fork server imports them once, before the first worker. Where there
    is no fork server (Windows), ``spawn``.
    """
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return "spawn"
    import dask
    from distributed.utils import get_mp_context

    with dask.config.set({"distributed.worker.multiprocessing-method": "forkserver"}):
        ctx = get_mp_context()  # sets Dask's list of modules for the server, once...
    ctx.set_forkserver_preload(["distributed", TASKS])  # ...replaced by Dask and the tasks (numpy, MuJoCo)
    return "forkserver"


def _check_workers(client, scheduler: str, timeout: float = CONNECT_TIMEOUT_S) -> None:
    """At least one worker within ``timeout`` s (--connect-timeout), all of them running this package's version."""
    try:
        client.wait_for_workers(1, timeout=timeout)
    except Exception:
        raise EngineError(
            f"--scheduler {scheduler}: no worker joined within {timeout:g} s (--connect-timeout S waits longer)"
        ) from None
    try:
        versions = client.run(_version)
    except Exception as exc:
        raise EngineError(f"--scheduler {scheduler}: a worker cannot import accfb_mujoco: {_one_line(exc)}") from None
    other = {w: v for w, v in versions.items() if v != __version__}
    if other:
        w, v = next(iter(other.items()))
        raise EngineError(f"--scheduler {scheduler}: worker {w} runs accfb_mujoco {v}, this command {__version__}")
