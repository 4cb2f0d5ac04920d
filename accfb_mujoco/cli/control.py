"""``accfb-control``: the estimator and the controller for a rig on the other end of a UDP socket.

It answers each sample datagram of the rig with the force to hold from the rig's next sample
(docs/udp.md), until ``--duration`` s of the rig's time or Ctrl-C, then writes what it saw.

Run:  accfb-control --listen 127.0.0.1:5005 --duration 2 --out recordings/udp_control.rrd
      accfb-rig --connect 127.0.0.1:5005 --duration 2 --lockstep --out recordings/udp_rig.rrd
"""

from __future__ import annotations

import argparse
import functools
import ipaddress
import sys
from argparse import Namespace
from pathlib import Path

import numpy as np

from .. import interrupts as signals
from ..recording import live
from ..recording import udp as udp_recording
from ..recording.viewer import ViewerError
from ..simulation import messages
from ..simulation.plant import load_plant
from ..simulation.realtime import live_every
from ..simulation.scenario import SettingError
from ..simulation.udp_controller import reference_at, serve, session_for, traffic_lines
from ..simulation.udp_live import ControllerViews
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
    viewer_url,
)
from .inputs import (
    chain_scenario,
    check_out_name,
    check_runs,
    default,
    identification_fields,
    option_of,
    scenario,
)

PROG = "accfb-control"
DEFAULT_TIMEOUT_S = 1.0


def address(option: str):
    """An argparse type: ``HOST:PORT`` or ``PORT`` (host 127.0.0.1), a port 0-65535 (0: any free one)."""

    def parse(text: str) -> tuple[str, int]:
        host, _, port = text.rpartition(":")
        host = host.strip("[]") or "127.0.0.1"
        if not port.isdigit() or not 0 <= int(port) <= 65535:
            raise argparse.ArgumentTypeError(f"{option} must be HOST:PORT with a port 0-65535, got {text!r}")
        return host, int(port)

    return parse


def loopback(host: str) -> bool:
    """Whether ``host`` names this machine only (127.0.0.0/8, ::1, localhost)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def build_parser() -> argparse.ArgumentParser:
    p = Parser(
        prog=PROG,
        description=(
            "Run the estimator and the controller for a rig over UDP (docs/udp.md): each sample datagram "
            "(uint32 sequence, float64 t in s, float64 acceleration in m/s^2 per accelerometer, little-endian) "
            "is answered with the force in N to hold from the rig's next sample (uint32 sequence, float64 force). "
            "Bad traffic (wrong size, non-finite or decreasing t, repeated or late sequence numbers, floods, "
            "silences) is counted, never fatal. Runs until --duration s of the rig's time or Ctrl-C, then writes "
            "the recording. accfb-rig stands in for the rig. Exit status: "
            f"{EXIT_DONE} done (Ctrl-C included), {EXIT_USAGE} a bad input."
        ),
    )
    add = p.add_argument
    add(
        "--listen",
        metavar="HOST:PORT",
        type=address("--listen"),
        required=True,
        help="the UDP address to listen on (a port alone: 127.0.0.1; port 0: any free port, printed on stderr); "
        "an address other than loopback is reachable from other machines, and the command warns",
    )
    add(
        "--bind",
        metavar="HOST",
        help="listen on this host instead of --listen's (0.0.0.0: every interface); it warns, the protocol has "
        "no authentication",
    )
    add("--out", metavar="FILE.rrd", required=True, help="the recording of what the controller saw")
    add(
        "--recording-id",
        metavar="ID",
        help="the recording id, shared with accfb-rig's so that the two files open as one (default: udp-PORT)",
    )
    add(
        "--timeout",
        metavar="S",
        type=finite("--timeout"),
        default=DEFAULT_TIMEOUT_S,
        help="a silence of the rig this long, in s, is counted as a timeout (the controller keeps listening)",
    )
    options.add_model(p)
    options.add(p, "--duration", default=None, absent="until Ctrl-C")
    options.add_control_period(p)
    options.add_estimator(p)
    options.add(p, "--law")
    add(
        "--reference",
        choices=("step", "periodic"),
        default=default("reference"),
        help="'step': a quintic move from 0 and then a hold; 'periodic': out and back, repeated (docs/estimator.md)",
    )
    options.add(p, "--accel-bias")
    add(
        "--noise-std",
        metavar="M_PER_S2",
        type=finite("--noise-std"),
        default=None,
        help="the rig's accelerometer white-noise standard deviation in m/s^2 (>= 0), as stated for its sensor, "
        "the same for every accelerometer: the estimates carry their predicted standard deviations for it (the "
        "recording's ±2σ lines) and --eps auto uses them (default: not stated: the standard deviations are for "
        "the sigma estimated from the samples as they come, each accelerometer's from its own, as "
        "accfb-estimate estimates a log's; --eps auto is refused)",
    )
    options.add(p, "--no-error-bars")
    options.add_identification(p)
    add_viewer_options(add, ("--connect", "--viewer"))
    return p


def add_viewer_options(add, names: tuple[str, ...]) -> None:
    """--spawn and the option (``names``) that streams to a running viewer: accfb-control's and accfb-rig's."""
    add(
        "--spawn",
        action="store_true",
        help="stream the recording's panels live to a Rerun viewer started here on 127.0.0.1 (about 60 instants "
        "per second of the run; the recording keeps every instant); its address is printed on stderr, for the "
        "other command's --viewer (docs/udp.md)",
    )
    add(
        *names,
        dest="viewer",
        metavar="HOST:PORT",
        help="stream the recording's panels live to the Rerun viewer whose gRPC server listens there (rerun --bind "
        "127.0.0.1 --port 9876, then 127.0.0.1:9876); the controller's and the rig's streams share its panels",
    )


def open_stream(prog: str, args, period: float, config: dict, recording_id: str, layout, texts=None):
    """The live stream --spawn or --viewer asks for (or None), and the line that says where it goes."""
    if args.spawn and args.viewer is not None:
        raise UsageError(f"{prog} streams to one viewer: give --spawn or --viewer, not both")
    if not (args.spawn or args.viewer is not None):
        return None, ""
    url = viewer_url(args.spawn, args.viewer, "--viewer")
    every = live_every(period)
    note = live.LIVE_NOTE.format(every=every, rate=1.0 / (every * period))
    try:
        stream = live.LiveStream(
            url, udp_recording.APPLICATION_ID, config, note, recording_id=recording_id, layout=layout, texts=texts
        )
    except ViewerError as exc:
        raise UsageError(str(exc)) from None
    where = url.removeprefix("rerun+http://").removesuffix("/proxy")
    return stream, f"{prog}: streaming live to the Rerun viewer at {where} ({note})"


def close_stream(prog: str, stream, summary: str) -> list[str]:
    """Close the live stream with ``summary``; the lines that report it."""
    if stream is None:
        return []
    stream.close(summary)
    lines = [f"live stream: {stream.sent} views sent"]
    if stream.error is not None:
        lines.append(f"{prog}: warning: the live stream failed ({stream.error}); the recording is complete")
    return lines


# the options a chain's controller honours (any other changed from its default is refused)
CHAIN_OPTIONS = (
    "spawn",
    "viewer",
    "listen",
    "bind",
    "out",
    "recording_id",
    "timeout",
    "model",
    "duration",
    "control_period",
    "accel_bias",
    "noise_std",
    "no_error_bars",
    "eps",  # --eps auto with --max-std only (chain_eps refuses a fixed eps: a chain's is chosen by conditioning)
    "max_std",
)


def _slider_scenario(args, duration: float):
    fields = options.scenario_fields(args, ("--duration", *options.ESTIMATOR, "--law", "--accel-bias")) | dict(
        duration=duration,
        control_period=args.control_period,
        reference=args.reference,
        noise_std=args.noise_std,
        error_bars=args.no_error_bars,  # --no-error-bars (store_false)
        **identification_fields(args),
    )
    return scenario(**fields)


def _check_sigma(sc) -> None:
    """Refuse --eps auto without the sensor's sigma: eps is chosen by a variance known before the run (the
    sigma the samples give comes with them, too late to decide the first estimate's instant). With
    --identify the self-tuning estimator has its own: the identifier's sigma-hat, known from its first
    estimate on, which gates it (nothing is used before)."""
    if sc.estimator.max_std is not None and sc.noise_std is None and not sc.identify:
        raise UsageError(
            "--eps auto needs the rig's accelerometer noise sigma: give --noise-std M_PER_S2 (its white-noise "
            "standard deviation in m/s^2), or --identify (the identifier's sigma-hat)"
        )


def _chain_scenario(args, parser, argv, plant):
    defaults = parser.parse_args(["--listen", "0", "--out", "x.rrd"])
    changed = [k for k in vars(args) if k not in CHAIN_OPTIONS and getattr(args, k) != getattr(defaults, k)]
    if args.equations == "general" and "equations" in changed:
        changed.remove("equations")  # the estimator a chain runs
    if changed:
        refused = ", ".join("--" + k.replace("_", "-") for k in changed)
        raise UsageError(f"{args.model} is not a single slider: a chain's controller does not honour {refused}")
    h = plant.params.timestep
    nstep = 1 if args.control_period is None else round(args.control_period / h)
    if nstep < 1 or abs(nstep * h - (args.control_period or h)) > 1e-9 * h:
        raise UsageError(f"--control-period must be a whole multiple of the model's timestep {h:g} s")
    shared = Namespace(**vars(args), noise_snr=None, drop_rate=0.0, seed=default("seed"), memory_budget=None)
    return chain_scenario(PROG, shared, parser, argv, plant, nstep)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    messages.install(PROG)
    stopped: list[str] = []

    def body() -> str:
        host, port = args.listen
        if args.bind:
            host = args.bind
        if args.duration is not None and not args.duration > 0:
            raise UsageError(f"--duration must be a time > 0 s, got {args.duration:g}")
        if not 0 < args.timeout <= 3600:
            raise UsageError(f"--timeout must be a time in (0, 3600] s, got {args.timeout:g}")
        out = Path(args.out)
        check_out_name(out)
        check_writable(out)
        check_not_inputs({"--out": out}, {"--model": args.model})
        plant = load_plant(args.model)
        if plant.scalar:
            sc = _slider_scenario(args, args.duration if args.duration is not None else default("duration"))
            check_runs(PROG, [sc], args.model)
        else:
            sc = _chain_scenario(args, parser, argv, plant)
        _check_sigma(sc)
        if args.spawn and args.viewer is not None:  # before the session builds its tables (about a second)
            raise UsageError(f"{PROG} streams to one viewer: give --spawn or --viewer, not both")
        try:
            session = session_for(plant, sc, args.duration, estimate_sigma=True)
        except SettingError as exc:
            raise UsageError(f"{option_of(exc.field)}: {exc}") from None
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        sock = udp_socket("--listen", host, port, listen=True)
        with sock:
            bound = sock.getsockname()[1]
            where = f"{host}:{bound}"
            # started before the rig is told where to send (its samples queue meanwhile)
            stream, streaming = _stream(args, plant, sc, session, args.recording_id or f"udp-{bound}", where)
            if not loopback(host):
                print(
                    f"{PROG}: warning: listening on {where}: reachable from other machines, and the protocol has "
                    "no authentication",
                    file=sys.stderr,
                )
            print(
                f"{PROG}: listening on {where} for samples of {session.gate.size} bytes "
                f"({session.p} accelerometer{'s' if session.p > 1 else ''}, every {session.period:g} s)",
                file=sys.stderr,
                flush=True,
            )
            if streaming:
                print(streaming, file=sys.stderr, flush=True)
            views = None
            if stream is not None:
                views = ControllerViews(stream.put, live_series_of(plant, sc), live_every(session.period))
            try:
                serve(sock, session, args.timeout, observe=views)
            except (signals.Interrupted, KeyboardInterrupt) as exc:
                stopped.append(exc.name if isinstance(exc, signals.Interrupted) else "SIGINT")
            if views is not None:
                views.flush(session)
        return _write(args, plant, sc, session, out, where, bound, stopped, stream)

    return run_command(PROG, body)


def live_series_of(plant, sc):
    """A record -> the controller's series (those its recording holds)."""
    joints, sensors = plant.params.joint_names, plant.params.sensor_names

    def series_of(record) -> dict:
        reference = reference_at(plant, sc, record["t"])
        return udp_recording.controller_series(record, reference, plant.scalar, joints, sensors, _controlled(plant))

    return series_of


def _stream(args, plant, sc, session, recording_id: str, where: str):
    """The live stream of the controller's recording (its layout: the file's, the reference for its ranges)."""
    if not (args.spawn or args.viewer is not None):
        return None, ""
    t = np.arange(round(sc.duration / session.period) + 1) * session.period
    reference = reference_at(plant, sc, t)
    if plant.scalar:
        ref = {
            "panels/01_position_integral/reference": (t, reference["x_int"]),
            "panels/04_position/reference": (t, reference["x"]),
            "panels/07_velocity/reference": (t, reference["xdot"]),
        }
        if session.error_bars:  # the panels and titles of the ±2σ lines it streams
            ref |= udp_recording.band_marks()
        if session.noise is not None:  # and the view of the sigma the samples give
            ref[udp_recording.NOISE_STD] = (np.empty(0), np.empty(0))
        layout = functools.partial(udp_recording.slider_blueprint, ref)
    else:
        ci = _controlled(plant)
        joints = plant.params.joint_names
        ref = {f"reference/{joints[ci]}/position": (t, reference["x"][:, ci])}
        chain = dict(joints=joints, sensors=plant.params.sensor_names, controlled=ci, geometry=plant.layout)
        if session.error_bars:
            ref |= udp_recording.band_marks(chain)
        if session.noise is not None:  # and the view of the sigma the samples give
            ref[udp_recording.NOISE_STD] = (np.empty(0), np.empty(0))
        layout = functools.partial(udp_recording.chain_layout, ref, chain)
    config = {"command": PROG, "listen": where, "scenario": sc.as_dict(), "sensors": list(plant.params.sensor_names)}
    return open_stream(PROG, args, session.period, config, recording_id, layout)


def _write(args, plant, sc, session, out: Path, where: str, port: int, stopped: list[str], stream=None) -> str:
    record = session.record
    t = record["t"]
    lines = traffic_lines(session.counts, session.gate.accepted, record) + [
        _error_bars(sc, session, plant.params.sensor_names)
    ]
    if stopped:
        lines.insert(0, f"stopped by {stopped[0]} at t = {t[-1] if t.size else 0:g} s of the rig's time")
    summary = "\n".join(f"- {line}" for line in lines)
    config = {
        "command": PROG,
        "listen": where,
        "model": plant.path,
        "scenario": sc.as_dict(),
        "control_period_s": session.period,
        "traffic": dict(session.counts),
        "samples_taken": session.gate.accepted,
        "diverged": bool(session.core.diverged),
        "error_bars": lines[-1],
    }
    series = udp_recording.controller_series(
        record,
        reference_at(plant, sc, t),
        plant.scalar,
        plant.params.joint_names,
        plant.params.sensor_names,
        _controlled(plant),
    )
    chain = None
    if not plant.scalar:
        chain = {
            "joints": plant.params.joint_names,
            "sensors": plant.params.sensor_names,
            "controlled": _controlled(plant),
            "geometry": plant.layout,
        }
    recording_id = args.recording_id or f"udp-{port}"
    udp_recording.write(out, series, config, recording_id, summary, chain)
    streamed = close_stream(PROG, stream, summary)
    return "\n".join([f"wrote {out} (recording id {recording_id})", *lines, *streamed])


def _error_bars(sc, session, sensors=()) -> str:
    """Which sigma the recorded standard deviations (the ±2σ lines) are for, in one line (``sensors``:
    the accelerometers' names, for a chain's several)."""
    if session.noise is not None:
        sigma = np.atleast_1d(session.sigma)
        if not np.isfinite(sigma).all():
            return "standard deviations: none (too few samples to estimate the noise sigma; give --noise-std)"
        if not sigma.any():
            return "standard deviations: 0 (the samples are noise-free, as the noise sigma estimated from them says)"
        if sigma.size == 1:
            at_end = f"{sigma[0]:.4g} m/s^2"
        else:
            names = sensors if len(sensors) == sigma.size else [f"accelerometer {r + 1}" for r in range(sigma.size)]
            at_end = ", ".join(f"{v:.4g} ({name})" for v, name in zip(sigma, names, strict=True)) + " m/s^2"
        which = "accelerometer noise sigma" if sigma.size == 1 else "accelerometers' noise sigma, each from its own,"
        return (
            f"standard deviations for the {which} estimated from the samples as they came "
            f"(the identifier's estimator, the model known; {at_end} at the end; --noise-std states it)"
        )
    if session.error_bars and sc.noise_std is not None:
        return f"standard deviations for the stated accelerometer noise sigma = {sc.noise_std:g} m/s^2"
    if session.error_bars:
        return "standard deviations for the accelerometer noise sigma the identifier estimates from the samples"
    if not sc.error_bars:
        return "standard deviations: none (--no-error-bars)"
    if sc.noise_std is None:
        return "standard deviations: none (the accelerometer noise sigma not stated: give --noise-std)"
    return "standard deviations: none (noise sigma 0 stated: the estimates are exact)"


def _controlled(plant) -> int:
    return plant.n_carts - 1  # the flat-output tracking's controlled cart: the last


if __name__ == "__main__":
    sys.exit(main())
