"""The controller's side of a rig over UDP: each accepted sample through the live core, a reply per sample.

:class:`Session` takes the datagrams of one rig. Each goes through the gate
(:class:`~accfb_mujoco.numerics.udp_protocol.Gate`); an accepted sample goes to the live core
(:class:`~accfb_mujoco.numerics.live.LiveController`), whose force is the reply: the force the
rig holds from its next sample on. A gap in the rig's
times (samples that never came, or came out of order) is filled with dropped samples, one per
missing control instant, under the force the rig held meanwhile (the last one sent: no reply
reached it since). :func:`serve` is the socket loop around a session.

What the session keeps is fixed in size except the record of the accepted samples
(:class:`Record`): one row per control instant the rig's samples cover, which a run's
``duration`` bounds. Refused traffic only moves the gate's counters.

With error bars each row also holds the estimates' predicted standard deviations, those of the
offline loop: for the sensor's sigma as stated (``Scenario.noise_std``), or for unit sigma scaled
by the sigma the samples give so far (:func:`session_for`'s ``estimate_sigma``).

Run:  accfb-control --listen 127.0.0.1:5005 --out recordings/udp_control.rrd
"""

from __future__ import annotations

import math
import select
import socket
import time
from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np

from ..numerics.identification import NoiseLevel
from ..numerics.udp_protocol import KINDS, Gate, after, pack_reply
from .trace import ERROR_BARS, IDENTIFICATION_STD

NOISE_STRIDE = 5  # samples between two updates of NoiseLevel's estimate (a 4th divided difference of five)
# m/s^2: an estimated sigma below this is the samples' own smoothness, not noise (noise-free, NoiseLevel
# leaves h^4 times the 4th derivative: up to 1.1e-9 m/s^2 measured on the default run), taken as 0: no band
NOISE_FLOOR = 1e-6
BLOCK_ROWS = 4096  # rows per block of the record: it grows a block at a time, with the accepted samples

# The controller's own counts, next to the gate's: a sample the live core refused (the general
# estimator takes a uniform grid only), a datagram from another address than the rig's.
# A reply the rig's next sample left before (seen queued when the reply was about to be sent): the
# rig cannot have held its force, and the estimator is told so.
SESSION_KINDS = ("refused_by_estimator", "other_sender", "late_replies")
COUNTS = KINDS + SESSION_KINDS


class Record:
    """The controller's rows, one per control instant it took, in blocks of :data:`BLOCK_ROWS`.

    ``columns`` maps a name to its width; :meth:`append` takes one row (a flat float64 vector in
    the columns' order); :meth:`__getitem__` gives a column (rows, width) or (rows,) for width 1.
    """

    def __init__(self, columns: dict[str, int]) -> None:
        self.columns = dict(columns)
        self.width = sum(columns.values())
        self._at, start = {}, 0
        for name, w in columns.items():
            self._at[name] = slice(start, start + w)
            start += w
        self._blocks: list[np.ndarray] = []
        self._whole: np.ndarray | None = None  # the rows as one array, made once when read
        self.rows = 0

    def append(self, row: np.ndarray) -> None:
        i = self.rows % BLOCK_ROWS
        if i == 0:
            self._blocks.append(np.empty((BLOCK_ROWS, self.width)))
        self._blocks[-1][i] = row
        self.rows += 1
        self._whole = None

    def __getitem__(self, name: str) -> np.ndarray:
        if self._whole is None:
            if not self._blocks:
                self._whole = np.empty((0, self.width))
            elif len(self._blocks) == 1:
                self._whole = self._blocks[0][: self.rows]
            else:
                self._whole = np.concatenate(self._blocks)[: self.rows]
        col = self._whole[:, self._at[name]]
        return col[:, 0] if self.columns[name] == 1 else col

    def take(self, start: int, stop: int) -> Record:
        """A record of the rows ``start`` to ``stop - 1``, copied, to read (the live stream's views)."""
        part = Record(self.columns)
        if stop > start:
            part._blocks, part.rows = [self._rows(start, stop)], stop - start
        return part

    def _rows(self, start: int, stop: int) -> np.ndarray:
        first, last = start // BLOCK_ROWS, (stop - 1) // BLOCK_ROWS
        parts = [self._blocks[b] for b in range(first, last + 1)]
        rows = parts[0] if len(parts) == 1 else np.concatenate(parts)
        offset = first * BLOCK_ROWS
        return rows[start - offset : stop - offset].copy()


def _slider_estimate(e) -> list[float]:
    nan = math.nan
    if e is None:
        return [nan] * 9
    bias = nan if e.bias is None else float(np.asarray(e.bias).reshape(-1)[0])
    head = [float(np.asarray(getattr(e, f)).reshape(-1)[0]) for f in ("x_int", "x", "xdot", "x0", "xdot0")]
    window = [float(np.asarray(getattr(e, f)).reshape(-1)[0]) for f in ("window_x0", "window_xdot0")]
    return head + window + [float(e.window_start), bias]


# the identification (--identify), as the offline trace names it: the estimates, then their standard errors
IDENTIFICATION = ("id_mass", "id_damping", "id_stiffness", "id_bias", "id_excited") + IDENTIFICATION_STD


def _identification(row) -> list[float]:
    """The live core's identification (its ``identification_row``) as the record's floats (NaN before the first)."""
    if row is None:
        return [math.nan] * len(IDENTIFICATION)
    return [float(np.asarray(v).reshape(-1)[0]) for v in row]


SLIDER_ESTIMATE = ("est_x_int", "est_x", "est_xdot", "est_x0", "est_xdot0", "est_window_x0", "est_window_xdot0")


def estimate_columns(n: int, c: int, p: int, scalar: bool) -> dict[str, int]:
    """The estimate's columns of a record: the slider's fields, or a chain's state, integrals, bias."""
    if scalar:
        return {name: 1 for name in SLIDER_ESTIMATE} | {"est_window_start": 1, "est_bias": 1}
    return {"est_x": n, "est_q_int": c, "est_x0": n, "est_window_x0": n, "est_window_start": 1, "est_bias": p}


# the predicted standard deviations, named as the offline trace names them (with --noise-std: error bars)
STD_COLUMNS = ERROR_BARS


def std_columns(n: int, c: int, p: int, scalar: bool) -> dict[str, int]:
    """The standard deviations' columns of a record (the loop's STD_ROW): one per cart, the bias's one per
    accelerometer (the slider: one each)."""
    if scalar:
        return {name: 1 for name in STD_COLUMNS}
    return {name: p if name == "est_bias_std" else c for name in STD_COLUMNS}


def _std_values(row, widths: tuple[int, ...], sigma: float = 1.0) -> list[float]:
    """The live core's standard deviations (its ``std_row``) as the record's floats; NaN before eps.

    ``widths``: each field's columns (:func:`std_columns`); a field the core gives as one NaN (a chain's
    bias without a bias set) fills its columns. ``sigma``: the core's are for unit sigma, scaled here
    (the six std by sigma, the covariance by sigma^2); 1 where the core was made with the sensor's own."""
    if row is None:
        return [math.nan] * sum(widths)
    if all(isinstance(a, float) for a in row):  # the slider's, one float each: no array per value (8 µs -> 1)
        return [a * sigma for a in row[:-1]] + [row[-1] * (sigma * sigma)]
    scale = (sigma,) * (len(row) - 1) + (sigma * sigma,)
    out: list[float] = []
    for a, f, width in zip(row, scale, widths, strict=True):
        v = (np.asarray(a, dtype=float) * f).reshape(-1)
        out += (np.broadcast_to(v, width) if v.size == 1 else v).tolist()
    return out


def _chain_estimate(e, n: int, c: int, p: int) -> list[float]:
    if e is None:
        return [math.nan] * (3 * n + c + 1 + p)
    bias = [math.nan] * p if e.bias is None else np.asarray(e.bias).reshape(-1).tolist()
    parts = (e.state, e.x_int, e.state0, e.window_state0)
    return [v for a in parts for v in np.asarray(a).reshape(-1).tolist()] + [float(e.window_start)] + bias


class Session:
    """One rig's traffic through the gate and the live core, and the record of what it took.

    Parameters
    ----------
    core : LiveController
        The estimator and controller of one run (``step(t, y) -> u``, ``force``, ``estimate``).
    p : int
        Accelerometers per sample.
    period : float
        The control period in s (the estimator's sample period).
    shape : (n, c)
        States and carts of the plant (a chain's estimate columns); (2, 1) for the slider.
    scalar : bool
        The slider (one cart, one accelerometer): its estimate's fields.
    duration : float or None
        The run ends with the sample ``duration`` s after the first; None: it never ends by itself.
    identify : bool
        The core runs the self-tuning estimator: its identification of m, c, k (and the bias) is
        recorded too (columns ``id_mass``, ``id_damping``, ``id_stiffness``, ``id_bias``, ``id_excited``,
        and their standard errors ``id_mass_std`` ... ``id_bias_std``).
    clock : callable
        Seconds (monotonic) for the timing columns only (how long a sample took to answer).
    noise : NoiseLevel, a sequence of them (one per accelerometer), or None
        The samples' white-noise sigma, estimated as they come by the identifier's estimator
        (:class:`~accfb_mujoco.numerics.identification.NoiseLevel`), each accelerometer's from its own
        samples: each row's standard deviations are for the sigma estimated from the samples up to
        it (recorded as ``noise_std``, one per accelerometer; NaN, and no standard deviations, before
        the first; 0 below :data:`NOISE_FLOOR`, the residue of noise-free samples). With one
        accelerometer the core's are for unit sigma and scaled by it; with several, the chain's core
        reads its covariance for the estimated sigmas (``LiveController.std_row_for``: the same bits
        as a core made with them). :attr:`sigma` is a float with one accelerometer, else (p,).

    The core's predicted standard deviations, when it carries them (the sensor's sigma stated, or
    estimated by the self-tuning estimator), are recorded after the estimate: the columns of
    :func:`std_columns`, named as the offline trace's fields (``est_x_std`` and the rest).
    """

    def __init__(
        self,
        core,
        p: int,
        period: float,
        shape: tuple[int, int] = (2, 1),
        scalar: bool = True,
        duration: float | None = None,
        clock: Callable[[], float] = time.perf_counter,
        identify: bool = False,
        noise: NoiseLevel | Sequence[NoiseLevel] | None = None,
    ) -> None:
        self.core, self.p, self.period = core, p, period
        core.prefetch_in_step = False  # the std tables grow in record_pending, once the reply has left
        self.identify = identify
        self.gate = Gate(p, period)
        self.counts = self.gate.counts
        for kind in SESSION_KINDS:
            self.counts[kind] = 0
        n, c = shape
        self._shape, self._scalar = (n, c, p), scalar
        cols = {"t": 1, "u": 1, "command": 1, "dropped": 1, "filled": 1, "latency_s": 1, "arrived_s": 1, "y": p}
        cols |= estimate_columns(n, c, p, scalar)
        self.error_bars = bool(getattr(core, "error_bars", False))  # its estimates carry their std
        if self.error_bars:
            std = std_columns(n, c, p, scalar)
            cols |= std
            self._std_widths = tuple(std.values())
        if isinstance(noise, NoiseLevel):
            noise = (noise,)
        self.noise = None if noise is None else tuple(noise)
        if self.noise is not None and len(self.noise) != p:
            raise ValueError(f"expected one noise level per accelerometer ({p}), got {len(self.noise)}")
        self.sigma = math.nan if p == 1 else np.full(p, math.nan)  # m/s^2: the latest estimate, per accelerometer
        self._taken, self._sigma_due = 0, False
        self._pending: tuple | None = None  # the row of the sample last answered, until recorded
        if noise is not None:
            cols |= {"noise_std": p}
        if identify:
            cols |= {name: 1 for name in IDENTIFICATION}
        cols |= {f"count_{kind}": 1 for kind in COUNTS}
        self.record = Record(cols)
        self.duration = duration
        self.clock = clock
        self.t0: float | None = None
        self.done = False
        self.peer = None
        self.held = 0.0  # N: the force the rig holds, as far as the controller can tell
        self._reply: float | None = None  # the force of the last reply, until the next sample says it arrived

    def handle(self, data, sender=None) -> bytes | None:
        """The reply to the datagram ``data`` from address ``sender``, or None when there is none to send;
        the sample's row recorded (:meth:`answer`, then :meth:`record_pending`)."""
        reply = self.answer(data, sender)
        self.record_pending()
        return reply

    def answer(self, data, sender=None) -> bytes | None:
        """:meth:`handle`, the sample's own row left to :meth:`record_pending`: :func:`serve` records it
        once the reply has left, so that the reply does not wait for the record (nor for the noise's
        sigma, estimated every 5 samples, which only the row's standard deviations use)."""
        self.record_pending()
        received = self.clock()
        if self.peer is None:
            self.peer = sender
        elif sender != self.peer:
            self.counts["other_sender"] += 1
            return None
        last_t = self.gate.last_t
        sample = self.gate.admit(data)
        if sample is None:
            return None
        core = self.core
        if self._reply is not None:  # not marked late: the rig holds it from its next sample on
            self.held, self._reply = self._reply, None
        if self.t0 is None:
            self.t0 = sample.t
        else:
            gap = sample.t - last_t
            held = self.held
            if not core.diverged:
                core.force = held  # the previous reply's force, or the one before it if that came late
            fills = sample.fills
            for j in range(1, fills + 1):  # the instants no sample came for: dropped samples
                t_j = last_t + j * gap / (fills + 1)
                try:
                    self._step(t_j, [math.nan] * self.p)
                except ValueError:
                    self.counts["refused_by_estimator"] += 1
                    continue
                if not core.diverged:
                    core.force = core.command = held  # the rig held the last force sent: no reply reached it
                self._row(t_j, (math.nan,) * self.p, held, filled=True, latency=math.nan, arrived=math.nan)
        try:
            u = self._step(sample.t, sample.y)
        except ValueError:  # the estimator refuses the sample's time (the general one: off its grid)
            self.counts["refused_by_estimator"] += 1
            return None
        reply = pack_reply(sample.sequence, u)
        self._reply = u
        self._pending = (sample.t, sample.y, u, self.clock() - received, received)
        if self.duration is not None and sample.t - self.t0 >= self.duration - 1e-9 * self.period:
            self.done = True
        return reply

    def record_pending(self) -> None:
        """Record the row of the sample last answered, if not yet recorded (and grow the core's
        standard-deviation tables by a row or two: after the reply, not before it)."""
        if self._pending is not None:
            t, y, u, latency, received = self._pending
            self._pending = None
            self._row(t, y, u, filled=False, latency=latency, arrived=received)
            self.core.prefetch()

    def reply_late(self) -> None:
        """The reply just made leaves after the rig's next sample (already queued): the rig will not hold it."""
        if self._reply is not None:
            self._reply = None
            self.counts["late_replies"] += 1

    def timed_out(self) -> None:
        """The rig has been silent for the timeout (counted once per silence, from its first sample on)."""
        if self.t0 is not None:
            self.gate.timed_out()

    def _step(self, t: float, y) -> float:
        """The live core's step, the sample also taken by the noise's estimator (where sigma is estimated)."""
        if self.noise is not None:
            y_all, u = np.asarray(y, dtype=float).reshape(-1), np.array([self.core.force])
            for j, level in enumerate(self.noise):  # each accelerometer's sigma from its own samples
                read = np.array([math.isfinite(y_all[j])])
                level.take(t, y_all[j : j + 1], u, read, bool(read[0]))
            self._taken += 1
            self._sigma_due |= self._taken % NOISE_STRIDE == 0  # its estimate moves every 5 samples only
        return self.core.step(t, y)

    def _row(self, t: float, y, u: float, filled: bool, latency: float, arrived: float) -> None:
        core = self.core
        dropped = not all(math.isfinite(v) for v in y)
        est = core.estimate
        if self._scalar:
            e = _slider_estimate(est)
        else:
            e = _chain_estimate(est, *self._shape)
        head = [t, u, core.command, float(dropped), float(filled), latency, arrived, *y]
        if self._sigma_due:  # the sigma of the samples up to this row's
            sigma = np.sqrt([float(level.variance()[0]) for level in self.noise])
            sigma = np.where(sigma < NOISE_FLOOR, 0.0, sigma)  # (NaN stays NaN: none yet)
            self.sigma, self._sigma_due = (float(sigma[0]) if self.p == 1 else sigma), False
        if self.error_bars:
            if self.noise is None:
                e = e + _std_values(core.std_row, self._std_widths)
            elif self.p == 1:
                e = e + _std_values(core.std_row, self._std_widths, self.sigma) + [self.sigma]
            else:  # several accelerometers: the core's covariance read for their estimated sigmas
                known = not np.isnan(self.sigma).any()
                row = core.std_row_for(self.sigma) if known else None
                e = e + _std_values(row, self._std_widths) + self.sigma.tolist()
        if self.identify:
            e = e + _identification(core.identification_row)
        self.record.append(np.array(head + e + [float(self.counts[k]) for k in COUNTS]))


def serve(
    sock: socket.socket,
    session: Session,
    timeout: float = 1.0,
    stop: Callable[[], bool] = lambda: False,
    observe: Callable[[Session], None] | None = None,
) -> None:
    """Answer the rig's datagrams on the bound UDP socket ``sock`` until the session is done or ``stop()``.

    A silence of ``timeout`` s counts one timeout and the loop keeps listening. A datagram larger
    than a sample is read truncated (one byte more than a sample: refused as the wrong size), so
    the buffer is the same for any traffic. ``observe(session)`` is called after each reply has
    left (the live stream: :class:`~accfb_mujoco.simulation.udp_live.ControllerViews`).
    """
    buffer = bytearray(session.gate.size + 1)
    view = memoryview(buffer)
    peeked = bytearray(session.gate.size + 1)
    sock.settimeout(timeout)
    silent = False
    while not session.done and not stop():
        try:
            n, sender = sock.recvfrom_into(buffer)
        except TimeoutError:
            if not silent:
                session.timed_out()
                silent = True
            continue
        except ConnectionRefusedError:  # an ICMP error for an earlier reply (the rig's port closed)
            continue
        silent = False
        reply = session.answer(view[:n], sender)
        if reply is not None:
            try:
                if _next_sample_waits(sock, peeked, session, reply):
                    session.reply_late()
                try:
                    sock.sendto(reply, sender)
                except OSError:  # the rig's address cannot be reached (yet): the reply is lost, as UDP may lose it
                    pass
            finally:
                session.record_pending()  # the sample's row, once its reply has left
            if observe is not None:
                observe(session)


def _next_sample_waits(sock, buffer: bytearray, session: Session, reply: bytes) -> bool:
    """Whether a later sample of the rig is already queued, before ``reply`` leaves: the rig sent it
    without the reply (a datagram that is not such a sample tells nothing)."""
    if not select.select([sock], [], [], 0)[0]:
        return False
    try:
        n = sock.recv_into(buffer, len(buffer), socket.MSG_PEEK)
    except OSError:
        return False
    if n != session.gate.size:
        return False
    sequence = int.from_bytes(buffer[:4], "little")
    return after(sequence, int.from_bytes(reply[:4], "little"))


def session_for(
    plant,
    sc,
    duration: float | None = None,
    clock: Callable[[], float] = time.perf_counter,
    estimate_sigma: bool = False,
) -> Session:
    """The :class:`Session` of a run of the scenario ``sc`` on ``plant``'s model: its live core
    (:func:`~accfb_mujoco.simulation.live.live_controller`: the estimator and controller accfb-sim runs).

    ``estimate_sigma``: where ``sc`` does not state the sensors' sigma (``noise_std`` None), with error
    bars, eps fixed and no identification (:func:`sigma_estimable`), the standard deviations are for
    the sigma each accelerometer's samples give so far (:class:`Session`'s ``noise``: a noise level per
    accelerometer with the plant's model known, as the state estimator knows it).
    """
    from .live import live_controller
    from .scenario import control_steps

    _, _, h = control_steps(sc, plant.params.timestep)
    s = plant.system
    noise = None
    if estimate_sigma and sigma_estimable(sc, s.p):
        sc = replace(sc, noise_std=1.0)  # the core's standard deviations for unit sigma, read for the samples'
        noise = tuple(NoiseLevel(1, model=s, output=j) for j in range(s.p))
    core = live_controller(plant, sc)
    if core.error_bars:
        warm_up(live_controller(plant, sc), h, WARM_UP_S if duration is None else duration)
    identify = plant.scalar and sc.identify
    return Session(core, s.p, h, (s.n, s.c), plant.scalar, duration, clock, identify=identify, noise=noise)


def sigma_estimable(sc, p: int) -> bool:
    """Whether a run of ``sc`` with ``p`` accelerometers gets its sensors' sigma from its samples: not
    stated, error bars on, eps fixed (eps "auto" decides by a sigma known before the run), not
    identifying (the self-tuning estimator estimates its own). With several accelerometers (a chain)
    each gets its own, from its own samples, and the core's covariance is read for them.

    The slider and the chains alike: the noise level knows the plant's model (NoiseLevel's
    ``model``), so the force's share in the samples' differences is subtracted, not regressed. A
    regression on the held force's switches took part of the noise for the force's in a chain's
    closed loop, whose force answers each sample's noise from that sample on (chain2 at 0.05
    m/s^2, 50 runs: sigma-hat/sigma 0.81 at 3 s, the ±2σ held 90 % of the x and 88 % of the xdot
    errors; known: 1.00, 94.8 % and 93.5 %, against 95.1 % and 93.8 % with sigma stated)."""
    return sc.noise_std is None and sc.error_bars and sc.estimator.max_std is None and not sc.identify


# s of the rig's time whose standard-deviation tables are built before a run without --duration
WARM_UP_S = 20.0


def warm_up(core, period: float, duration: float) -> None:
    """Step a throwaway live core with zero samples at the instants k ``period`` of ``duration`` s.

    The estimators carry their standard deviations through a table per process, a row per sample
    (numerics/uncertainty.py and general_uncertainty.py, grown by numerics/table_growth.py), and the
    slider's its step matrices through tables per window age (numerics/tables.py, 512 ages at a
    time). Built here first, before the controller listens, the run only reads them; past
    ``duration`` the std tables grow a row or two per sample, after each reply
    (:meth:`Session.record_pending`).
    """
    zero = 0.0 if core.scalar else [0.0] * core.sensors
    for k in range(round(duration / period) + 1):
        core.step(k * period, zero)


def reference_at(plant, sc, t: np.ndarray) -> dict[str, np.ndarray]:
    """The reference at the instants ``t`` (s): the slider's x*, xdot*, int x* (m, m/s, m*s); a chain's
    state x* (K, n) under "x"."""
    if plant.scalar:
        ref = sc.reference_trajectory()(np.asarray(t, dtype=float))
        return {"x": ref.x, "xdot": ref.xdot, "x_int": ref.x_int}
    from ..numerics.flatness import FlatTracking

    system = plant.system
    poles = (sc.poles[0],) * (system.n + 1)
    track = FlatTracking(system.A, system.B, distance=sc.distance, duration=sc.move_duration, poles=poles)
    return {"x": track(np.asarray(t, dtype=float)).x}


def traffic_lines(counts: dict[str, int], accepted: int, record: Record) -> list[str]:
    """The run's traffic and timing, one line each, as the command prints them and the recording keeps them."""
    lines = [
        f"samples taken: {accepted} (control instants recorded: {record.rows}, of them filled: "
        f"{int(record['filled'].sum()) if record.rows else 0})"
    ]
    bad = {k: v for k, v in counts.items() if v}
    lines.append("traffic refused or remarked: " + (", ".join(f"{k} {v}" for k, v in bad.items()) or "none"))
    answer = record["latency_s"] if record.rows else np.empty(0)
    answer = answer[np.isfinite(answer)]
    if answer.size:
        p50, p99 = np.percentile(answer, [50, 99])
        lines.append(
            f"time from a sample's arrival to its reply: median {p50 * 1e6:.0f} µs, 99th percentile "
            f"{p99 * 1e6:.0f} µs, max {answer.max() * 1e6:.0f} µs"
        )
    arrived = record["arrived_s"] if record.rows else np.empty(0)
    gaps = np.diff(arrived[np.isfinite(arrived)])
    if gaps.size:
        p50, p99 = np.percentile(gaps, [50, 99])
        lines.append(
            f"time between samples' arrivals: median {p50 * 1e3:.3g} ms, 99th percentile {p99 * 1e3:.3g} ms, "
            f"max {gaps.max() * 1e3:.3g} ms"
        )
    return lines
