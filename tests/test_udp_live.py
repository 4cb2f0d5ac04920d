"""A rig's two sides streamed live: the views carry every n-th instant of each side's recording, and
accfb-control and accfb-rig stream to one running viewer (a headless Rerun gRPC server on loopback)
while their files stay complete."""

from __future__ import annotations

import re
import socket
import subprocess
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
import rerun_cli
from commands import ENV, call, entry, entry_main
from test_udp import over_loopback, start_controller

from accfb_mujoco import recording
from accfb_mujoco.cli.control import live_series_of
from accfb_mujoco.recording import udp as udp_recording
from accfb_mujoco.recording.live import LiveSender, free_port
from accfb_mujoco.simulation.plant import load_plant
from accfb_mujoco.simulation.scenario import Scenario
from accfb_mujoco.simulation.udp_live import ControllerViews, RigViews, kept

EVERY = 17  # 1 kHz: about 60 instants per second of the run
# accfb-control refuses a viewer option only after making its session: without --duration and with error
# bars that first steps a throwaway core over 20 s (WARM_UP_S, 0.7 s of CPU); the refusals read no std
NO_WARM_UP = ["--no-error-bars"]


def test_the_kept_instants_are_every_nth_of_the_run_whatever_the_blocks():
    assert kept(0, 40, 17).tolist() == [0, 17, 34]
    assert np.concatenate([kept(a, b, 17) for a, b in ((0, 5), (5, 18), (18, 35), (35, 40))]).tolist() == [0, 17, 34]
    assert kept(18, 34, 17).size == 0


def _through_a_sender(views: list[dict], path: Path, recording_id: str, texts=None) -> recording.Recording:
    rec = rr.RecordingStream(udp_recording.APPLICATION_ID, recording_id=recording_id)
    sink = rec.binary_stream()
    options = {} if texts is None else {"texts": texts}
    sender = LiveSender(rec, {"command": "test"}, "live stream: test", layout=False, **options)
    for v in views:
        sender.send(v)
    sender.close("done")
    path.write_bytes(sink.read(flush=False) or b"")
    return recording.load(path, recording_id=recording_id)


@pytest.mark.parametrize("sigma", [None, 0.1], ids=["noise-free", "noisy"])
def test_the_live_views_of_both_sides_are_their_recordings_at_every_nth_instant(tmp_path, sigma):
    # noisy (the rig's sensor, its sigma stated to the controller): the ±2σ lines are streamed too
    sc = Scenario(duration=1.0, noise_std=sigma, seed=7)
    sent_control, sent_rig = [], []
    controller = ControllerViews(sent_control.append, live_series_of(load_plant(), sc), EVERY)
    rig = RigViews(sent_rig.append, udp_recording.rig_series, EVERY)
    noise = {} if sigma is None else {"noise_std": sigma, "seed": 7}
    session, run = over_loopback(None, sc, observe_controller=controller, observe=rig, **noise)
    controller.flush(session)
    assert len(sent_control) >= 1000 // (EVERY * 4) and len(sent_rig) >= 1000 // (EVERY * 4)
    c = _through_a_sender(sent_control, tmp_path / "control_live.rrd", "live-test")
    r = _through_a_sender(
        sent_rig, tmp_path / "rig_live.rrd", "live-test", (udp_recording.RIG_CONFIG, udp_recording.RIG_SUMMARY)
    )
    rec, at = session.record, np.arange(0, 1001, EVERY)
    # the files' series (what accfb-control and accfb-rig write), at the kept instants
    plant = load_plant()
    whole = live_series_of(plant, sc)(rec)
    assert ("panels/05_position_estimation_error/plus_2sigma" in whole) == (sigma is not None)
    for path, (t, values) in whole.items():
        keep = np.isin(t, rec["t"][at])
        got_t, got = c.series[path]
        # times go through Rerun's durations in ns: equal to the nanosecond; the values bit for bit
        assert np.allclose(got_t, t[keep], rtol=0, atol=1e-9) and np.array_equal(got, values[keep]), path
    assert np.array_equal(c.series["panels/04_position/estimate"][1], rec["est_x"][at][np.isfinite(rec["est_x"][at])])
    assert c.series["udp/timing/arrival_interval_s"][1].size == at.size - 1  # each from the row before, not 17 rows
    t, x = r.series["panels/04_position/true"]
    assert np.allclose(t, run.t[at], rtol=0, atol=1e-9) and np.array_equal(x, run.q[at, 0])
    assert (r.series["panels/11_initial_position_estimate/true"][1] == run.q[0, 0]).all()  # not each view's first
    assert "live stream: test" in c.summary


def test_the_controller_and_the_rig_stream_to_one_running_viewer_and_write_whole_files(tmp_path):
    """--viewer on both sides, to a headless Rerun gRPC server on loopback (started here), in lock-step."""
    port = free_port()
    # the binary itself, not rerun_cli's Python wrapper: killing the wrapper would leave the server running
    binary = Path(rerun_cli.__file__).parent / "rerun"
    server = subprocess.Popen([str(binary), "--serve-grpc", "--bind", "127.0.0.1", "--port", str(port)], env=ENV)
    control, rig = tmp_path / "control.rrd", tmp_path / "rig.rrd"
    viewer = f"127.0.0.1:{port}"
    try:
        proc, udp_port = start_controller("--duration", "1", "--viewer", viewer, "--out", str(control))
        try:
            line = proc.stderr.readline()  # once listening: where it streams
            assert f"streaming live to the Rerun viewer at {viewer}" in line, line
            done = subprocess.run(
                [*entry("accfb-rig"), "--connect", f"127.0.0.1:{udp_port}", "--lockstep", "--duration", "1"]
                + ["--viewer", viewer, "--out", str(rig)],
                env=ENV,
                capture_output=True,
                text=True,
                timeout=300,
            )
            stdout, stderr = proc.communicate(timeout=300)
        finally:
            proc.kill()
    finally:
        server.kill()
        server.wait()
    assert proc.returncode == 0 and done.returncode == 0, (stderr, done.stderr)
    for text in (stdout, done.stdout):
        sent = int(re.search(r"live stream: (\d+) views sent", text).group(1))
        assert sent >= 1000 // (EVERY * 4) and "warning" not in text, text
    assert "every 17th instant, 58.8 per second of the run" in done.stderr
    c, r = (recording.load(path, recording_id=f"udp-{udp_port}") for path in (control, rig))
    assert c.series["control/u"][0].size == 1001 and r.series["panels/04_position/true"][0].size == 1001


@pytest.mark.parametrize(
    ("command", "argv", "message"),
    [
        ("accfb-control", ["--listen", "0", "--spawn", "--connect", "127.0.0.1:9876", *NO_WARM_UP], "not both"),
        ("accfb-control", ["--listen", "0", "--viewer", "nowhere", *NO_WARM_UP], "HOST:PORT"),
        ("accfb-rig", ["--connect", "127.0.0.1:5005", "--viewer", "nowhere"], "HOST:PORT"),
    ],
)
def test_a_bad_viewer_option_is_refused_in_one_line(command, argv, message, capsys, tmp_path):
    code, _, err = call(entry_main(command), [*argv, "--out", str(tmp_path / "x.rrd")], capsys)
    assert code == 2 and len(err) == 1 and message in err[0], err


@pytest.mark.parametrize("command", ["accfb-control", "accfb-rig"])
def test_a_viewer_address_where_nothing_listens_is_refused_in_one_line(command, capsys, tmp_path):
    """--viewer at a port nothing listens on: one line naming it and exit 2 (it used to wait 120 s for
    the stream's close, then warn)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))  # reserved, not listening: a connection is refused
        port = s.getsockname()[1]
        where = ["--listen", "0", *NO_WARM_UP] if command == "accfb-control" else ["--connect", "127.0.0.1:5005"]
        argv = [*where, "--viewer", f"127.0.0.1:{port}", "--out", str(tmp_path / "x.rrd")]
        code, _, err = call(entry_main(command), argv, capsys)
    assert code == 2 and len(err) == 1 and f"--viewer: no Rerun viewer listens at 127.0.0.1:{port}" in err[0], err
    assert not (tmp_path / "x.rrd").exists()


@pytest.mark.parametrize("command", ["accfb-control", "accfb-rig"])
def test_spawn_without_a_display_says_so(command, monkeypatch, capsys, tmp_path):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    where = ["--listen", "0", *NO_WARM_UP] if command == "accfb-control" else ["--connect", "127.0.0.1:5005"]
    code, _, err = call(entry_main(command), [*where, "--spawn", "--out", str(tmp_path / "x.rrd")], capsys)
    assert code == 2 and len(err) == 1 and "display" in err[0], err
