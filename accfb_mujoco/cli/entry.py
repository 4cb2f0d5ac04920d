"""The console scripts' entry points: signal handlers first, then the heavy imports.

Importing a command module imports MuJoCo and Rerun, which takes about a second. A Ctrl-C in
that second would end in a KeyboardInterrupt traceback if the command module were the entry
point; here the handlers of :mod:`accfb_mujoco.interrupts` are installed before anything heavy
is imported, so it ends in one line and exit status 130 like any other interruption.
"""

from __future__ import annotations

import importlib

from .. import interrupts as signals

COMMANDS = {
    "accfb-sim": ("accfb_mujoco.cli.sim", "main"),
    "accfb-mc": ("accfb_mujoco.cli.mc", "mc_main"),
    "accfb-sweep": ("accfb_mujoco.cli.sweep", "sweep_main"),
    "accfb-compare": ("accfb_mujoco.cli.compare", "main"),
    "accfb-estimate": ("accfb_mujoco.cli.estimate", "main"),
    "accfb-control": ("accfb_mujoco.cli.control", "main"),
    "accfb-rig": ("accfb_mujoco.cli.rig", "main"),
}


def _run(prog: str, argv: list[str] | None = None) -> int:
    restore = signals.install()
    try:
        module, name = COMMANDS[prog]
        main = getattr(importlib.import_module(module), name)
        return main(argv)
    except (signals.Interrupted, KeyboardInterrupt) as exc:  # during the imports or the argument parsing
        return signals.as_exit(prog, exc)
    finally:
        restore()


def sim(argv: list[str] | None = None) -> int:
    return _run("accfb-sim", argv)


def mc(argv: list[str] | None = None) -> int:
    return _run("accfb-mc", argv)


def sweep(argv: list[str] | None = None) -> int:
    return _run("accfb-sweep", argv)


def compare(argv: list[str] | None = None) -> int:
    return _run("accfb-compare", argv)


def estimate(argv: list[str] | None = None) -> int:
    return _run("accfb-estimate", argv)


def control(argv: list[str] | None = None) -> int:
    return _run("accfb-control", argv)


def rig(argv: list[str] | None = None) -> int:
    return _run("accfb-rig", argv)
