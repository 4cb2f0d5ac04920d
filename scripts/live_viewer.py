"""The slider in MuJoCo's interactive viewer, the estimator and the PID running as its control callback.

The callback (:class:`accfb_mujoco.simulation.callback.ControlCallback`) reads the accelerometer,
estimates x, xdot and int x, and drives the motor at every control instant of ``mj_step``; this
script paces the steps to the wall clock and redraws the viewer at about 60 Hz. The viewer's
window title bar shows nothing of ours: the estimate is printed once a second (x, its estimate
and the reference, in m). A push with the mouse (double-click the cart, then Ctrl + right drag)
is a force the estimator does not know of: its estimate is then off until the windows restart.

Run:  python scripts/live_viewer.py                       # the periodic reference, 60 s
      python scripts/live_viewer.py --duration 20 --reference step --model models/slider.xml

Needs a display: without one it says so in one line and exits with status 1.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import mujoco

from accfb_mujoco.simulation.callback import ControlCallback
from accfb_mujoco.simulation.plant import default_model_path, load_plant
from accfb_mujoco.simulation.scenario import Scenario

REDRAW_S = 1 / 60  # s between viewer redraws
PRINT_S = 1.0  # s between printed lines


def has_display() -> bool:
    """Whether a window can open: an X or Wayland display on Linux (macOS and Windows have one)."""
    if sys.platform.startswith("linux"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="live_viewer.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--model", default=str(default_model_path()), help="the slider's MJCF file")
    p.add_argument("--duration", type=float, default=60.0, help="run length in s (default 60)")
    p.add_argument("--reference", choices=("periodic", "step"), default="periodic", help="x*(t) (default periodic)")
    args = p.parse_args(argv)
    if not has_display():
        print("live_viewer.py: no display (DISPLAY and WAYLAND_DISPLAY are unset): MuJoCo's viewer needs one")
        return 1
    try:
        plant = load_plant(args.model)
        callback = ControlCallback(plant, Scenario(duration=args.duration, reference=args.reference))
        if not plant.scalar:
            raise ValueError(f"{args.model}: this script shows the slider (one cart, one accelerometer)")
    except ValueError as exc:
        print(f"live_viewer.py: {exc}")
        return 2
    import mujoco.viewer  # only now: it loads the GUI libraries

    m, d = plant.model, plant.data
    plant.reset()
    reference = Scenario(reference=args.reference).reference_trajectory()
    try:
        viewer = mujoco.viewer.launch_passive(m, d)
    except Exception as exc:  # a display that cannot open a window: GLFW's error, in one line
        print(f"live_viewer.py: MuJoCo's viewer could not open: {exc}")
        return 1
    with viewer, callback.installed():
        try:
            run(viewer, callback, m, d, args.duration, reference)
        except ValueError as exc:  # the viewer's reset sent time back: this run is over
            print(f"live_viewer.py: {exc}")
            return 1
    return 0


def run(viewer, callback: ControlCallback, m: mujoco.MjModel, d: mujoco.MjData, duration: float, reference) -> None:
    """Step until the window closes or the run ends, paced to the wall clock, redrawn at about 60 Hz."""
    start, redraw, printed = time.perf_counter(), 0.0, 0.0
    while viewer.is_running() and d.time < duration:
        mujoco.mj_step(m, d)
        if d.time - redraw >= REDRAW_S:
            viewer.sync()
            redraw = d.time
            ahead = d.time - (time.perf_counter() - start)
            if ahead > 0:
                time.sleep(ahead)  # paced to the wall clock, a frame at a time
        if d.time - printed >= PRINT_S and callback.estimate is not None:
            x, x_hat, x_ref = d.qpos[0], callback.estimate.x[0], float(reference(d.time).x)
            print(f"t = {d.time:6.2f} s   x = {x: .4f} m   x_hat = {x_hat: .4f} m   x* = {x_ref: .4f} m")
            printed = d.time


if __name__ == "__main__":
    status = main()
    sys.stdout.flush()
    # os._exit, not sys.exit: after the viewer has closed, the interpreter's teardown of its GL
    # context crashed (Segmentation fault, mujoco 4.0.1 under Xvfb on llvmpipe); nothing is left to do
    os._exit(status)
