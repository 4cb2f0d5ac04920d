"""A run streamed to a Rerun viewer as it goes: :class:`LiveStream`, and a viewer on loopback to stream to.

The live stream carries the paper's panels (the same entity paths, styles and blueprint as the
file :func:`~accfb_mujoco.recording.figure.write` writes) for every n-th instant of the run:
about 60 per second of the run, what a viewer draws; the file keeps every instant. The loop hands
its views to :meth:`LiveStream.put`, which only queues them: a process of the stream's own sends
them (``send_columns``), so that the loop's instants are not held up by Rerun's logging.

The viewer started by :func:`spawn_viewer` listens on 127.0.0.1 only (``rerun --bind``); Rerun's
own ``rr.spawn()`` and ``rr.serve_grpc()`` would listen on every interface.

Run:  accfb-sim --realtime --spawn --duration 10
"""

from __future__ import annotations

import json
import multiprocessing
import os
import queue
import signal
import socket
import subprocess
import sys
import urllib.parse

import numpy as np
import rerun as rr

from . import chain
from .figure import blueprint, series_of
from .scene import log_chain_scene, log_scene
from .styles import COLORS, WIDTHS, line_color
from .viewer import BIND, ViewerError, check_display
from .writer import CONFIG_ENTITY, SUMMARY_ENTITY, log_config, log_scalars

READY_TIMEOUT_S = 60.0  # s the stream's process may take to start (its imports, on a loaded machine)
LIVE_NOTE = "live stream: every {every}th instant, {rate:.1f} per second of the run (the file has every instant)"


def grpc_url(address: str) -> str:
    """A viewer's gRPC address as Rerun takes it: ``HOST:PORT`` (or a ``rerun+http://`` URL as it is)."""
    if "://" in address:
        return address
    host, sep, port = address.rpartition(":")
    if not (sep and host and port.isdigit() and 0 < int(port) < 65536):
        raise ValueError(
            f"--connect takes HOST:PORT (a running viewer's gRPC port, e.g. 127.0.0.1:9876), got {address!r}"
        )
    return f"rerun+http://{host}:{port}/proxy"


# a client's HTTP/2 connection preface and an empty SETTINGS frame: a gRPC server (Rerun's viewer)
# answers with its own SETTINGS frame (frame type 4, the header's fourth byte) before anything else
H2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 4, 0, 0, 0, 0, 0])


def check_viewer(url: str, timeout: float = 2.0) -> None:
    """Raise :class:`~accfb_mujoco.recording.viewer.ViewerError` (one line) where no Rerun viewer
    answers at the viewer's address ``url`` (:func:`grpc_url`'s): nothing accepts a connection
    there, or what does is not a gRPC server (no HTTP/2 answer within ``timeout`` s). Rerun's SDK
    would keep the views and retry, and the command would wait for its stream's close (120 s)
    before it said so."""
    parts = urllib.parse.urlsplit(url)
    host, port = parts.hostname, parts.port
    if host is None or port is None:
        return
    start = f"start one there (rerun --bind 127.0.0.1 --port {port}) or use --spawn"
    try:
        with socket.create_connection((host, port), timeout=timeout) as conn:
            conn.sendall(H2_PREFACE)
            answer = b""
            try:
                while len(answer) < 9:
                    got = conn.recv(64)
                    if not got:
                        break
                    answer += got
            except OSError:  # timed out, or reset
                pass
    except OSError as exc:
        why = exc.strerror or type(exc).__name__
        raise ViewerError(f"no Rerun viewer listens at {host}:{port} ({why}): {start}") from None
    if len(answer) < 9 or answer[3] != 4:
        raise ViewerError(
            f"what listens at {host}:{port} is not a Rerun viewer (no gRPC answer within {timeout:g} s): {start}"
        )


def free_port() -> int:
    """A TCP port free on loopback now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((BIND, 0))
        return int(s.getsockname()[1])


def spawn_viewer() -> tuple[subprocess.Popen, str]:
    """Start a Rerun viewer listening on 127.0.0.1 only, on a free port; (its process, its gRPC URL).

    Raises :class:`~accfb_mujoco.recording.viewer.ViewerError` where there is no display.
    """
    check_display()
    port = free_port()
    command = [sys.executable, "-m", "rerun", "--bind", BIND, "--port", str(port)]
    try:
        process = subprocess.Popen(
            command,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
    except OSError as exc:
        raise ViewerError(f"cannot start the Rerun viewer: {exc.strerror or exc}") from None
    return process, f"rerun+http://{BIND}:{port}/proxy"


class LiveSender:
    """Sends a run's views to ``rec`` (a RecordingStream connected to a viewer, or any sink).

    :meth:`send` logs a view of some instants: a :class:`~accfb_mujoco.simulation.trace.Trace` of
    them (what the file writers take), drawn as the slider's figure (:mod:`.figure`:
    ``panels/...``) or a chain's (:mod:`.chain`: ``state/<joint>/...``), under their blueprints (a
    chain's is made from ``layout_trace``, the run's trace or one like it, for its y-ranges); or a
    dict of series {entity: (t, values)} (what a rig's recordings hold: :mod:`.udp`), logged as
    they are, styled by their role. ``layout``: a blueprint to send instead (a picklable callable
    of no arguments that makes one, for the stream's own process), or False: none (a stream that
    joins another's recording, and keeps its layout). ``texts``: the entities of the
    configuration and of the closing text (the figure's by default; a rig's own). :meth:`close`
    logs the closing text (the timing) and ends the stream.
    """

    def __init__(
        self,
        rec: rr.RecordingStream,
        config: dict,
        note: str,
        layout_trace=None,
        layout=None,
        texts: tuple[str, str] = (CONFIG_ENTITY, SUMMARY_ENTITY),
    ) -> None:
        self.rec, self.note, self.chain = rec, note, layout_trace is not None
        self.texts = texts
        if layout is False:
            pass  # it joins another stream's recording, whose layout it keeps
        elif layout is not None:
            rec.send_blueprint(layout())
        elif self.chain:
            rec.send_blueprint(chain.blueprint(layout_trace))
        else:
            rec.send_blueprint(blueprint(None, 0, (config.get("plant") or {}).get("geometry")))
        if texts == (CONFIG_ENTITY, SUMMARY_ENTITY):
            log_config(rec, config, f"{note}\n\nrunning ...")
        else:
            rec.log(texts[0], rr.TextDocument(json.dumps(config, indent=2), media_type="text/plain"), static=True)
            self._text(f"{note}\n\nrunning ...")
        self._styled: set[str] = set()
        self._sensors = tuple(config.get("sensors") or ())  # the model's accelerometers (their sigma-hat colours)

    def send(self, tr) -> None:
        rec = self.rec
        if isinstance(tr, dict):
            self._series(tr)
            return
        if self.chain:
            series = chain.series_of(tr)
            for k, j in enumerate(tr.config["joints"]):  # the true initial state, not the view's first instant
                for entity, value in (("initial_position", tr.x0[k]), ("initial_velocity", tr.xdot0[k])):
                    series[f"state/{j}/{entity}/true"] = (tr.t, np.full(tr.t.size, float(value)))
        else:
            series = series_of(tr.view())
        self._series(series)
        if self.chain:
            log_chain_scene(rec, tr)
        else:
            log_scene(rec, tr.view())

    def _series(self, series: dict) -> None:
        for path, (t, values) in series.items():
            if path not in self._styled:
                self.rec.log(path, _style(path, self._sensors), static=True)
                self._styled.add(path)
            log_scalars(self.rec, path, np.asarray(t, dtype=float), np.asarray(values, dtype=float))

    def _text(self, text: str) -> None:
        self.rec.log(self.texts[1], rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)

    def close(self, summary: str = "") -> None:
        self._text(f"{self.note}\n\n{summary}")
        self.rec.flush()
        self.rec.disconnect()


def _serve(url: str, application_id: str, config: dict, note: str, layout_trace, views, results, options) -> None:
    """The stream's own process: connect to the viewer, send each view until ("close", summary)."""
    if hasattr(os, "sched_getscheduler") and os.sched_getscheduler(0) != os.SCHED_OTHER:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))  # a real-time parent's priority is not for this
    rec = rr.RecordingStream(application_id, recording_id=options.pop("recording_id", None))
    rec.connect_grpc(url)
    sender = LiveSender(rec, config, note, layout_trace, **options)
    results.put("ready")  # imported and connected: the run may start
    sent, error = 0, None
    while True:
        item = views.get()
        if isinstance(item, tuple):  # ("close", summary)
            break
        if error is not None:
            continue  # the viewer went away: the run goes on, its file is complete
        try:
            sender.send(item)
            sent += 1
        except Exception as exc:  # noqa: BLE001  (reported by the command, never raised into the loop)
            error = f"{type(exc).__name__}: {exc}"
    try:
        sender.close(item[1])
    except Exception as exc:  # noqa: BLE001
        error = error or f"{type(exc).__name__}: {exc}"
    results.put((sent, error))


class LiveStream:
    """A run streamed to the viewer at ``url`` by a process of its own (:class:`LiveSender` there).

    The loop's :meth:`put` only queues a view (it is pickled by the queue's feeder thread): the
    logging (about 7 ms of Rerun calls per view here) runs in the other process, so it neither
    holds this process's GIL nor takes its CPU time while the loop waits for it. The process
    ignores Ctrl-C (SIGINT is blocked when it starts): the command stops the run and closes the
    stream. It is started, and has connected, when the constructor returns. :meth:`close` sends
    the closing ``summary`` and waits for the process: then :attr:`sent` (views sent) and
    :attr:`error` (None, or why the stream failed) are known. ``recording_id``: the viewer merges
    the streams (and files) of one recording id into one recording (a rig's two sides);
    ``layout``, ``texts``: :class:`LiveSender`'s.
    """

    def __init__(
        self,
        url: str,
        application_id: str,
        config: dict,
        note: str,
        layout_trace=None,
        *,
        recording_id: str | None = None,
        layout=None,
        texts: tuple[str, str] | None = None,
    ) -> None:
        ctx = multiprocessing.get_context("spawn")
        self._views, self._results = ctx.Queue(), ctx.Queue()
        options = {"recording_id": recording_id, "layout": layout} | ({} if texts is None else {"texts": texts})
        args = (url, application_id, config, note, layout_trace, self._views, self._results, options)
        self._process = ctx.Process(target=_serve, args=args, name="accfb live stream", daemon=True)
        blocked = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})  # inherited by the process
        try:
            self._process.start()
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
        self.sent = 0
        self.error: str | None = None
        try:  # its start (imports, connection) would otherwise take the CPU from the run's first instants
            ready = self._results.get(timeout=READY_TIMEOUT_S)
        except queue.Empty:
            ready = None
        if ready != "ready":
            self._process.kill()
            raise ViewerError(f"the live stream to {url} did not start within {READY_TIMEOUT_S:g} s")

    def put(self, view) -> None:
        """Queue a view for the stream (cheap: the loop does no logging)."""
        self._views.put(view)

    def close(self, summary: str = "", timeout: float = 120.0) -> None:
        """Send what is queued and the closing ``summary`` (Markdown), and end the stream."""
        self._views.put(("close", summary))
        try:
            self.sent, self.error = self._results.get(timeout=timeout)
        except queue.Empty:
            self.error = f"the stream's process did not finish within {timeout:g} s"
        self._process.join(timeout=10.0)
        if self._process.is_alive():
            self._process.kill()


def _style(path: str, sensors=()):
    """A series' style, as the file writers give it (by its role, the last part of its path; a sensor's
    sigma-hat by its place among ``sensors``)."""
    role = path.rsplit("/", 1)[-1]
    role = "reference" if path.startswith("reference/") else role
    if role == "dropped":
        return rr.SeriesPoints(names="dropped sample", colors=COLORS[role], markers="cross", marker_sizes=6.0)
    color = line_color(path, role, COLORS["true"], sensors)
    return rr.SeriesLines(names=role, colors=color, widths=WIDTHS.get(role, 1.5))
