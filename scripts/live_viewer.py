"""The slider in MuJoCo's interactive viewer, the estimator and the PID running as its control callback.

The callback (:class:`accfb_mujoco.simulation.callback.ControlCallback`) reads the accelerometer,
estimates x, xdot and int x, and drives the motor at every control instant of ``mj_step``; this
script paces the steps to the wall clock and redraws the viewer at about 60 Hz. The viewer's
window title bar shows nothing of ours: the estimate is printed once a second (x, its estimate
and the reference, in m). A push with the mouse (double-click the cart, then Ctrl + right drag)
is a force the estimator does not know of: its estimate is then off until the windows restart.

The camera frames the rail from the side (the model has no camera of its own; MuJoCo's default
free camera showed almost nothing of it). Two markers are drawn over the cart: the estimate x_hat
(a red bar just above it) and the reference x* (a grey post).

``--still OUT.png`` opens no window: it runs ``--duration`` s unpaced with the callback
installed and renders that instant offscreen (``mujoco.Renderer``, the same camera and markers);
it needs an OpenGL context (a display, or MUJOCO_GL=egl / osmesa).

Run:  python scripts/live_viewer.py                       # the periodic reference, 60 s
      python scripts/live_viewer.py --duration 20 --reference step --model models/slider.xml
      python scripts/live_viewer.py --duration 0.8 --reference step --still docs/live_viewer.png

Needs a display: without one it says so in one line and exits with status 1.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import mujoco
import numpy as np

from accfb_mujoco.simulation.callback import ControlCallback
from accfb_mujoco.simulation.plant import default_model_path, load_plant
from accfb_mujoco.simulation.scenario import Scenario

REDRAW_S = 1 / 60  # s between viewer redraws
PRINT_S = 1.0  # s between printed lines
# the camera: from the side of the rail (-1 m to 2 m along x), a little above it, the cart's travel in view
LOOKAT_M, DISTANCE_M, AZIMUTH_DEG, ELEVATION_DEG = (0.5, 0.0, 0.1), 1.9, 90.0, -15.0
STILL_SIZE = (1280, 720)  # pixels of a --still


def frame(cam: mujoco.MjvCamera) -> None:
    """Point a free camera at the slider's rail, from its side."""
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = LOOKAT_M
    cam.distance, cam.azimuth, cam.elevation = DISTANCE_M, AZIMUTH_DEG, ELEVATION_DEG


def draw_markers(scn: mujoco.MjvScene, x_hat: float | None, x_ref: float) -> None:
    """Add, above the cart (orange), the estimate (a red box at x_hat, m) and the reference (a grey
    bar at x*, m) to ``scn``."""
    scn.ngeom = min(scn.ngeom, scn.maxgeom - 2)
    markers = [(x_ref, 0.2, (0.006, 0.02, 0.2), (0.85, 0.85, 0.85, 1.0))]
    if x_hat is not None:
        markers.append((x_hat, 0.13, (0.1, 0.02, 0.03), (0.9, 0.15, 0.15, 1.0)))
    for x, z, size, rgba in markers:
        g = scn.geoms[scn.ngeom]
        mujoco.mjv_initGeom(
            g, mujoco.mjtGeom.mjGEOM_BOX, np.array(size), np.array([x, 0.0, z]), np.eye(3).reshape(-1), np.array(rgba)
        )
        scn.ngeom += 1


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
    p.add_argument("--still", metavar="OUT.png", help="no window: run --duration s unpaced, render that instant here")
    args = p.parse_args(argv)
    if args.still is None and not has_display():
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
    m, d = plant.model, plant.data
    plant.reset()
    reference = Scenario(reference=args.reference).reference_trajectory()
    if args.still is not None:
        return still(callback, m, d, args.duration, reference, args.still)
    import mujoco.viewer  # only now: it loads the GUI libraries

    try:
        viewer = mujoco.viewer.launch_passive(m, d)
    except Exception as exc:  # a display that cannot open a window: GLFW's error, in one line
        print(f"live_viewer.py: MuJoCo's viewer could not open: {exc}")
        return 1
    with viewer, callback.installed():
        with viewer.lock():
            frame(viewer.cam)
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
            with viewer.lock():
                viewer.user_scn.ngeom = 0
                draw_markers(viewer.user_scn, _x_hat(callback), float(reference(d.time).x))
            viewer.sync()
            redraw = d.time
            ahead = d.time - (time.perf_counter() - start)
            if ahead > 0:
                time.sleep(ahead)  # paced to the wall clock, a frame at a time
        if d.time - printed >= PRINT_S and callback.estimate is not None:
            x, x_hat, x_ref = d.qpos[0], callback.estimate.x[0], float(reference(d.time).x)
            print(f"t = {d.time:6.2f} s   x = {x: .4f} m   x_hat = {x_hat: .4f} m   x* = {x_ref: .4f} m")
            printed = d.time


def _x_hat(callback: ControlCallback) -> float | None:
    return None if callback.estimate is None else float(callback.estimate.x[0])


def still(callback: ControlCallback, m: mujoco.MjModel, d: mujoco.MjData, duration: float, reference, out: str) -> int:
    """Run ``duration`` s unpaced with the callback installed; render the last instant to ``out`` (PNG)."""
    from PIL import Image

    with callback.installed():
        while d.time < duration - 0.5 * m.opt.timestep:
            mujoco.mj_step(m, d)
    m.vis.headlight.ambient[:] = 0.5  # visual only, as the buffer: a brighter still
    m.vis.global_.offwidth = max(m.vis.global_.offwidth, STILL_SIZE[0])  # the offscreen buffer
    m.vis.global_.offheight = max(m.vis.global_.offheight, STILL_SIZE[1])
    try:
        renderer = mujoco.Renderer(m, height=STILL_SIZE[1], width=STILL_SIZE[0])
    except Exception as exc:  # no OpenGL context: GLFW's, EGL's or OSMesa's error, in one line
        print(f"live_viewer.py: cannot render offscreen: {exc}")
        return 1
    cam = mujoco.MjvCamera()
    frame(cam)
    renderer.update_scene(d, camera=cam)
    draw_markers(renderer.scene, _x_hat(callback), float(reference(d.time).x))
    Image.fromarray(renderer.render()).save(out)
    renderer.close()
    x_hat = _x_hat(callback)
    print(f"wrote {out}: t = {d.time:.3f} s, x = {d.qpos[0]:.4f} m, x_hat = {x_hat:.4f} m")
    return 0


if __name__ == "__main__":
    status = main()
    sys.stdout.flush()
    # os._exit, not sys.exit: after the viewer has closed, the interpreter's teardown of its GL
    # context crashed (Segmentation fault, mujoco 4.0.1 under Xvfb on llvmpipe); nothing is left to do
    os._exit(status)
