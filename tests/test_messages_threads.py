"""MuJoCo's warnings held per thread: a Dask worker compiles models on several threads at once."""

import os
import sys
import threading

from accfb_mujoco.simulation import messages


def test_held_warnings_are_per_thread():
    messages.install("test")
    errors, barrier = [], threading.Barrier(4)

    def work():
        try:
            barrier.wait(timeout=60)
            for _ in range(2000):
                with messages.held():
                    messages._show("held by this thread")  # what MuJoCo calls, on the compiling thread
                    os.sched_yield()  # let another thread enter and leave its own held block meanwhile
        except Exception as exc:  # a shared list would be replaced under another thread: TypeError
            errors.append(exc)

    threads = [threading.Thread(target=work) for _ in range(4)]
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # switch threads often, as a busy worker's would
    try:
        for th in threads:
            th.start()
        for th in threads:
            th.join(timeout=120)
    finally:
        sys.setswitchinterval(interval)
    assert not errors
