"""A rig over UDP: lock-step over loopback reproduces the offline run; bad traffic is counted, never fatal.

The proofs run the controller's socket loop (:func:`accfb_mujoco.simulation.udp_controller.serve`) in a thread and
the rig (:func:`accfb_mujoco.simulation.udp_rig.run_rig`) in the test's, on an ephemeral port of 127.0.0.1, in
lock-step: each side blocks on the other's datagram, so the run is deterministic and needs no sleep.
"""

from __future__ import annotations

import math
import re
import select
import signal
import socket
import subprocess
import threading

import numpy as np
import pytest
from commands import ENV, ROOT, call, entry, entry_main

from accfb_mujoco import recording
from accfb_mujoco.cli.control import loopback
from accfb_mujoco.model_files import model_file
from accfb_mujoco.numerics.udp_protocol import pack_reply, pack_sample, unpack_reply
from accfb_mujoco.recording import udp as udp_recording
from accfb_mujoco.simulation.chain_loop import run_chain
from accfb_mujoco.simulation.loop import simulate_trace
from accfb_mujoco.simulation.plant import load_plant
from accfb_mujoco.simulation.scenario import Scenario, control_steps
from accfb_mujoco.simulation.udp_controller import (
    BLOCK_ROWS,
    COUNTS,
    Record,
    Session,
    _next_sample_waits,
    reference_at,
    serve,
    session_for,
)
from accfb_mujoco.simulation.udp_rig import run_rig

EXACT = 1e-12  # m: the bound, noise-free


def over_loopback(model, sc: Scenario, duration: float | None = None, meddle=None, observe_controller=None, **rig):
    """(session, rig run) of one lock-step run over 127.0.0.1 (the controller's loop in a thread).

    ``meddle(client, address)``, if given, runs at each of the rig's progress calls before its end
    (about every 1 % of the run), between a reply and the next sample. ``observe_controller``: the controller
    loop's (:func:`serve`'s)."""
    controller_plant, rig_plant = load_plant(model), load_plant(model)
    session = session_for(controller_plant, sc, sc.duration if duration is None else duration)
    failed: list[BaseException] = []
    with (
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as server,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as client,
    ):
        server.bind(("127.0.0.1", 0))

        def answer() -> None:
            try:
                serve(server, session, timeout=5.0, observe=observe_controller)
            except BaseException as exc:  # the rig stops at its next progress call
                failed.append(exc)

        thread = threading.Thread(target=answer, daemon=True)
        thread.start()
        client.connect(server.getsockname())

        def progress(fraction: float) -> None:
            if failed:
                raise failed[0]
            if meddle is not None and fraction < 1:
                meddle(client, server.getsockname())

        nstep, _, _ = control_steps(sc, rig_plant.params.timestep)
        run = run_rig(rig_plant, sc.duration, nstep, client, lockstep=True, timeout=5.0, progress=progress, **rig)
        thread.join(timeout=60)
    assert not failed and not thread.is_alive()
    return session, run


SLIDER_RUNS = {
    "defaults": Scenario(),  # accfb-sim's: 2 s at 1 kHz, the recommended estimator
    "paper": Scenario(equations="paper", windows=1, law="paper", duration=1.0),
    "general": Scenario(equations="general", duration=1.0),
    "identify": Scenario(identify=True, probe_rms=0.05, prior_mass=1.3, duration=1.0),
    "periodic-2ms": Scenario(reference="periodic", control_period=0.002, duration=1.0),
}


@pytest.mark.parametrize("name", SLIDER_RUNS)
def test_lockstep_over_loopback_reproduces_the_offline_slider_run(name):
    # the issue asks for 1e-12 m; the doubles cross the socket as their 8 bytes and the live core
    # makes the offline loop's calls in its order, so the run is the offline one bit for bit
    sc = SLIDER_RUNS[name]
    session, run = over_loopback(None, sc)
    offline = simulate_trace(load_plant(), sc, [sc.seed])
    rec = session.record
    assert rec.rows == offline.t.size == run.t.size
    assert np.array_equal(rec["t"], offline.t) and np.array_equal(run.t, offline.t)
    valid = np.isfinite(rec["est_window_start"])
    assert np.array_equal(valid, offline.est_valid)
    for name in ("est_x", "est_xdot", "est_x_int", "est_x0", "est_xdot0", "est_window_x0", "est_window_xdot0"):
        assert np.array_equal(rec[name][valid], getattr(offline, name)[0, valid, 0]), name
    assert np.array_equal(rec["u"], offline.u[0])  # N: the forces sent are the offline loop's
    assert np.array_equal(run.q[:, 0], offline.x[0, :, 0])  # and so the rig's truth is the offline truth
    if not sc.identify:  # (the identified model is not the plant's until it is trusted)
        assert np.max(np.abs(rec["est_x"][valid] - run.q[valid, 0])) <= EXACT  # exact, noise-free
    else:  # the identification is recorded, the offline run's too
        for name in ("id_mass", "id_damping", "id_stiffness"):
            ours, offline_id = rec[name], getattr(offline, name)[0]
            assert np.array_equal(ours, offline_id, equal_nan=True), name
        identified = np.isfinite(rec["id_excited"])
        assert identified.any() and np.array_equal(
            rec["id_excited"][identified] == 1, offline.id_excited[0][identified]
        )
    assert run.answered[:-1].all() and run.counts == {
        "late": 0,
        "unanswered": 0,
        "foreign": 0,
        "refused": 0,
        "overruns": 0,
    }
    assert {k: v for k, v in session.counts.items() if v} == {}


# chain2's eps and t_max by conditioning are 1.05 s and 4.2 s: 2 s hold nearly 1 s of the first window's
# estimates; its second window starts at 2.1 s and estimates from 3.15 s, so a run of 3 s showed no more
CHAIN2_RUN = Scenario(equations="general", eps=None, t_max=None, duration=2.0)


def test_lockstep_over_loopback_reproduces_the_offline_chain2_run():
    plant = load_plant(model_file("chain2"))
    sc = CHAIN2_RUN
    session, run = over_loopback(model_file("chain2"), sc)
    offline = run_chain(plant, sc)
    rec = session.record
    c = plant.n_carts
    assert rec.rows == offline.t.size and np.array_equal(rec["t"], offline.t)
    valid = np.isfinite(rec["est_window_start"])
    assert np.array_equal(valid, offline.est_valid)
    x = rec["est_x"]
    assert np.array_equal(x[valid, :c], offline.est_x[0, valid])
    assert np.array_equal(x[valid, c:], offline.est_xdot[0, valid])
    assert np.array_equal(rec["est_q_int"][valid], offline.est_x_int[0, valid])
    assert np.array_equal(rec["u"], offline.u[0]) and np.array_equal(run.q, offline.x[0])
    assert np.max(np.abs(x[valid, :c] - run.q[valid])) <= 1e-11  # m: chain2's estimates noise-free (1.9e-12)


def test_a_flood_between_the_samples_is_counted_and_changes_nothing():
    sc = Scenario(duration=0.5)
    calls = []
    rng = np.random.default_rng(5)
    junk = [rng.bytes(int(n)) for n in rng.integers(0, 200, size=40)]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger:

        def meddle(client, address) -> None:
            calls.append(1)
            for data in junk:
                client.send(data)  # the rig's own address: every kind the gate knows
            client.send(pack_sample(0, 0.0, [0.0]))  # an old sample again
            stranger.sendto(pack_sample(10**6, 1e3, [0.0]), address)  # another sender

        session, run = over_loopback(None, sc, meddle=meddle)
    offline = simulate_trace(load_plant(), sc, [sc.seed])
    rec = session.record
    assert rec.rows == offline.t.size and np.array_equal(rec["u"], offline.u[0])
    valid = offline.est_valid
    assert np.array_equal(rec["est_x"][valid], offline.est_x[0, valid, 0])
    n = len(calls)
    assert n >= 50
    wrong = sum(len(d) != 20 for d in junk) * n
    assert session.counts["wrong_size"] >= wrong - n  # (a random 20-byte datagram may be a sample's size)
    assert session.counts["other_sender"] == n
    refused = sum(
        session.counts[k]
        for k in (
            "wrong_size",
            "non_finite_t",
            "repeated_sequence",
            "out_of_order",
            "decreasing_t",
            "flood",
            "time_jump",
        )
    )
    assert refused == (len(junk) + 1) * n  # every datagram of the rig's address counted once, none taken
    assert run.counts["foreign"] == 0 and run.answered[:-1].all()


@pytest.mark.parametrize(
    "model, sc, bound",
    [
        (None, Scenario(duration=1.0), EXACT),  # measured 1.5e-13 m
        ("chain2", CHAIN2_RUN, 1e-11),  # 1.9e-12 m (85 samples lost, 42 of them after eps)
    ],
    ids=["slider", "chain2"],
)
def test_samples_the_rig_never_sends_are_dropped_samples_and_the_estimate_stays_exact(model, sc, bound):
    session, run = over_loopback(model and model_file(model), sc, drop_rate=0.05, seed=3)
    lost = int((~run.sent).sum())
    assert lost > 10
    rec = session.record
    assert rec.rows == run.t.size  # every instant: taken, or filled as a dropped sample
    assert int(rec["filled"].sum()) == lost == session.counts["missing"]
    assert np.array_equal(rec["filled"] == 1, ~run.sent)
    # the rig held the last force sent over a lost sample's interval, and the estimator was told so
    assert np.array_equal(run.u[:-1][~run.sent[:-1]], run.u[np.flatnonzero(~run.sent[:-1]) - 1])
    valid = np.isfinite(rec["est_window_start"])
    c = run.q.shape[1]
    gap = np.max(np.abs(rec["est_x"].reshape(rec.rows, -1)[valid, :c] - run.q[valid]))
    assert gap <= bound, gap  # noise-free: the dropped samples predicted through the model
    assert session.counts["refused_by_estimator"] == 0  # the fills lie on the general estimator's grid


# --- bad traffic, through the session itself (no socket: every datagram chosen, in order) ---


def slider_session(duration=None) -> Session:
    return session_for(load_plant(), Scenario(), duration)


def feed(session: Session, k: int, t: float, y: float = 0.0, sender="rig"):
    return session.handle(pack_sample(k, t, [y]), sender)


@pytest.mark.parametrize(
    "bad, kind",
    [
        (b"\0" * 19, "wrong_size"),
        (b"\0" * 2000, "wrong_size"),
        (pack_sample(5, math.nan, [0.0]), "non_finite_t"),
        (pack_sample(4, 0.0045, [0.0]), "repeated_sequence"),
        (pack_sample(3, 0.0045, [0.0]), "out_of_order"),
        (pack_sample(5, 0.003, [0.0]), "decreasing_t"),
        (pack_sample(5, 0.0042, [0.0]), "flood"),
        (pack_sample(5, 9.0, [0.0]), "time_jump"),
    ],
)
def test_bad_traffic_is_counted_and_the_controller_keeps_answering(bad, kind):
    s = slider_session()
    for k in range(5):
        assert unpack_reply(feed(s, k, k * 1e-3))[0] == k
    rows = s.record.rows
    for _ in range(100):  # a flood of the same bad datagram
        assert s.handle(bad, "rig") is None
    assert s.counts[kind] == 100 and sum(s.counts.values()) == 100
    assert s.record.rows == rows  # refused traffic adds no row
    assert unpack_reply(feed(s, 5, 5e-3))[0] == 5  # the next good sample is answered
    assert s.record.rows == rows + 1


def test_a_second_sender_is_counted_and_ignored():
    s = slider_session()
    feed(s, 0, 0.0, sender=("127.0.0.1", 1))
    assert feed(s, 1, 1e-3, sender=("127.0.0.1", 2)) is None
    assert s.counts["other_sender"] == 1 and s.record.rows == 1


def test_a_nan_reading_is_a_dropped_read_and_is_answered():
    s = slider_session()
    feed(s, 0, 0.0)
    assert feed(s, 1, 1e-3, math.nan) is not None
    assert s.counts["non_finite_acceleration"] == 1 and s.record["dropped"][1] == 1


def test_the_session_ends_with_the_sample_at_its_duration():
    s = slider_session(duration=0.01)
    for k in range(10):
        feed(s, k, k * 1e-3)
        assert not s.done
    feed(s, 10, 0.01)
    assert s.done


class Silence:
    """A socket that times out ``silences`` times between datagrams, then stops the loop (no clock)."""

    def __init__(self, datagrams, silences: int) -> None:
        self.quiet = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # select() finds nothing queued on it
        self.script = []
        for d in datagrams:
            self.script.append(d)
            self.script.extend([None] * silences)
        self.sent = []

    def settimeout(self, _):
        pass

    def fileno(self):
        return self.quiet.fileno()

    def recvfrom_into(self, buffer):
        if not self.script:
            raise KeyboardInterrupt  # the end of the script: as Ctrl-C ends the command's loop
        d = self.script.pop(0)
        if d is None:
            raise TimeoutError
        buffer[: len(d)] = d
        return len(d), "rig"

    def sendto(self, data, to):
        self.sent.append(data)


def test_a_rig_that_disappears_counts_one_timeout_per_silence_and_the_controller_keeps_listening():
    s = slider_session()
    sock = Silence([pack_sample(k, k * 1e-3, [0.0]) for k in range(4)], silences=3)
    with pytest.raises(KeyboardInterrupt):
        serve(sock, s, timeout=0.5)
    sock.quiet.close()
    assert s.counts["timeouts"] == 4  # one per silence, however long
    assert [unpack_reply(d)[0] for d in sock.sent] == [0, 1, 2, 3]


def test_silence_before_the_first_sample_is_not_a_timeout():
    s = slider_session()
    sock = Silence([], silences=0)
    sock.script = [None, None, pack_sample(0, 0.0, [0.0])]
    with pytest.raises(KeyboardInterrupt):
        serve(sock, s, timeout=0.5)
    sock.quiet.close()
    assert s.counts["timeouts"] == 0 and len(sock.sent) == 1


def test_a_reply_marked_late_leaves_the_estimator_told_the_force_the_rig_held():
    sc = Scenario(duration=0.1)
    y = simulate_trace(load_plant(), sc, [sc.seed]).y_meas[0, :, 0].tolist()
    late = 30  # the reply to sample 30 left after sample 31: the rig held reply 29's force over (t_30, t_31]
    marked, unmarked = slider_session(), slider_session()
    for k, y_k in enumerate(y):
        for s in (marked, unmarked):
            feed(s, k, k * 1e-3, y_k)
        if k == late:
            marked.reply_late()
    assert marked.counts["late_replies"] == 1
    by_hand = session_for(load_plant(), Scenario()).core
    forces = []
    for k, y_k in enumerate(y):
        if k == late + 1:
            by_hand.force = forces[late - 1]
        forces.append(by_hand.step(k * 1e-3, y_k))
    assert np.array_equal(marked.record["u"], forces)
    assert not np.array_equal(unmarked.record["u"], forces)  # the mark matters


def test_a_later_sample_already_queued_marks_the_reply_late():
    s = slider_session()
    buffer = bytearray(s.gate.size + 1)
    with (
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as server,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rig,
    ):
        server.bind(("127.0.0.1", 0))
        rig.connect(server.getsockname())
        assert not _next_sample_waits(server, buffer, s, pack_reply(4, 1.0))  # nothing queued
        rig.send(b"junk")
        assert select.select([server], [], [], 5.0)[0]  # delivered (loopback: at once)
        assert not _next_sample_waits(server, buffer, s, pack_reply(4, 1.0))  # tells nothing
        server.recv(64)
        rig.send(pack_sample(5, 5e-3, [0.0]))
        assert select.select([server], [], [], 5.0)[0]
        assert _next_sample_waits(server, buffer, s, pack_reply(4, 1.0))  # sample 5 left before reply 4
        assert not _next_sample_waits(server, buffer, s, pack_reply(5, 1.0))  # reply 5 is not overtaken by it
        assert server.recv(64) == pack_sample(5, 5e-3, [0.0])  # peeked, not taken


def test_the_record_grows_by_blocks_of_fixed_size():
    r = Record({"t": 1, "y": 2})
    for i in range(BLOCK_ROWS + 1):
        r.append(np.array([i, i, -i], dtype=float))
    assert r.rows == BLOCK_ROWS + 1 and len(r._blocks) == 2
    assert r["t"][-1] == BLOCK_ROWS and r["y"].shape == (BLOCK_ROWS + 1, 2)
    assert r["t"].base is r["y"].base is not None  # one array behind every column, made once
    r.append(np.array([-1.0, 0.0, 0.0]))
    assert r["t"][-2:].tolist() == [BLOCK_ROWS, -1.0] and r.rows == BLOCK_ROWS + 2


def test_the_counts_are_recorded_with_every_row():
    s = slider_session()
    feed(s, 0, 0.0)
    s.handle(b"x", "rig")
    feed(s, 1, 1e-3)
    assert list(s.record["count_wrong_size"]) == [0, 1]
    assert set(COUNTS) == {name.removeprefix("count_") for name in s.record.columns if name.startswith("count_")}


# --- the two commands, as a user runs them: accfb-control in a process, accfb-rig in this one ---


def start_controller(*argv: str) -> tuple[subprocess.Popen, int]:
    """accfb-control on an ephemeral port of 127.0.0.1; (process, port) once it listens (its first stderr line)."""
    proc = subprocess.Popen(
        [*entry("accfb-control"), "--listen", "127.0.0.1:0", *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
    )
    line = proc.stderr.readline()
    match = re.search(r"listening on 127\.0\.0\.1:(\d+)", line)
    assert match, line + proc.stderr.read()
    return proc, int(match.group(1))


def test_the_commands_close_the_loop_and_their_recordings_open_together(tmp_path, capsys):
    control, rig = tmp_path / "control.rrd", tmp_path / "rig.rrd"
    proc, port = start_controller("--duration", "0.5", "--out", str(control))
    code, out, err = call(
        entry_main("accfb-rig"),
        ["--connect", f"127.0.0.1:{port}", "--duration", "0.5", "--lockstep", "--out", str(rig)],
        capsys,
    )
    stdout, stderr = proc.communicate(timeout=120)
    assert code == 0 and proc.returncode == 0, (err, stderr)
    assert f"recording id udp-{port}" in out and f"recording id udp-{port}" in stdout
    assert "traffic refused or remarked: none" in stdout
    # one application and one recording id: the viewer merges the two files into one recording
    c, r = (recording.load(path, recording_id=f"udp-{port}") for path in (control, rig))
    assert c.application_id == r.application_id == "accfb_mujoco udp"
    offline = simulate_trace(load_plant(), Scenario(duration=0.5), [Scenario().seed])
    t, x_hat = c.series["panels/04_position/estimate"]
    v = offline.est_valid
    assert np.max(np.abs(t - offline.t[v])) <= 1e-9  # s: the viewer's timeline keeps nanoseconds
    assert np.array_equal(x_hat, offline.est_x[0, v, 0])
    assert np.array_equal(r.series["panels/04_position/true"][1], offline.x[0, :, 0])
    assert "udp/traffic/wrong_size" in c.series and "udp/timing/answer_s" in c.series
    assert c.series["udp/timing/arrival_interval_s"][1].size == offline.t.size - 1
    assert "time between samples' arrivals" in stdout
    assert "rig/force_held" in r.series


def test_ctrl_c_ends_the_controller_with_its_recording_complete(tmp_path):
    out = tmp_path / "control.rrd"
    # no --duration: until Ctrl-C; --no-error-bars: no standard deviation is read here, and without a duration
    # the controller would first warm their tables up over 20 s of samples (WARM_UP_S, about 1.5 s of CPU)
    proc, port = start_controller("--out", str(out), "--no-error-bars")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rig:
        rig.connect(("127.0.0.1", port))
        for k in range(3):
            rig.send(pack_sample(k, k * 1e-3, [0.0]))
            assert unpack_reply(rig.recv(64))[0] == k  # answered: the three samples are in
        rig.send(b"junk")
        rig.send(pack_sample(3, 3e-3, [0.0]))
        assert unpack_reply(rig.recv(64))[0] == 3
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 0, stderr
    assert "stopped by SIGINT" in stdout and "wrong_size 1" in stdout
    rec = recording.load(out)
    assert rec.series["control/u"][0].size == 4
    assert rec.series["udp/traffic/wrong_size"][1][-1] == 1


def test_only_loopback_addresses_listen_without_a_warning():
    # (not run on 0.0.0.0: a test does not open a port to the network; the warning is decided here)
    assert loopback("127.0.0.1") and loopback("127.0.0.2") and loopback("::1") and loopback("localhost")
    assert not loopback("0.0.0.0") and not loopback("192.168.1.10") and not loopback("rig.local")


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--listen", "127.0.0.1:99999", "--out", "c.rrd"], "--listen must be HOST:PORT"),
        (["--listen", "0", "--out", "c.txt"], "--out must name a .rrd file"),
        (["--listen", "0", "--out", "c.rrd", "--duration", "-1"], "--duration"),
        (["--listen", "0", "--out", "c.rrd", "--model", "chain2", "--law", "paper"], "does not honour --law"),
    ],
)
def test_the_controller_refuses_a_bad_input_in_one_line(argv, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, err = call(entry_main("accfb-control"), argv, capsys)
    assert code == 2 and len(err) == 1 and message in err[0], err


def test_the_commands_share_accfb_sims_options_in_its_words():
    from accfb_mujoco.cli import control, rig, sim

    # what --out writes, when a run ends, what --connect reaches (the controller for the rig, a
    # viewer for accfb-sim --realtime and accfb-control) and what --spawn's viewer shows (accfb-sim's
    # the file when done, unless --realtime; these two a live stream): each command's own
    # and the controller's --noise-std states the rig's sensor sigma (as accfb-estimate's does a log's),
    # where the rig's (accfb-sim's) sets the noise it adds
    ours = {"--out", "--duration", "-h", "--connect", "--spawn"}
    theirs = {flag: a.help for a in sim.build_parser()._actions for flag in a.option_strings}
    for make, own in ((control.build_parser, {"--noise-std"}), (rig.build_parser, set())):
        actions = {flag: a for a in make()._actions for flag in a.option_strings}
        shared = set(actions) & set(theirs) - ours - own
        assert {flag: actions[flag].help for flag in shared} == {flag: theirs[flag] for flag in shared}
    controller = {flag for a in control.build_parser()._actions for flag in a.option_strings}
    for flag in ("--equations", "--eps", "--t-max", "--windows", "--quadrature", "--law", "--reference", "--identify"):
        assert flag in controller
    assert {"--noise-std", "--no-error-bars", "--max-std"} <= controller
    assert "--noise-std" in {flag for a in rig.build_parser()._actions for flag in a.option_strings}


def test_a_rig_with_nobody_listening_says_so_and_holds_no_force(tmp_path, capsys):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as closed:
        closed.bind(("127.0.0.1", 0))
        port = closed.getsockname()[1]  # free once closed: nothing listens there
    argv = ["--connect", f"127.0.0.1:{port}", "--lockstep", "--timeout", "0.01", "--duration", "0.06"]
    code, out, err = call(entry_main("accfb-rig"), [*argv, "--out", str(tmp_path / "rig.rrd")], capsys)
    assert code == 0 and "answered in time: 0 of 60" in out
    assert len(err) == 1 and "no reply came from" in err[0] and "refused" in err[0]
    assert np.array_equal(recording.load(tmp_path / "rig.rrd").series["rig/force_held"][1], np.zeros(61))


def test_a_lockstep_rig_whose_controller_stopped_does_not_wait_out_the_timeout_at_every_sample(tmp_path, capsys):
    """A refusal ends the wait for that sample (no reply can come): a controller that died left the rig
    waiting --timeout at every sample (1 s by default: half an hour for a 2 s run). Here the longest
    --timeout, 3600 s: run in a thread, the rig must be done within a minute (a bound, not a speed)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as closed:
        closed.bind(("127.0.0.1", 0))
        port = closed.getsockname()[1]  # free once closed: nothing listens there
    argv = ["--connect", f"127.0.0.1:{port}", "--lockstep", "--timeout", "3600", "--duration", "0.2"]
    done: list = []
    rig = threading.Thread(
        target=lambda: done.append(call(entry_main("accfb-rig"), [*argv, "--out", str(tmp_path / "r.rrd")], capsys)),
        daemon=True,
    )
    rig.start()
    rig.join(timeout=60)
    assert not rig.is_alive(), "the rig waited out its timeout with nothing listening"
    code, out, err = done[0]
    assert code == 0 and "answered in time: 0 of 200" in out and "refused" in err[0]


def test_two_accelerometers_travel_in_the_models_sensor_order(tmp_path):
    text = (ROOT / "models" / "chain2.xml").read_text()
    two = '<accelerometer name="accel1" site="cart1_site"/><accelerometer name="accel2" site="imu2"/>'
    path = tmp_path / "chain2_two_accelerometers.xml"
    path.write_text(text.replace('<accelerometer name="accel2" site="imu2"/>', two))
    plant = load_plant(path)
    assert plant.system.p == 2
    sc = Scenario(equations="general", eps=None, t_max=None, duration=3.0)
    session, run = over_loopback(path, sc)
    offline = run_chain(plant, sc)
    rec = session.record
    assert session.gate.size == 12 + 8 * 2 and rec["y"].shape == (offline.t.size, 2)
    assert np.array_equal(rec["y"], offline.y_meas[0]) and np.array_equal(run.y, offline.y_true[0])
    valid = offline.est_valid
    assert np.array_equal(rec["est_x"][valid, :2], offline.est_x[0, valid])
    assert np.array_equal(rec["u"], offline.u[0])
    series = udp_recording.controller_series(
        rec, reference_at(plant, sc, rec["t"]), False, plant.params.joint_names, plant.params.sensor_names, 1
    )
    out = udp_recording.write(
        tmp_path / "control.rrd",
        series,
        {},
        "two",
        chain=dict(
            joints=plant.params.joint_names, sensors=plant.params.sensor_names, controlled=1, geometry=plant.layout
        ),
    )
    back = recording.load(out)
    for r, name in enumerate(plant.params.sensor_names):
        assert np.array_equal(back.series[f"measurement/{name}/measured"][1], offline.y_meas[0, :, r])
    assert np.array_equal(back.series["state/slide1/position/estimate"][1], offline.est_x[0, valid, 0])
