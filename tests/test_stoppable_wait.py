"""A signal that lands inside one of asyncio's callbacks still stops the engine's bounded waits.

asyncio logs an exception raised in a plain callback (a socket's read, a future's done-callback)
and waits on; a handler that raised there would have been lost, with every later signal ignored
(the first one sets them to SIG_IGN). :func:`engine._run_stoppable` runs its loop under
:func:`interrupts.held`, so the signal cancels the task instead, and is raised when the loop ends.
"""

from __future__ import annotations

import asyncio
import os
import signal

import pytest

from accfb_mujoco import interrupts
from accfb_mujoco.sweeps.engine import _run_stoppable

LONG_S = 60.0  # what the wait would last if the signal were lost (a bound: it is cancelled at once)


@pytest.fixture
def handlers():
    restore = interrupts.install()
    yield
    restore()


@pytest.mark.parametrize("where", ["a callback", "the task", "before the task runs"])
def test_a_signal_anywhere_in_the_loop_ends_the_wait(handlers, where):
    ran = []

    async def waits() -> str:
        loop = asyncio.get_running_loop()
        if where == "a callback":  # the handler runs right after os.kill, inside Handle._run
            loop.call_soon(os.kill, os.getpid(), signal.SIGTERM)
        elif where == "the task":
            os.kill(os.getpid(), signal.SIGTERM)
        ran.append(True)
        await asyncio.sleep(LONG_S)
        return "waited it out"

    def make():
        if where == "before the task runs":  # while the loop and its task are being built
            os.kill(os.getpid(), signal.SIGTERM)
        return waits()

    with pytest.raises(interrupts.Interrupted) as info:  # a lost signal: the wait returns after LONG_S
        _run_stoppable(make)
    assert info.value.signum == signal.SIGTERM
    assert ran == ([] if where == "before the task runs" else [True])
