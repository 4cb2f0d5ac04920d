"""The Dask engine's waits are bounded and stoppable: a port that never speaks Dask, garbage, too many workers."""

from __future__ import annotations

import contextlib
import signal
import socket
import subprocess
import threading

import pytest
from commands import call, entry

from accfb_mujoco.cli import mc as mc_cli
from accfb_mujoco.cli import sweep as sweep_cli
from accfb_mujoco.sweeps.engine import EngineError, probe_scheduler


class Listener:
    """A socket on 127.0.0.1 that accepts connections and either stays silent or answers with ``reply``."""

    def __init__(self, reply: bytes | None = None) -> None:
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.address = f"tcp://127.0.0.1:{self.sock.getsockname()[1]}"
        self.reply, self.conns, self.accepted = reply, [], threading.Event()
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        while True:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return
            self.conns.append(conn)
            if self.reply is not None:
                conn.sendall(self.reply)
            self.accepted.set()

    def close(self) -> None:
        self.sock.close()
        for c in self.conns:
            c.close()


@pytest.fixture
def silent():
    server = Listener()
    yield server
    server.close()


@pytest.fixture
def garbage():
    server = Listener(b"HTTP/1.1 400 Bad Request\r\n\r\n" + b"\xff" * 4096)
    yield server
    server.close()


def test_a_silent_port_fails_within_the_timeout(silent):
    with pytest.raises(EngineError, match=r"no Dask scheduler answered within 0\.3 s"):
        probe_scheduler(silent.address, 0.3)


def test_garbage_is_not_a_scheduler_and_not_out_of_memory(garbage):
    with pytest.raises(EngineError, match="answers, but not as a Dask scheduler") as info:
        probe_scheduler(garbage.address, 5.0)
    assert "memory" not in str(info.value).lower()


def test_a_closed_port_is_unreachable():
    with socket.create_server(("127.0.0.1", 0)) as s:
        port = s.getsockname()[1]  # closed again when the block ends
    with pytest.raises(EngineError, match="cannot reach the scheduler"):
        probe_scheduler(f"tcp://127.0.0.1:{port}", 0.5)


@pytest.mark.parametrize("main", [sweep_cli.sweep_main, mc_cli.mc_main], ids=["sweep", "mc"])
def test_the_commands_refuse_in_one_line(tmp_path, capsys, silent, garbage, main):
    base = ["--runs", "20", "--duration", "0.3", "--out", str(tmp_path / "x.rrd")]
    cases = [
        (["--scheduler", silent.address, "--connect-timeout", "0.3"], "no Dask scheduler answered within 0.3 s"),
        (["--scheduler", garbage.address], "not as a Dask scheduler"),
        (["--scheduler", "local", "--workers", "1024"], "--workers 1024: this process may use"),
        (["--scheduler", silent.address, "--connect-timeout", "0"], "--connect-timeout must be a time in (0, 3600]"),
    ]
    for extra, message in cases:
        code, _, err = call(main, [*base, *extra], capsys)
        assert code == 2 and len(err) == 1 and message in err[0], (extra, err)
    assert list(tmp_path.iterdir()) == []


def test_sigterm_stops_the_wait_for_a_silent_scheduler(tmp_path, silent):
    argv = entry("accfb-sweep") + ["--snr", "20", "--runs", "2", "--scheduler", silent.address]
    argv += ["--connect-timeout", "3600", "--out", str(tmp_path / "x.rrd")]
    child = subprocess.Popen(argv, stderr=subprocess.PIPE, text=True)
    try:
        assert silent.accepted.wait(120), "the command never connected"
        child.send_signal(signal.SIGTERM)  # it is waiting for the handshake now
        _, err = child.communicate(timeout=60)
    finally:
        child.kill()
    assert child.returncode == 128 + signal.SIGTERM, err
    assert "Traceback" not in err and "stopped by SIGTERM" in err, err


def test_a_stopped_worker_does_not_hold_its_tasks_for_ever(monkeypatch):
    """kill -STOP one of two local workers: the scheduler drops it after the worker TTL (60 s in use,
    here Dask's floor of ten heartbeats, checked every 1 s) and its tasks run on the other; every
    result comes back. Its nanny then waits for the stopped worker to close before it kills it."""
    import os

    from accfb_mujoco.sweeps import engine

    # a TTL below Dask's floor (10 x its 0.5 s heartbeat) is the floor; the TTL is also the period of
    # the scheduler's check, so 1 s finds the silent worker 5-6 s after its last heartbeat, not 5-7 s
    monkeypatch.setitem(engine.HOUSEKEEPING, "distributed.scheduler.worker-ttl", "1s")
    # Dask's own waits, shortened (test time only; what is tested is that our engine's TTL reruns the
    # tasks): the local cluster's scheduler and nannies run in this process. The scheduler asks for a
    # heartbeat every heartbeat_interval(n) s (0.5 s below 11 workers): at 0.1 s the TTL's floor is
    # 1 s, not 5 s. The nanny asked to restart the stopped worker waits 0.8 x its kill timeout (5 s)
    # for a graceful close before it kills it: 0.4 s. If Dask renames either, setattr fails loudly.
    import distributed.nanny
    import distributed.scheduler

    monkeypatch.setattr(distributed.scheduler, "heartbeat_interval", lambda n: 0.1)
    kill = distributed.nanny.Nanny.kill

    async def quick_kill(self, timeout: float = 5, reason: str = "nanny-kill") -> None:
        await kill(self, timeout=min(timeout, 0.5), reason=reason)

    monkeypatch.setattr(distributed.nanny.Nanny, "kill", quick_kill)
    with engine.open_engine("local", 2) as eng:
        pids = sorted(eng.worker_pids().values())
        os.kill(pids[0], signal.SIGSTOP)
        results: dict = {}
        collect = threading.Thread(target=lambda: results.update(eng.unordered(abs, [(-k,) for k in range(12)])))
        try:
            collect.start()
            collect.join(timeout=120)  # without the TTL this waits for ever (a bound, not a speed)
            assert not collect.is_alive(), "the stopped worker's tasks were never rerun"
        finally:
            with contextlib.suppress(ProcessLookupError):  # its nanny may have replaced it by then
                os.kill(pids[0], signal.SIGCONT)
    assert results == {k: k for k in range(12)}
