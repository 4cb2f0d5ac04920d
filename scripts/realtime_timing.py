"""The 1 kHz real-time loop's timing, measured reproducibly: ``accfb-sim --realtime`` with and without its live stream.

Each configuration runs the command itself (a process of its own) for ``--seconds`` s of the
slider at 1 kHz and reads the timing it recorded (the recording's ``realtime`` entry): the
achieved control period, the step latency's 50th and 99th percentiles and maximum, and the
deadline misses. The stream goes to a headless Rerun gRPC server on a free loopback port
(``rerun --serve-grpc``, started and stopped here), so no display is needed. With ``--fifo`` each
run also goes at a real-time priority (SCHED_FIFO 10, what ``chrt -f 10`` gives: root or
CAP_SYS_NICE); the table says which priority each run actually got, read from the running
process, and the machine's load average before each run (other processes share the cores).

Run:  python scripts/realtime_timing.py --seconds 10 --fifo
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import rerun_cli

from accfb_mujoco import recording

FIFO_PRIORITY = 10


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def policy_of(pid: int) -> str:
    """The scheduling policy and priority of the process ``pid``, as chrt names them."""
    try:
        policy = os.sched_getscheduler(pid)
        priority = os.sched_getparam(pid).sched_priority
    except OSError:
        return "unknown (the process ended first)"
    if policy == os.SCHED_FIFO:
        return f"SCHED_FIFO {priority}"
    return f"SCHED_OTHER, nice {os.getpriority(os.PRIO_PROCESS, pid)}"


def _fifo() -> None:  # in the child, before it runs the command
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(FIFO_PRIORITY))


def run_once(seconds: float, out: Path, viewer: str | None, fifo: bool) -> dict:
    """One ``accfb-sim --realtime`` run; its recorded timing, the priority it ran at and the load before it."""
    command = [sys.executable, "-c", "import sys; from accfb_mujoco.cli.entry import sim; sys.exit(sim())"]
    command += ["--realtime", "--duration", f"{seconds:g}", "--out", str(out)]
    if viewer is not None:
        command += ["--connect", viewer]
    load = os.getloadavg()[0]
    process = subprocess.Popen(
        command,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_fifo if fifo else None,  # noqa: PLW1509  (a single-threaded parent)
    )
    process.stderr.readline()  # "running ... paced to the wall clock": the run has started
    got = policy_of(process.pid)
    stdout, stderr = process.communicate(timeout=seconds * 20 + 300)
    if process.returncode != 0:
        raise SystemExit(f"realtime_timing.py: accfb-sim failed: {stderr.strip() or stdout.strip()}")
    timing = recording.load(out).config["realtime"]
    return timing | {"priority": got, "load": load}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="realtime_timing.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=10.0, help="length of each run in s (default 10)")
    p.add_argument("--fifo", action="store_true", help=f"also run each at SCHED_FIFO {FIFO_PRIORITY} (chrt -f)")
    p.add_argument("--repeat", type=int, default=1, help="runs of each configuration (default 1)")
    args = p.parse_args(argv)
    if not args.seconds > 0 or args.repeat < 1:
        p.error("--seconds must be > 0 and --repeat >= 1")
    if args.fifo:
        try:  # can this user have it? (asked of a child that exits at once)
            subprocess.run([sys.executable, "-c", "pass"], preexec_fn=_fifo, check=True)  # noqa: PLW1509
        except (subprocess.SubprocessError, OSError):
            print("realtime_timing.py: SCHED_FIFO refused (needs root or CAP_SYS_NICE): normal priority only")
            args.fifo = False
    port = free_port()
    binary = Path(rerun_cli.__file__).parent / "rerun"  # the binary: killing the wrapper would leave it running
    server = subprocess.Popen(
        [str(binary), "--serve-grpc", "--bind", "127.0.0.1", "--port", str(port)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    rows = []
    try:
        with tempfile.TemporaryDirectory(prefix="realtime_timing_") as work:
            for fifo in (False, True) if args.fifo else (False,):
                for viewer in (None, f"127.0.0.1:{port}"):
                    for _ in range(args.repeat):
                        out = Path(work) / f"run{len(rows)}.rrd"
                        timing = run_once(args.seconds, out, viewer, fifo)
                        rows.append(("streaming (--connect)" if viewer else "no stream", timing))
                        print(_row(*rows[-1]), flush=True)  # as it goes: a run takes --seconds s
    finally:
        server.kill()
        server.wait()
    print()
    print(f"{args.seconds:g} s at 1 kHz, the slider, {os.cpu_count()} cores (load average before each run):")
    print()
    print("| run | priority | load | achieved period | step latency p50 / p99 / max | deadline misses |")
    print("|---|---|---:|---|---|---:|")
    for name, timing in rows:
        print(_row(name, timing))
    return 0


def _row(name: str, t: dict) -> str:
    ms = 1e3
    return (
        f"| {name} | {t['priority']} | {t['load']:.1f} | {t['achieved_period'] * ms:.3f} ms | "
        f"{t['latency_p50'] * ms:.3f} / {t['latency_p99'] * ms:.2f} / {t['latency_max'] * ms:.1f} ms | "
        f"{t['misses']} of {t['instants']} ({100 * t['miss_rate']:.2f} %) |"
    )


if __name__ == "__main__":
    sys.exit(main())
