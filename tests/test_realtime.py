"""Real-time runs: the timing statistics (an injected clock), the paced loop == the offline loop, the stop,
the live views and their stream, and ``accfb-sim --realtime`` (Ctrl-C by a real signal to a subprocess)."""

import os
import re
import signal
import socket
import subprocess
import threading
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
import rerun_cli
from commands import ENV, call, entry

from accfb_mujoco import recording
from accfb_mujoco.cli import sim as cli
from accfb_mujoco.numerics.timing import LoopTiming
from accfb_mujoco.recording.live import LiveSender, free_port, grpc_url
from accfb_mujoco.simulation import loop, realtime
from accfb_mujoco.simulation.plant import load_plant
from accfb_mujoco.simulation.scenario import Scenario

FIELDS = ("x", "xdot", "y_meas", "u", "est_x", "est_xdot", "est_x_int", "est_bias", "dropped")


class Clock:
    """An injected clock: each reading costs ``work`` s, and a sleep advances it exactly."""

    def __init__(self, work: float, on_sleep=None) -> None:
        self.now, self.work, self.on_sleep = 100.0, work, on_sleep

    def clock(self) -> float:
        self.now += self.work
        return self.now

    def sleep(self, s: float) -> None:
        assert s > 0
        self.now += s
        if self.on_sleep is not None:
            self.on_sleep()


def test_the_timing_statistics_of_hand_made_times():
    T = 1e-3
    timing = LoopTiming(T, 10.0)
    woke = [10.0, 10.0012, 10.0020, 10.0035, 10.0040]  # instant 3 woke late
    lat = [0.0002, 0.0004, 0.0003, 0.0013, 0.0001]  # done - scheduled: instant 3 missed its deadline
    for k, (w, d) in enumerate(zip(woke, lat, strict=True)):
        timing.woke(k, w)
        timing.done(k, 10.0 + k * T + d)
    s = timing.summary()
    assert s.instants == 5 and s.misses == 1 and s.miss_rate == 0.2
    assert s.achieved_period == pytest.approx(0.001) and s.max_period == pytest.approx(0.0015)
    assert s.latency_max == pytest.approx(0.0013) and s.latency_p50 == pytest.approx(0.0003)
    assert s.latency_p99 == pytest.approx(np.percentile(lat, 99))
    np.testing.assert_allclose(timing.latencies, lat, atol=1e-12)
    with pytest.raises(ValueError, match="out of order"):
        timing.done(7, 11.0)
    assert any("1 of 5" in line for line in s.lines())


def paced_run(path: str, sc: Scenario, work: float, **kwargs):
    clock = Clock(work)
    return realtime.run_realtime(load_plant(path), sc, clock=clock.clock, sleep=clock.sleep, **kwargs)


@pytest.mark.parametrize(
    ("path", "sc"),
    [  # FIELDS hold no standard deviation: the noisy runs without error bars (their covariance)
        ("models/slider.xml", Scenario(noise_snr_db=25.0, drop_rate=0.02, seed=3, error_bars=False)),
        ("models/slider.xml", Scenario(identify=True, duration=2.0, probe_rms=0.05)),
        ("models/chain2.xml", Scenario.for_chain(duration=3.0, noise_snr_db=30.0, accel_bias=0.1, error_bars=False)),
    ],
    ids=["slider-noise-drops", "slider-identify", "chain2-noise-bias"],
)
def test_a_paced_run_is_the_offline_run_bit_for_bit(path, sc):
    views = []
    run = paced_run(path, sc, 1e-4, send=views.append)
    tr = loop.simulate_trace(load_plant(path), sc)
    for name in FIELDS:
        assert np.array_equal(getattr(run.trace, name), getattr(tr, name), equal_nan=True), name
    # the injected clock: two readings of 0.1 ms per instant, so every step is done 0.2 ms after it is due
    assert run.timing.instants == tr.t.size and run.timing.misses == 0
    assert run.timing.latency_max == pytest.approx(2e-4) and run.timing.achieved_period == pytest.approx(1e-3, rel=1e-3)
    assert run.stopped_at_s is None and run.trace.config["realtime"]["misses"] == 0
    # the live views: every 17th instant (about 60 per second), 4 at a time, their values the run's
    every = realtime.live_every(1e-3)
    t = np.concatenate([v.t for v in views])
    assert every == 17 and np.array_equal(t, tr.t[::every][: t.size]) and t.size >= tr.t.size // every - 4
    assert np.array_equal(np.concatenate([v.u[0] for v in views]), tr.u[0, ::every][: t.size])


def test_a_slow_step_misses_its_deadline():
    # one reading of the clock per instant (it is always late: no sleep), 1.2 ms of work each
    run = paced_run("models/slider.xml", Scenario(duration=0.5), 1.2e-3)
    assert run.timing.misses == run.timing.instants == 501
    assert run.timing.achieved_period == pytest.approx(1.2e-3) and run.timing.latency_max == pytest.approx(0.1012)


def test_a_stop_cuts_the_recording_after_its_instant_and_ends_the_views():
    plant = load_plant()
    sc = Scenario(duration=2.0, noise_snr_db=25.0, seed=2)
    pacers, views = [], []

    def maybe_stop():
        if pacers[0].k == 700:
            pacers[0].stop()  # as the Ctrl-C handler does, during instant 700

    clock = Clock(1e-5, maybe_stop)
    run = realtime.run_realtime(
        plant, sc, clock=clock.clock, sleep=clock.sleep, send=views.append, on_start=pacers.append
    )
    tr = loop.simulate_trace(plant, sc)
    assert run.trace.t.size == 701 and run.stopped_at_s == tr.t[700]
    for name in FIELDS:
        assert np.array_equal(getattr(run.trace, name), getattr(tr, name)[:, :701], equal_nan=True), name
    assert run.timing.instants == 701 and run.trace.runs[0]["dropped_samples"] == 0
    assert max(v.t[-1] for v in views) <= tr.t[700]


def streamed(views, config, title: str, closing: str, folder, layout_trace=None):
    """The views sent through a LiveSender into an in-memory stream, closed with ``closing``, read back."""
    rec = rr.RecordingStream("accfb_mujoco test live")
    sink = rec.binary_stream()
    sender = LiveSender(rec, config, title, layout_trace=layout_trace)
    for v in views:
        sender.send(v)
    sender.close(closing)
    path = folder / "live.rrd"
    path.write_bytes(sink.read(flush=False) or b"")
    return recording.load(path)


def test_the_live_stream_sends_the_figures_entities_of_every_view(tmp_path):
    sc = Scenario(duration=1.0)
    views = []
    run = paced_run("models/slider.xml", sc, 1e-5, send=views.append)
    got = streamed(views, realtime.view_config(load_plant(), sc), "live stream: test", "closing text", tmp_path)
    t, x = got["panels/04_position/true"]
    sent = np.concatenate([v.t for v in views])
    # times go through Rerun's durations in ns: equal to the nanosecond; the values bit for bit
    assert np.allclose(t, sent, rtol=0, atol=1e-9) and np.array_equal(x, run.trace.x[0, ::17, 0][: sent.size])
    assert "closing text" in got.summary and "live stream: test" in got.summary


def test_grpc_addresses():
    assert grpc_url("127.0.0.1:9876") == "rerun+http://127.0.0.1:9876/proxy"
    assert grpc_url("rerun+http://127.0.0.1:9/proxy") == "rerun+http://127.0.0.1:9/proxy"
    for bad in ("9876", "localhost:", "host:99999"):
        with pytest.raises(ValueError, match="HOST:PORT"):
            grpc_url(bad)


def test_sim_realtime_writes_the_whole_run_with_its_timing(tmp_path, capsys):
    out = tmp_path / "rt.rrd"
    code, text, err = call(cli.main, ["--realtime", "--duration", "0.3", "--out", str(out)], capsys)
    assert code == 0, err
    assert f"wrote {out}" in text and "deadline misses" in text and "step latency" in text
    got = recording.load(out)
    offline = loop.simulate_trace(load_plant(), Scenario(duration=0.3))
    t, u = got["control/u"]
    assert np.allclose(t, offline.t, rtol=0, atol=1e-9) and np.array_equal(u, offline.u[0])
    timing = got.config["realtime"]
    assert timing["instants"] == 301 and timing["live_stream_every"] == 17 and "Loop timing" in got.summary


def test_sim_realtime_on_a_chain(tmp_path, capsys):
    out = tmp_path / "chain.rrd"
    # paced to the wall clock: 1.2 s, past chain2's eps of 1.05 s (its shortest run), not 2 s
    code, text, err = call(
        cli.main, ["--model", "chain2", "--realtime", "--duration", "1.2", "--out", str(out)], capsys
    )
    assert code == 0, err
    assert "deadline misses" in text and recording.load(out).config["realtime"]["instants"] == 1201


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--connect", "127.0.0.1:9876"], "--connect streams a --realtime run"),
        (["--realtime", "--connect", "nowhere"], "HOST:PORT"),
        (["--realtime", "--spawn", "--connect", "127.0.0.1:9876"], "not both"),
    ],
)
def test_sim_realtime_refuses_in_one_line(argv, message, capsys, tmp_path):
    code, _, err = call(cli.main, [*argv, "--out", str(tmp_path / "x.rrd")], capsys)
    assert code == 2 and len(err) == 1 and message in err[0]


def test_sim_realtime_connect_to_an_address_where_no_viewer_listens_is_refused_before_the_run(capsys, tmp_path):
    """Nothing listens at the port (bound here, never listened on): one line and exit 2, before the run
    starts, no file; it used to run, then wait 120 s for its stream's close and end in a warning."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))  # reserved, not listening: a connection is refused
        port = s.getsockname()[1]
        out = tmp_path / "x.rrd"
        code, text, err = call(cli.main, ["--realtime", "--connect", f"127.0.0.1:{port}", "--out", str(out)], capsys)
    assert code == 2 and len(err) == 1, err
    assert f"--connect: no Rerun viewer listens at 127.0.0.1:{port}" in err[0] and "--spawn" in err[0]
    assert "paced to the wall clock" not in text and not out.exists()


@pytest.mark.parametrize(
    "answer", [b"HTTP/1.1 400 Bad Request\r\n\r\n", b""], ids=["an HTTP/1 server", "closes at once"]
)
def test_sim_realtime_connect_to_a_port_that_is_not_a_viewer_is_refused_before_the_run(answer, capsys, tmp_path):
    """Something listens at the port but does not answer as a gRPC server (HTTP/2) does: one line and exit
    2, before the run, no file; it used to run, then wait 120 s for its stream's close."""
    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]

    def serve():
        conn, _ = server.accept()
        with conn:
            conn.recv(64)
            conn.sendall(answer)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    out = tmp_path / "x.rrd"
    try:
        code, text, err = call(cli.main, ["--realtime", "--connect", f"127.0.0.1:{port}", "--out", str(out)], capsys)
    finally:
        thread.join(timeout=10)
        server.close()
    assert code == 2 and len(err) == 1, err
    assert f"--connect: what listens at 127.0.0.1:{port} is not a Rerun viewer" in err[0] and "--spawn" in err[0]
    assert "paced to the wall clock" not in text and not out.exists()


def test_sim_realtime_spawn_without_a_display_says_so(monkeypatch, capsys, tmp_path):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    code, _, err = call(cli.main, ["--realtime", "--spawn", "--out", str(tmp_path / "x.rrd")], capsys)
    assert code == 2 and len(err) == 1 and "display" in err[0]


def test_ctrl_c_stops_a_realtime_run_with_the_recording_complete_to_that_instant(tmp_path):
    """A real SIGINT to a real run (paced to the wall clock), sent once the run says it started."""
    out = tmp_path / "stopped.rrd"
    process = subprocess.Popen(
        [*entry("accfb-sim"), "--realtime", "--duration", "20", "--out", str(out)],
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        started = process.stderr.readline()  # printed when the first instant is about to run
        assert "Ctrl-C stops it" in started, started
        os.kill(process.pid, signal.SIGINT)
        stdout, stderr = process.communicate(timeout=300)
    finally:
        process.kill()
    assert process.returncode == 0, stderr
    assert "stopped by Ctrl-C: the recording holds 0 to" in stdout and "Traceback" not in stderr
    got = recording.load(out)
    t, u = got["control/u"]
    stopped = got.config["realtime"]["stopped_at_s"]
    assert (
        t[0] == 0.0 and abs(t[-1] - stopped) < 1e-9 and stopped < 20.0 and got.config["realtime"]["instants"] == t.size
    )
    offline = loop.simulate_trace(load_plant(), Scenario(duration=20.0))  # the same run, offline
    assert np.array_equal(u, offline.u[0, : t.size])


def test_sim_realtime_streams_to_a_running_viewer_from_a_process_of_its_own(tmp_path):
    """--connect to a headless Rerun gRPC server on loopback (started here): the views arrive, the file is whole."""
    port = free_port()
    # the binary itself, not rerun_cli's Python wrapper: killing the wrapper would leave the server running
    binary = Path(rerun_cli.__file__).parent / "rerun"
    server = subprocess.Popen([str(binary), "--serve-grpc", "--bind", "127.0.0.1", "--port", str(port)], env=ENV)
    try:
        out = tmp_path / "streamed.rrd"
        done = subprocess.run(
            [*entry("accfb-sim"), "--realtime", "--connect", f"127.0.0.1:{port}", "--duration", "1", "--out", str(out)],
            env=ENV,
            capture_output=True,
            text=True,
            timeout=300,
        )
    finally:
        server.kill()
        server.wait()
    assert done.returncode == 0, done.stderr
    assert "live stream: every 17th instant, 58.8 per second of the run (the file has every instant)" in done.stdout
    sent = int(re.search(r"(\d+) views sent", done.stdout).group(1))
    assert sent >= 1000 // (17 * 4) and "warning" not in done.stdout + done.stderr
    assert recording.load(out).config["realtime"]["instants"] == 1001


def test_a_chains_live_stream_sends_its_entities(tmp_path):
    plant = load_plant("models/chain2.xml")
    sc = Scenario.for_chain(duration=2.0)
    views = []
    run = paced_run("models/chain2.xml", sc, 1e-5, send=views.append)
    got = streamed(views, realtime.view_config(plant, sc), "live stream: chain", "done", tmp_path, run.trace)
    joint = run.trace.config["joints"][1]
    t, x = got[f"state/{joint}/position/true"]
    assert np.array_equal(x, run.trace.x[0, ::17, 1][: t.size]) and t.size >= 2000 // 17 - 4
    _, x0 = got[f"state/{joint}/initial_position/true"]
    assert (x0 == run.trace.x0[1]).all()  # the run's true initial state, not each view's first instant
