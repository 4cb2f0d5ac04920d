"""A rig's two sides streamed live: every n-th control instant of what each records, as it happens.

:class:`ControllerViews` (``accfb-control``: called after each reply) and :class:`RigViews`
(``accfb-rig``: called after each instant) hand a live stream
(:class:`~accfb_mujoco.recording.live.LiveStream`) the series their recordings hold
(:mod:`~accfb_mujoco.recording.udp`) at every ``every``-th control instant, once they have
``rows`` of them: about :data:`~accfb_mujoco.simulation.realtime.LIVE_RATE_HZ` instants per second
of the run, as ``accfb-sim --realtime`` streams. The files keep every instant. Streamed to one
viewer under one recording id, the controller's estimates and the rig's truth share the panels.

Run:  accfb-control --listen 127.0.0.1:5005 --duration 10 --spawn --out recordings/udp_control.rrd
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import fields, replace

import numpy as np

from .realtime import LIVE_ROWS


def kept(start: int, stop: int, every: int) -> np.ndarray:
    """The instants k in [start, stop) that the live stream carries: k = 0, every, 2 every, ..."""
    first = -(-start // every) * every
    return np.arange(first, stop, every)


def _only(series: dict, t_kept: np.ndarray) -> dict:
    """``series`` at the instants ``t_kept`` only (each series keeps those of its own instants)."""
    out = {}
    for path, (t, values) in series.items():
        at = np.isin(t, t_kept)
        if at.any():
            out[path] = (t[at], values[at])
    return out


class ControllerViews:
    """``observe(session)`` for :func:`~accfb_mujoco.simulation.udp_controller.serve`: the new rows of the
    session's record, every ``every``-th, through ``series_of`` (a record -> the recording's series),
    to ``send``, ``rows`` at a time (:meth:`flush`: the rest, at the end).

    A series made of differences of rows (the arrival intervals) is made from the row before the
    new ones on, then kept at the kept instants: it is the file's, at those instants.
    """

    def __init__(
        self, send: Callable[[dict], None], series_of: Callable[[object], dict], every: int, rows: int = LIVE_ROWS
    ) -> None:
        self.send, self.series_of, self.every, self.rows = send, series_of, every, rows
        self.done = 0  # rows handed over

    def __call__(self, session) -> None:
        if kept(self.done, session.record.rows, self.every).size >= self.rows:
            self.flush(session)

    def flush(self, session) -> None:
        record, start = session.record, self.done
        stop = record.rows
        at = kept(start, stop, self.every)
        self.done = stop
        if not at.size:
            return
        first = max(start - 1, 0)
        part = record.take(first, stop)
        self.send(_only(self.series_of(part), part["t"][at - first]))


class RigViews:
    """``observe(k, run)`` for :func:`~accfb_mujoco.simulation.udp_rig.run_rig`: the rig's truth at every
    ``every``-th instant, through ``series_of`` (a run of those instants and the run's initial
    state -> the recording's series), to ``send``, ``rows`` at a time (the last ones when the run ends)."""

    def __init__(
        self, send: Callable[[dict], None], series_of: Callable[..., dict], every: int, rows: int = LIVE_ROWS
    ) -> None:
        self.send, self.series_of, self.every, self.rows = send, series_of, every, rows
        self.done = 0  # instants handed over

    def __call__(self, k: int, run) -> None:
        at = kept(self.done, k + 1, self.every)
        if at.size < self.rows and k + 1 < run.t.size:
            return
        self.done = k + 1
        if not at.size:
            return
        arrays = {f.name: getattr(run, f.name)[at] for f in fields(run) if isinstance(getattr(run, f.name), np.ndarray)}
        self.send(self.series_of(replace(run, **arrays), initial=(run.q[0], run.qdot[0])))
