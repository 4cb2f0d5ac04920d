"""The MuJoCo control callback: the offline loop's estimates and forces, bit for bit, installed or called."""

import functools
import re
import subprocess
import sys

import mujoco
import numpy as np
import pytest
from commands import ENV, ROOT

from accfb_mujoco.simulation import chain_loop, loop
from accfb_mujoco.simulation.callback import ControlCallback
from accfb_mujoco.simulation.plant import Plant, load_plant
from accfb_mujoco.simulation.scenario import Scenario, SettingError

INT = mujoco.mjtIntegrator
SLIDER, CHAIN = "models/slider.xml", "models/chain2.xml"


def plant_with(path: str, integrator=None, **option) -> Plant:
    """The model of ``path`` with another integrator (or other options)."""
    spec = mujoco.MjSpec.from_file(path)
    if integrator is not None:
        spec.option.integrator = integrator
    for name, value in option.items():
        setattr(spec.option, name, value)
    return Plant(spec.compile(), path)


def offline(plant: Plant, sc: Scenario):
    return loop.simulate_trace(plant, sc, [sc.seed]) if plant.scalar else chain_loop.run_chain(plant, sc)


def callback_scenario(path: str, period: float | None) -> Scenario:
    base = Scenario() if path == SLIDER else Scenario.for_chain(duration=3.0)
    return Scenario(**(base.as_dict() | {"control_period": period}))


@functools.cache
def offline_run(path: str, integrator, period: float | None):
    """The offline loop of a case, made once for the callback installed and the callback called."""
    return offline(plant_with(path, integrator), callback_scenario(path, period))


def run(plant: Plant, sc: Scenario, instants: int, mode: str, forward_between: bool = False):
    """Run the callback over ``instants`` control instants from the keyframe; its forces and estimates of x."""
    plant.reset()
    m, d = plant.model, plant.data
    cb = ControlCallback(plant, sc)
    forces, xs = [], []

    def record():
        e = cb.estimate
        forces.append(cb.force)
        xs.append(np.full(plant.n_carts, np.nan) if e is None else np.atleast_1d(e.x[0]))

    if mode == "installed":
        with cb.installed():
            for _ in range(instants):
                mujoco.mj_step(m, d)  # the control instant acts at its first stage
                record()
                if cb.nstep > 1:
                    mujoco.mj_step(m, d, nstep=cb.nstep - 1)
                if forward_between:  # as a viewer or a user would: it must not disturb the loop
                    mujoco.mj_forward(m, d)
        assert mujoco.get_mjcb_control() is None
    else:
        for _ in range(instants):
            cb.control(m, d)
            record()
            mujoco.mj_step(m, d, nstep=cb.nstep)
    return np.array(forces), np.array(xs), cb


CASES = [
    (SLIDER, integrator, period, mode)
    for integrator in (INT.mjINT_RK4, INT.mjINT_EULER, INT.mjINT_IMPLICIT, INT.mjINT_IMPLICITFAST)
    for period in (None, 0.002)
    for mode in ("installed", "called")
] + [
    (CHAIN, INT.mjINT_RK4, None, "installed"),
    (CHAIN, INT.mjINT_RK4, 0.003, "installed"),
    (CHAIN, INT.mjINT_EULER, None, "installed"),
    (CHAIN, INT.mjINT_RK4, None, "called"),
]


@pytest.mark.xdist_group("test_callback_offline_runs")  # one worker: each offline run made once under xdist too
@pytest.mark.parametrize(
    ("path", "integrator", "period", "mode"), CASES, ids=[f"{p[7:-4]}-{i.name[6:]}-{t}-{m}" for p, i, t, m in CASES]
)
def test_the_callback_gives_the_offline_loops_forces_and_estimates_bit_for_bit(path, integrator, period, mode):
    plant = plant_with(path, integrator)
    sc = callback_scenario(path, period)
    tr = offline_run(path, integrator, period)
    forces, xs, cb = run(plant, sc, tr.t.size, mode)
    assert (forces == tr.u[0]).all()
    valid = ~np.isnan(xs[:, 0])
    assert (valid == tr.est_valid).all()
    assert (xs[valid] == tr.est_x[0, valid]).all()
    assert cb.live.k == tr.t.size and cb.live.t == tr.t[-1]


def test_a_forward_between_steps_does_not_disturb_the_callback():
    plant = load_plant()
    sc = Scenario(duration=1.0)
    tr = offline(plant, sc)
    forces, xs, _ = run(plant, sc, tr.t.size, "installed", forward_between=True)
    assert (forces == tr.u[0]).all()


def test_the_force_is_held_at_every_rk4_stage_and_the_sample_is_the_current_acceleration():
    plant = load_plant()
    plant.reset()
    m, d = plant.model, plant.data
    cb = ControlCallback(plant, Scenario(control_period=0.002))
    seen = []

    def spy(m_, d_):
        cb(m_, d_)
        if d_ is d:  # not the callback's own mj_forward on its scratch data
            seen.append((d_.time, float(d_.ctrl[0])))

    mujoco.set_mjcb_control(spy)
    try:
        for _ in range(400):
            mujoco.mj_step(m, d)
    finally:
        mujoco.set_mjcb_control(None)
    assert len(seen) == 4 * 400  # RK4: four stages per step
    ctrl = np.array([c for _, c in seen]).reshape(200, 8)  # one control period: 2 steps of 4 stages
    assert (ctrl == ctrl[:, :1]).all()  # held over the whole period
    # the sample at the last instant (0.398 s) is the acceleration there, the previous force acting
    tr = offline(plant, Scenario(control_period=0.002, duration=0.398))
    assert cb.live.t == tr.t[-1] and cb.sample == tr.y_true[0, -1, 0]


def test_the_callback_refuses_what_it_cannot_honour():
    with pytest.raises(ValueError, match="not DISCRETE"):
        ControlCallback(plant_with(SLIDER, INT.mjINT_DISCRETE), Scenario())
    with pytest.raises(ValueError, match="disables actuation"):
        ControlCallback(plant_with(SLIDER, disableflags=int(mujoco.mjtDisableBit.mjDSBL_ACTUATION)), Scenario())
    with pytest.raises(SettingError, match="whole multiple"):
        ControlCallback(load_plant(), Scenario(control_period=0.0015, duration=1.5))
    with pytest.raises(ValueError, match="one run"):
        ControlCallback(load_plant(n_runs=2), Scenario())


def test_the_callback_refuses_a_missed_instant_and_time_going_back():
    plant = load_plant()
    plant.reset()
    m, d = plant.model, plant.data
    cb = ControlCallback(plant, Scenario())
    cb.control(m, d)
    mujoco.mj_step(m, d, nstep=2)  # the instant at 1 ms was never acted at
    with pytest.raises(ValueError, match="missed"):
        cb.control(m, d)
    cb = ControlCallback(plant, Scenario())
    plant.reset()
    for _ in range(3):
        cb.control(m, d)
        mujoco.mj_step(m, d)
    mujoco.mj_resetData(m, d)
    with pytest.raises(ValueError, match="went back"):
        cb.control(m, d)


def test_install_refuses_a_second_callback_and_uninstalls_on_an_exception():
    cb = ControlCallback(load_plant(), Scenario())
    other = ControlCallback(load_plant(), Scenario())
    with pytest.raises(RuntimeError, match="boom"), cb.installed():
        with pytest.raises(ValueError, match="another MuJoCo control callback"):
            other.install()
        raise RuntimeError("boom")
    assert mujoco.get_mjcb_control() is None


def test_the_viewer_example_says_in_one_line_that_it_needs_a_display():
    env = {k: v for k, v in ENV.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    done = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "live_viewer.py")], env=env, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 1
    assert done.stdout.strip().splitlines() == [
        "live_viewer.py: no display (DISPLAY and WAYLAND_DISPLAY are unset): MuJoCo's viewer needs one"
    ]
    assert done.stderr == ""


def test_the_viewer_examples_markers_sit_at_the_estimate_and_the_reference():
    import importlib.util

    spec = importlib.util.spec_from_file_location("live_viewer", ROOT / "scripts" / "live_viewer.py")
    viewer = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(viewer)
    m = mujoco.MjModel.from_xml_path(str(ROOT / "models" / "slider.xml"))
    scn = mujoco.MjvScene(m, maxgeom=10)
    viewer.draw_markers(scn, 0.25, 0.75)
    assert scn.ngeom == 2 and scn.geoms[0].pos[0] == 0.75 and scn.geoms[1].pos[0] == 0.25
    scn.ngeom = 0
    viewer.draw_markers(scn, None, 0.5)  # before the first estimate: the reference only
    assert scn.ngeom == 1 and scn.geoms[0].pos[0] == 0.5
    cam = mujoco.MjvCamera()
    viewer.frame(cam)
    assert cam.type == mujoco.mjtCamera.mjCAMERA_FREE and cam.distance == viewer.DISTANCE_M


def test_the_viewer_examples_still_renders_the_cart_offscreen(tmp_path):
    from PIL import Image

    out = tmp_path / "still.png"
    env = {k: v for k, v in ENV.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")} | {"MUJOCO_GL": "egl"}
    argv = [sys.executable, str(ROOT / "scripts" / "live_viewer.py"), "--reference", "step", "--duration", "0.6"]
    done = subprocess.run([*argv, "--still", str(out)], env=env, capture_output=True, text=True, timeout=120)
    if "cannot render offscreen" in done.stdout:
        pytest.skip(f"no offscreen OpenGL (EGL) here: {done.stdout.strip()}")
    assert done.returncode == 0, done.stdout + done.stderr
    assert re.search(r"wrote .*: t = 0\.600 s, x = 0\.66\d+ m, x_hat = 0\.66\d+ m", done.stdout), done.stdout
    pixels = np.asarray(Image.open(out).convert("RGB")).reshape(-1, 3).astype(int)
    assert Image.open(out).size == (1280, 720)
    red = (pixels[:, 0] > 180) & (pixels[:, 1] < 80) & (pixels[:, 2] < 80)  # the estimate's bar
    orange = (pixels[:, 0] > 150) & (pixels[:, 1] > 70) & (pixels[:, 1] < 140) & (pixels[:, 2] < 60)  # the cart
    assert red.sum() > 500 and orange.sum() > 500
