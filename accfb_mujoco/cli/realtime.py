"""``accfb-sim --realtime``: one run paced to the wall clock, streamed live to a Rerun viewer.

The loop is the offline one, paced (:mod:`accfb_mujoco.simulation.realtime`); the recording on
disk holds every instant, the live stream every n-th (about 60 per second of the run,
:mod:`accfb_mujoco.recording.live`). Ctrl-C stops it: the recording is written complete up to that
instant (a second Ctrl-C ends the command at once, writing nothing). The loop's timing is printed
at the end and kept in the recording (its configuration's ``realtime`` entry and its summary).

Run:  accfb-sim --realtime --duration 10 --spawn
      rerun --bind 127.0.0.1 --port 9876 &  accfb-sim --realtime --connect 127.0.0.1:9876
"""

from __future__ import annotations

import signal
import sys
from pathlib import Path

from .. import interrupts, recording
from ..numerics import metrics
from ..recording import live
from ..simulation.loop import simulate_trace
from ..simulation.plant import Plant
from ..simulation.realtime import Pacer, live_every, run_realtime, view_config
from ..simulation.scenario import Scenario, control_steps
from .common import UsageError, viewer_url

SWITCH_INTERVAL_S = 2e-4  # the GIL's hand-over interval during the run: a queue's feeder thread yields within it


def add_options(add) -> None:
    """accfb-sim's --realtime and --connect."""
    add(
        "--realtime",
        action="store_true",
        help="run one closed loop paced to the wall clock, streamed live to a Rerun viewer with --spawn (one "
        "started on 127.0.0.1) or --connect; the live stream carries about 60 instants per second of the run, "
        "the recording (--out; default realtime.rrd in --out-dir, a chain's MODEL.rrd) every instant; prints "
        "the loop's timing (achieved period, step latency, deadline misses); Ctrl-C stops it with the "
        "recording complete to that instant (docs/live.md)",
    )
    add(
        "--connect",
        metavar="HOST:PORT",
        help="with --realtime: stream to the Rerun viewer whose gRPC server listens there (start one with "
        "rerun --bind 127.0.0.1 --port 9876, then --connect 127.0.0.1:9876)",
    )


def check_options(args) -> None:
    """Refuse --connect without --realtime, and --spawn with --connect."""
    if args.connect is not None and not args.realtime:
        raise UsageError("--connect streams a --realtime run: add --realtime")
    if args.realtime and args.connect is not None and args.spawn:
        raise UsageError("--realtime streams to one viewer: give --spawn or --connect, not both")
    if args.connect is not None:
        try:
            live.grpc_url(args.connect)
        except ValueError as exc:
            raise UsageError(str(exc)) from None


def default_out(args) -> Path:
    return Path(args.out) if args.out else Path(args.out_dir) / "realtime.rrd"


def _stream(args, plant: Plant, sc: Scenario, out: Path, note: str) -> live.LiveStream | None:
    """The live stream to the viewer --spawn starts or --connect names, or None."""
    if not (args.spawn or args.connect is not None):
        return None
    url = viewer_url(args.spawn, args.connect, "--connect")
    # a chain's blueprint fits its y-ranges to a run: the same run, offline (a second or two)
    layout = None if plant.scalar else simulate_trace(plant, sc)
    return live.LiveStream(url, recording.app_id("live", out), view_config(plant, sc), note, layout)


def paced(prog: str, args, plant: Plant, sc: Scenario, out: Path):
    """Run ``sc`` paced and streamed: (the :class:`RealtimeRun`, the stream or None, the stream's note).

    The first Ctrl-C stops the run at the current instant (the recording is then complete up to
    it); a second one ends the command at once, as any signal does (nothing is written).
    """
    _, _, period = control_steps(sc, plant.params.timestep)
    every = live_every(period)
    note = live.LIVE_NOTE.format(every=every, rate=1.0 / (every * period))
    stream = _stream(args, plant, sc, out, note)
    holder: list[Pacer] = []

    def on_sigint(signum, frame) -> None:
        if holder and holder[0].stopped_at is None:
            holder[0].stop()
        else:
            raise interrupts.Interrupted(signum)

    def on_start(pacer: Pacer) -> None:
        holder.append(pacer)
        print(
            f"{prog}: running {sc.duration:g} s paced to the wall clock; Ctrl-C stops it", file=sys.stderr, flush=True
        )

    previous, interval = signal.signal(signal.SIGINT, on_sigint), sys.getswitchinterval()
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    try:
        result = run_realtime(plant, sc, send=None if stream is None else stream.put, on_start=on_start)
    finally:
        sys.setswitchinterval(interval)
        signal.signal(signal.SIGINT, previous)
    return result, stream, note


def closing_lines(prog: str, result, stream, note: str, summary: str) -> list[str]:
    """The stream closed with ``summary``; the lines that report the stream, the stop and the timing."""
    lines = []
    if stream is not None:
        stream.close(summary)
        lines.append(f"{note}: {stream.sent} views sent")
        if stream.error is not None:
            lines.append(f"{prog}: warning: the live stream failed ({stream.error}); the recording is complete")
    if result.stopped_at_s is not None:
        lines.append(stopped_line(result))
    return lines + result.timing.lines()


def stopped_line(result) -> str:
    return f"stopped by Ctrl-C: the recording holds 0 to {result.stopped_at_s:g} s"


def timing_markdown(result) -> str:
    text = "Loop timing (wall clock):\n\n" + "\n".join(f"- {line}" for line in result.timing.lines())
    return text + (f"\n\n{stopped_line(result)}" if result.stopped_at_s is not None else "")


def run(prog: str, args, plant: Plant, sc: Scenario, out: Path) -> tuple[str, bool]:
    """The slider: run ``sc`` paced and streamed, write ``out``; (the text to print, whether it diverged)."""
    result, stream, note = paced(prog, args, plant, sc, out)
    view = result.trace.view()
    table = metrics.markdown_table({"realtime": metrics.error_figures(view)})
    summary = f"{table}\n\n{timing_markdown(result)}"
    recording.write(view, out, summary=summary)
    lines = [f"wrote {out}", *closing_lines(prog, result, stream, note, summary)]
    return "\n".join(lines) + "\n\n" + table, bool(result.trace.config.get("diverged_runs"))


def run_chain(prog: str, args, plant: Plant, sc: Scenario, out: Path):
    """A chain: run ``sc`` paced and streamed; (its trace, to record as any chain's, and the lines
    to print before the figures: the stream, the stop and the timing)."""
    result, stream, note = paced(prog, args, plant, sc, out)
    return result.trace, closing_lines(prog, result, stream, note, timing_markdown(result))
