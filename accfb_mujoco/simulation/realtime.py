"""A closed-loop run paced to the wall clock: :func:`run_realtime`, on the one loop's pace hook.

The loop (:func:`~accfb_mujoco.simulation.loop.run_batch`) runs as it always does; its
``pace(k, t_k)`` hook, called at each control instant before the plant is read, is a
:class:`Pacer`: it notes that the previous instant's step is done, waits until the clock reaches
s_k = s_0 + k T, and notes the wake-up (:class:`~accfb_mujoco.numerics.timing.LoopTiming`). The
run's samples, estimates and forces are therefore the offline run's, bit for bit (the clock only
decides when they are computed), and the loop's own recorder keeps every instant.

Observers see the run in blocks of instants as they happen; :class:`LiveViews` hands a live
stream every n-th instant of each block (about :data:`LIVE_RATE_HZ` per second of the run) as a
small :class:`~accfb_mujoco.simulation.trace.Trace`, what the recording writers take.

:meth:`Pacer.stop` (a Ctrl-C handler calls it) ends the pacing and the live views at the current
instant (or at the first estimate, eps, if that is still to come): the loop then completes its
remaining instants at full speed, and the trace is cut after the instant the stop came in
(:func:`head`).

Run:  accfb-sim --realtime --duration 5 --out recordings/realtime.rrd
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, fields, replace

import numpy as np

from ..numerics.table_growth import GrowingTable
from ..numerics.timing import LoopTiming, TimingSummary
from . import loop
from .controllers import flat_tracking
from .estimators import estimator_config
from .plant import Plant
from .scenario import Scenario, control_steps
from .trace import IDENTIFICATION, PER_RUN, Trace

LIVE_RATE_HZ = 60.0  # instants per second of the run in the live stream: about what a viewer draws
LIVE_ROWS = 4  # live instants per block handed to the stream: about 15 updates per second


class Pacer:
    """The loop's ``pace(k, t_k)`` hook for a run paced to ``clock`` at period T (see the module docstring).

    ``clock()`` returns seconds, ``sleep(s)`` waits: both injected (a test passes its own).
    """

    def __init__(
        self, period: float, clock: Callable[[], float], sleep: Callable[[float], None], first_stop: int = 1
    ) -> None:
        self.period, self._clock, self._sleep = float(period), clock, sleep
        self.first_stop = first_stop  # a stop keeps at least this many instants (the first estimate's)
        self.timing: LoopTiming | None = None
        self.k = -1  # the instant being run
        self.stopped_at: int | None = None  # the first instant not paced, once stopped
        self._tables_since = GrowingTable.uses  # the run's std tables: those used from now on

    def stop(self) -> None:
        """Stop pacing after the current instant, or after the first estimate if that is still to
        come (safe in a signal handler: it sets a number)."""
        if self.stopped_at is None:
            self.stopped_at = max(self.k + 1, self.first_stop)

    @property
    def paced(self) -> bool:
        """Whether the current instant is paced (not after a stop)."""
        return self.stopped_at is None or self.k < self.stopped_at

    def __call__(self, k: int, t_k: float) -> None:
        if self.paced:  # the std tables kept a block ahead, a row or two per instant, in the previous step's slack
            GrowingTable.prefetch_shared(k, self._tables_since)
        now = self._clock()
        was_paced = self.paced
        self.k = k
        if self.timing is None:
            self.timing = LoopTiming(self.period, now)
        elif was_paced:
            self.timing.done(k - 1, now)
        if not self.paced:
            return
        wait = self.timing.scheduled(k) - now
        if wait > 0:
            self._sleep(wait)
            now = self._clock()
        self.timing.woke(k, now)

    def finish(self) -> None:
        """The last instant's step is done (the loop has returned)."""
        if self.timing is not None and self.paced and self.k >= 0:
            self.timing.done(self.k, self._clock())


class LiveViews:
    """A block observer that hands ``send`` every ``every``-th instant of the run (k = 0, every,
    2 every, ...), once it has ``rows`` of them, as a :class:`~accfb_mujoco.simulation.trace.Trace`
    of those instants (``config``: what the recording writers read of a run's configuration).

    ``live()`` says whether the run is still paced: the views stop with the pacing.
    """

    def __init__(self, send: Callable[[Trace], None], every: int, rows: int, q0, qdot0, config: dict, live) -> None:
        self.send, self.every, self.rows, self.live = send, every, rows, live
        self.q0, self.qdot0, self.config = q0, qdot0, config
        self._kept: list[loop.StepBlock] = []

    def take_block(self, block: loop.StepBlock) -> None:
        if not self.live():
            return
        k = block.k0 + np.arange(block.t.size)
        at = np.flatnonzero(k % self.every == 0)
        if at.size:
            ref = {name: r[at] for name, r in block.ref.items()}
            self._kept.append(loop.StepBlock(0, block.data[at], block.layout, block.t[at], ref))
        if sum(b.t.size for b in self._kept) >= self.rows:
            self.send(self._trace())

    def _trace(self) -> Trace:
        kept, self._kept = self._kept, []
        t = np.concatenate([b.t for b in kept])
        data = np.concatenate([b.data for b in kept])
        ref = {name: np.concatenate([b.ref[name] for b in kept]) for name in kept[0].ref}
        recorder = loop.TraceRecorder(1, t.size)
        recorder.take_block(loop.StepBlock(0, data, kept[0].layout, t, ref))
        return recorder.trace(t, self.q0, self.qdot0, self.config, [{}])


class _Both:
    """Two block observers in one: the recorder first, then the live views."""

    def __init__(self, first, second) -> None:
        self.first, self.second = first, second

    def take_block(self, block) -> None:
        self.first.take_block(block)
        self.second.take_block(block)


@dataclass(frozen=True)
class RealtimeRun:
    """A paced run: its trace (cut at a stop), its timing, and where it stopped (None: it ran to the end)."""

    trace: Trace
    timing: TimingSummary
    latencies: np.ndarray  # s, one per paced instant (numerics.timing)
    stopped_at_s: float | None


def live_every(period: float, rate_hz: float = LIVE_RATE_HZ) -> int:
    """Instants between two in the live stream: about ``rate_hz`` of them per second of the run."""
    return max(1, round(1.0 / (rate_hz * period)))


def view_config(plant: Plant, sc: Scenario) -> dict:
    """What the recording writers read of a run's configuration, known before the run (live views)."""
    p = plant.params
    config = {"scenario": sc.as_dict(), "plant": p.as_dict()}
    if not plant.scalar:
        config |= {
            "joints": list(p.joint_names),
            "sensors": list(p.sensor_names),
            "geometry": plant.layout,
            "controlled": flat_tracking(plant, sc).track.controlled_index,
            "accel_bias": sc.accel_bias,
        }
    return config


def run_realtime(
    plant: Plant,
    sc: Scenario,
    *,
    clock: Callable[[], float] = time.perf_counter,
    sleep: Callable[[float], None] = time.sleep,
    send: Callable[[Trace], None] | None = None,
    rate_hz: float = LIVE_RATE_HZ,
    on_start: Callable[[Pacer], None] | None = None,
) -> RealtimeRun:
    """Run ``sc`` on ``plant`` (one run, seed ``sc.seed``) with its instants paced to ``clock``.

    ``send`` receives the live views (:class:`LiveViews`: about ``rate_hz`` instants per second of
    the run, :data:`LIVE_ROWS` at a time) as the run goes; ``on_start(pacer)`` is called before the
    first instant, with the :class:`Pacer` whose ``stop()`` ends the run early. A noisy scenario's
    noise level comes from its noise-free run, as offline (run first, unpaced).
    """
    _, n, period = control_steps(sc, plant.params.timestep)
    eps = sc.eps if plant.scalar else estimator_config(plant, sc).eps
    pacer = Pacer(period, clock, sleep, first_stop=min(n, math.ceil(eps / period - 1e-9)) + 1)
    every = live_every(period, rate_hz)
    q0, qdot0 = loop.initial_state(plant, sc)
    sigma = loop.noise_sigma(plant, sc)
    recorder = loop.TraceRecorder(1, n + 1)
    observer = recorder
    if send is not None:
        views = LiveViews(send, every, LIVE_ROWS, q0, qdot0, view_config(plant, sc), lambda: pacer.paced)
        observer = _Both(recorder, views)
    if on_start is not None:
        on_start(pacer)
    config = loop.run_batch(plant, sc, [sc.seed], sigma, observer, pace=pacer, block=every * LIVE_ROWS)
    pacer.finish()
    t = np.arange(n + 1) * period
    trace = recorder.trace(t, q0, qdot0, config, [{"seed": int(sc.seed)}])
    stopped = pacer.stopped_at
    cut = stopped is not None and stopped <= n
    if cut:
        trace = head(trace, stopped)
    summary = pacer.timing.summary()
    stopped_at_s = float(t[stopped - 1]) if cut else None
    trace.config["realtime"] = summary.as_dict() | {
        "live_stream_every": every,
        "live_stream_rate_hz": 1.0 / (every * period),
        "stopped_at_s": stopped_at_s,
    }
    return RealtimeRun(trace, summary, pacer.timing.latencies, stopped_at_s)


def head(trace: Trace, n: int) -> Trace:
    """The first ``n`` instants of ``trace`` (the run up to a stop): every array cut along its
    instants axis; each run's dropped samples, and the diverged runs, counted on those instants."""
    cut = {}
    for f in fields(trace):
        a = getattr(trace, f.name)
        if not isinstance(a, np.ndarray) or f.name in ("x0", "xdot0"):
            continue
        cut[f.name] = a[:, :n] if f.name in PER_RUN or f.name in IDENTIFICATION else a[:n]
    lost = cut["dropped"].any(axis=2).sum(axis=1)
    runs = [
        dict(run, dropped_samples=int(lost[r])) if "dropped_samples" in run else dict(run)
        for r, run in enumerate(trace.runs)
    ]
    config = dict(trace.config, diverged_runs=int((~np.isfinite(cut["u"])).any(axis=1).sum()))
    if "dropped_samples" in config:  # a chain's
        config["dropped_samples"] = lost.tolist()
    return replace(trace, **cut, runs=runs, config=config)
