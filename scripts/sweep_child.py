"""``accfb-sweep ARGV`` in this fresh process, for scripts/bench.py: prints one JSON line of what it cost.

Run:  python scripts/sweep_child.py ARGV...   (bench.py --sweep-only runs it)

The report: the CPU s of this process (the driver: the command, and on a local cluster its
scheduler and nannies) and of every process the cluster started (fork server, workers), in
all and by role, read just before the cluster closes; this process' peak RSS; the hosts that
ran tasks.

This file is the ``__main__`` of the command, as the ``accfb-sweep`` console script is: a local
cluster's worker processes import the ``__main__`` of the process that started them, so its
top level imports only the standard library, as the console script's does (importing this
benchmark's module there would charge each worker about 0.7 s of CPU the real command does not
pay).
"""

from __future__ import annotations

import json
import os
import resource
import sys


def sweep_child(argv: list[str]) -> dict:
    """Run accfb-sweep ARGV here; the report (see the module's docstring)."""
    import psutil

    from accfb_mujoco.cli import sweep as cli
    from accfb_mujoco.sweeps import engine as engine_mod

    seen = {"workers_cpu": 0.0, "roles": {}, "hosts": []}
    real = engine_mod.open_engine

    class Spy:
        def __init__(self, *a, **k):
            self.context = real(*a, **k)

        def __enter__(self):
            self.engine = self.context.__enter__()
            return self.engine

        def __exit__(self, *exc):
            total, roles, me = 0.0, {}, os.getpid()
            for p in psutil.Process().children(recursive=True):  # fork server, workers (and what they reaped)
                try:
                    t, line, parent = p.cpu_times(), " ".join(p.cmdline()), p.ppid()
                except psutil.Error:
                    continue
                cpu = t.user + t.system + t.children_user + t.children_system
                total += cpu
                # the fork server and the resource tracker are this process' children; the workers, forked
                # from the fork server (so with its command line), its children
                role = next((r for r in ("forkserver", "resource_tracker") if r in line and parent == me), "worker")
                roles[role] = roles.get(role, 0.0) + cpu
            seen["workers_cpu"], seen["roles"] = total, roles
            if self.engine.client is not None:
                seen["hosts"] = sorted({w.split("//")[1].split(":")[0] for w in self.engine.client.nthreads()})
            return self.context.__exit__(*exc)

    cli.open_engine = Spy
    with open(os.devnull, "w") as null:
        stdout, sys.stdout = sys.stdout, null
        try:
            code = cli.sweep_main(argv)
        finally:
            sys.stdout = stdout
    me = resource.getrusage(resource.RUSAGE_SELF)
    return dict(seen, code=code, driver_cpu=me.ru_utime + me.ru_stime, driver_rss_mib=me.ru_maxrss / 1024)


if __name__ == "__main__":
    print(json.dumps(sweep_child(sys.argv[1:])))
