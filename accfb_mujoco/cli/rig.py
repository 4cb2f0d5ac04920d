"""``accfb-rig``: MuJoCo standing in for a rig, talking to ``accfb-control`` over UDP.

It sends the model's accelerometer samples and applies the forces the controller replies with
(docs/udp.md), paced by the wall clock or in lock-step, and records the truth.

Run:  accfb-control --listen 127.0.0.1:5005 --duration 2 --out recordings/udp_control.rrd
      accfb-rig --connect 127.0.0.1:5005 --duration 2 --lockstep --out recordings/udp_rig.rrd
"""

from __future__ import annotations

import argparse
import functools
import sys
from pathlib import Path

import numpy as np

from ..recording import udp as udp_recording
from ..simulation import messages
from ..simulation.plant import load_plant
from ..simulation.realtime import live_every
from ..simulation.scenario import CHAIN_DURATION, Scenario, SettingError, control_steps
from ..simulation.udp_live import RigViews
from ..simulation.udp_rig import run_rig
from . import options
from .common import (
    EXIT_DONE,
    EXIT_USAGE,
    Parser,
    UsageError,
    check_not_inputs,
    check_writable,
    finite,
    run_command,
    udp_socket,
)
from .control import add_viewer_options, address, close_stream, open_stream
from .inputs import check_out_name, default, option_of, scenario
from .progress import ProgressBar

PROG = "accfb-rig"
DEFAULT_TIMEOUT_S = 1.0


def build_parser() -> argparse.ArgumentParser:
    p = Parser(
        prog=PROG,
        description=(
            "Stand in for a rig over UDP (docs/udp.md): simulate the model in MuJoCo, send its accelerometer "
            "samples to accfb-control and hold the forces it replies with, from the next sample on (a reply that "
            "misses its sample leaves the previous force held). Paced by the wall clock, or with --lockstep "
            "waiting for each reply (as fast as possible, deterministic: the offline run, sample for sample). "
            "--noise-std adds white Gaussian noise to the samples it sends, drawn with --seed as accfb-sim draws "
            "it (there is no --noise-snr: an SNR is set against the closed loop's noise-free signal, which "
            "depends on the controller at the other end). "
            f"Records the truth. Exit status: {EXIT_DONE} done, {EXIT_USAGE} a bad input."
        ),
    )
    add = p.add_argument
    add("--connect", metavar="HOST:PORT", type=address("--connect"), required=True, help="accfb-control's address")
    add("--out", metavar="FILE.rrd", required=True, help="the recording of the rig's truth")
    add(
        "--recording-id",
        metavar="ID",
        help="the recording id, shared with accfb-control's so that the two files open as one (default: udp-PORT)",
    )
    add(
        "--lockstep",
        action="store_true",
        help="wait for each reply before stepping (up to --timeout), instead of pacing by the wall clock",
    )
    add(
        "--timeout",
        metavar="S",
        type=finite("--timeout"),
        default=DEFAULT_TIMEOUT_S,
        help="with --lockstep: how long to wait for a reply, in s, before holding the previous force (not when "
        "the controller's address refuses: nothing listens there, so no reply can come)",
    )
    options.add_model(p)
    options.add(
        p,
        "--duration",
        default=None,
        absent=f"{default('duration'):g} s for the slider, {CHAIN_DURATION:g} s for a chain",
    )
    options.add_control_period(p)
    options.add(p, "--accel-bias")
    options.add(p, "--noise-std", absent="noise-free")
    options.add(p, "--drop-rate")
    options.add(p, "--seed")
    add_viewer_options(add, ("--viewer",))
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    messages.install(PROG)

    def body() -> str:
        host, port = args.connect
        if port == 0:
            raise UsageError("--connect needs the controller's port, not 0")
        if not 0 < args.timeout <= 3600:
            raise UsageError(f"--timeout must be a time in (0, 3600] s, got {args.timeout:g}")
        out = Path(args.out)
        check_out_name(out)
        check_writable(out)
        check_not_inputs({"--out": out}, {"--model": args.model})
        plant = load_plant(args.model)
        duration = args.duration
        if duration is None:
            duration = default("duration") if plant.scalar else CHAIN_DURATION
        sc = scenario(
            duration=duration,
            control_period=args.control_period,
            accel_bias=args.accel_bias,
            noise_std=args.noise_std,
            drop_rate=args.drop_rate,
            seed=args.seed,
        )
        try:
            nstep, _, _ = control_steps(sc, plant.params.timestep)
        except SettingError as exc:
            raise UsageError(f"{option_of(exc.field)}: {exc}") from None
        recording_id = args.recording_id or f"udp-{port}"
        period = nstep * plant.params.timestep
        stream, streaming = _stream(args, plant, sc.duration, period, recording_id)
        if streaming:
            print(streaming, file=sys.stderr, flush=True)
        views = None if stream is None else RigViews(stream.put, udp_recording.rig_series, live_every(period))
        sock = udp_socket("--connect", host, port, listen=False)
        with sock:
            bar = ProgressBar("rig", enabled=False if args.lockstep else None)
            run = run_rig(
                plant,
                sc.duration,
                nstep,
                sock,
                lockstep=args.lockstep,
                timeout=args.timeout,
                drop_rate=sc.drop_rate,
                seed=sc.seed,
                accel_bias=sc.accel_bias,
                noise_std=sc.noise_std or 0.0,
                progress=bar,
                observe=views,
            )
            bar.close()
        counts = run.counts
        lines = [
            f"samples sent: {int(run.sent.sum())} of {run.t.size}; answered in time: {int(run.answered.sum())} of "
            f"{int(run.sent[:-1].sum())} awaited (the last sample's reply is not)",
            f"replies late: {counts['late']}, samples unanswered: {counts['unanswered']}, foreign datagrams: "
            f"{counts['foreign']}, overruns of the schedule: {counts['overruns']}",
        ]
        if not run.answered.any():
            why = " (the port refused the samples)" if counts["refused"] else ""
            print(
                f"{PROG}: warning: no reply came from {host}:{port}{why}: is accfb-control listening there? "
                "The rig held 0 N throughout",
                file=sys.stderr,
            )
        config = dict(run.config, command=PROG, connect=f"{host}:{port}", scenario=_as_dict(sc))
        series = udp_recording.rig_series(run)
        chain = None
        if not plant.scalar:
            chain = {
                "joints": plant.params.joint_names,
                "sensors": plant.params.sensor_names,
                "controlled": plant.n_carts - 1,
                "geometry": plant.layout,
            }
        summary = "\n".join(f"- {line}" for line in lines)
        banded = bool(sc.noise_std)  # its controller, told the sensor's sigma, draws the ±2σ: the same layout
        udp_recording.write(out, series, config, recording_id, summary, chain, side="rig", banded=banded)
        streamed = close_stream(PROG, stream, summary)
        return "\n".join([f"wrote {out} (recording id {recording_id})", *lines, *streamed])

    return run_command(PROG, body)


def _stream(args, plant, duration: float, period: float, recording_id: str):
    """The live stream of the rig's truth. Into a running viewer (--viewer) it joins the controller's
    recording and keeps its layout; a viewer of its own (--spawn) gets the file's (the paper's ranges)."""
    layout = False
    if args.spawn:
        ends = {"rig/force_held": (np.array([0.0, duration]), np.zeros(2))}  # the time axis: the whole run
        chain = None
        if not plant.scalar:
            p_ = plant.params
            chain = dict(
                joints=p_.joint_names, sensors=p_.sensor_names, controlled=plant.n_carts - 1, geometry=plant.layout
            )
        if args.noise_std:  # as the file's (udp_recording.write): the controller's ±2σ panels
            ends |= udp_recording.band_marks(chain)
        if chain is None:
            layout = functools.partial(udp_recording.slider_blueprint, ends)
        else:
            layout = functools.partial(udp_recording.chain_layout, ends, chain)
    config = {"command": PROG, "connect": "{}:{}".format(*args.connect), "duration_s": duration}
    texts = (udp_recording.RIG_CONFIG, udp_recording.RIG_SUMMARY)
    return open_stream(PROG, args, period, config, recording_id, layout, texts)


def _as_dict(sc: Scenario) -> dict:
    d = sc.as_dict()
    return {k: d[k] for k in ("duration", "control_period", "accel_bias", "noise_std", "drop_rate", "seed")}


if __name__ == "__main__":
    sys.exit(main())
