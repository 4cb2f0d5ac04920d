"""The bounded waits of the Dask engine, tried as a tester would: a stop at any moment ends them cleanly.

Run in child processes: a signal is sent to the process itself, from inside asyncio's event loop
construction, which is where a SIGTERM sent right after the TCP connection was accepted used to
land (the command exited 143, but with a traceback of asyncio's half-built loop, and "coroutine
was never awaited" warnings, on stderr).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from accfb_mujoco.sweeps.engine import EngineError, check_address

ROOT = Path(__file__).resolve().parents[1]

_STOP_WHILE_THE_LOOP_IS_BUILT = """
import asyncio.selector_events as se, gc, os, signal, socket, sys
from accfb_mujoco import interrupts
from accfb_mujoco.sweeps.engine import probe_scheduler

server = socket.create_server(("127.0.0.1", 0))  # listens, never answers: the connection is accepted by the kernel
port = server.getsockname()[1]
make_pipe = se.BaseSelectorEventLoop._make_self_pipe

def interrupted_pipe(self):
    os.kill(os.getpid(), signal.SIG{name})  # delivered at the next bytecode: inside the loop's constructor
    return make_pipe(self)

se.BaseSelectorEventLoop._make_self_pipe = interrupted_pipe
interrupts.install()
try:
    probe_scheduler(f"tcp://127.0.0.1:{{port}}", 30)
    print("answered")
except interrupts.Interrupted as exc:
    print("stopped by", exc.name)
gc.collect()
"""


@pytest.mark.parametrize("name", ["TERM", "INT", "HUP"])
def test_a_signal_while_the_probe_builds_its_event_loop_stops_it_without_a_traceback(name):
    done = subprocess.run(
        [sys.executable, "-W", "default", "-c", _STOP_WHILE_THE_LOOP_IS_BUILT.format(name=name)],
        capture_output=True,
        text=True,
        timeout=120,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"},
        cwd=ROOT,
    )
    assert done.stdout.strip() == f"stopped by SIG{name}", done.stdout + done.stderr
    for text in ("Traceback", "Exception ignored", "never awaited", "unclosed", "Task was destroyed"):
        assert text not in done.stderr, done.stderr


@pytest.mark.parametrize(
    "address",
    ["tcp://127.0.0.1:0", "tcp://[::1]:0", "tcp://127.0.0.1:65536", "tcp://[zz]:1", "tcp://127.0.0.1", "127.0.0.1:80"],
)
def test_an_address_without_a_usable_port_is_refused_in_one_line(address):
    with pytest.raises(EngineError, match="tcp://HOST:PORT") as info:
        check_address(address)
    assert "\n" not in str(info.value)


class _NoWorkers:
    """A client of a scheduler that no worker ever joins: wait_for_workers times out."""

    def __init__(self) -> None:
        self.waited = []

    def wait_for_workers(self, n, timeout):
        self.waited.append(timeout)
        raise TimeoutError


def test_the_wait_for_a_worker_is_the_connect_timeout():
    from accfb_mujoco.sweeps.engine import _check_workers

    client = _NoWorkers()
    with pytest.raises(EngineError, match=r"no worker joined within 2\.5 s \(--connect-timeout S waits longer\)"):
        _check_workers(client, "tcp://127.0.0.1:8786", 2.5)
    assert client.waited == [2.5]  # was the fixed 20 s whatever --connect-timeout said
