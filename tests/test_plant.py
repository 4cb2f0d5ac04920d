"""The MuJoCo plant: parameters from the MJCF file, fidelity to the exact ZOH solution, bad models."""

import xml.etree.ElementTree as ET

import numpy as np
import pytest
from analytic import zoh_samples

from accfb_mujoco.simulation.plant import ModelError, default_model_path, load_plant


def test_parameters_come_from_the_model_file():
    root = ET.parse(default_model_path()).getroot()
    joint = root.find(".//default/default/joint")
    key = root.find(".//keyframe/key[@name='initial']")
    p = load_plant().params
    assert p.mass == float(root.find(".//inertial").get("mass"))
    assert p.stiffness == float(joint.get("stiffness"))
    assert p.damping == float(joint.get("damping"))
    assert p.timestep == float(root.find("option").get("timestep"))
    assert (p.x0, p.xdot0) == (float(key.get("qpos")), float(key.get("qvel")))
    assert p.integrator == "RK4"


def test_trajectory_follows_the_exact_zoh_solution():
    """2 s of a seeded random piecewise-constant force: worst position error <= 5e-13 m (measured 2.6e-14 m)."""
    plant = load_plant()
    p = plant.params
    n = round(2.0 / p.timestep)
    u = np.random.default_rng(42).uniform(-10, 10, n)
    exact = zoh_samples(p.a, p.b, p.timestep, u / p.mass, p.x0, p.xdot0)
    plant.reset(p.x0, p.xdot0)
    x = np.empty(n + 1)
    for k in range(n + 1):
        x[k] = plant.sense()[1][0]
        if k < n:
            plant.step(u[k], 1)
    assert np.max(np.abs(x - exact[:, 1])) <= 5e-13


def test_accelerometer_reads_the_acceleration_with_the_held_force():
    plant = load_plant()
    p = plant.params
    plant.reset(p.x0, p.xdot0)
    plant.step(3.0, 5)  # hold 3 N for five steps; sense before the next command
    y, x, xdot = plant.sense()
    assert y[0] == pytest.approx(p.b * x[0] + p.a * xdot[0] + 3.0 / p.mass, abs=1e-12)


GOOD = open(default_model_path()).read()


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda s: s.replace('<accelerometer name="accel" site="imu"/>', ""), "accelerometer"),
        (
            lambda s: s.replace(
                '<motor name="force" joint="slide" gear="1" ctrllimited="false" forcelimited="false"/>', ""
            ).replace(' ctrl="0"', ""),
            "motor",
        ),
        (lambda s: s.replace('stiffness="4"', 'stiffness="0"'), "unobservable"),
        (lambda s: s.replace('ctrllimited="false"', 'ctrllimited="true" ctrlrange="-1 1"'), "limit"),
        (lambda s: s.replace('<key name="initial"', '<key name="other"'), "keyframe"),
        (lambda s: s.replace("<mujoco", "<mujocoo", 1), "cannot compile"),
    ],
    ids=["no-accelerometer", "no-motor", "no-spring", "limited-motor", "no-keyframe", "not-mjcf"],
)
def test_bad_models_are_refused_with_a_clear_message(tmp_path, edit, message):
    path = tmp_path / "bad.xml"
    text = edit(GOOD)
    assert text != GOOD
    path.write_text(text)
    with pytest.raises(ModelError, match=message):
        load_plant(path)


def test_missing_model_file(tmp_path):
    with pytest.raises(ModelError, match="not found"):
        load_plant(tmp_path / "nope.xml")


def test_replicated_sliders_step_exactly_like_one():
    """N copies generated with MjSpec from the same file: each follows the single model bit for bit."""
    single, batch = load_plant(), load_plant(n_sliders=7)
    assert batch.n_sliders == 7 and batch.params == single.params
    u = np.random.default_rng(1).uniform(-5, 5, (200, 7))
    single_x = []
    for j in (0, 6):
        single.reset(0.1, -0.4)
        xs = []
        for k in range(200):
            xs.append(single.sense()[1][0])
            single.step(u[k, j], 1)
        single_x.append(xs)
    batch.reset(0.1, -0.4)
    for k in range(200):
        x = batch.sense()[1]
        assert x[0] == single_x[0][k] and x[6] == single_x[1][k]
        batch.step(u[k], 1)


@pytest.mark.parametrize("n_sliders", [1, 3])
def test_a_step_after_sense_is_mj_step_bit_for_bit(n_sliders):
    """sense() then step() skips the stages sense computed: the same trajectory as mj_forward + mj_step."""
    import mujoco

    fast, plain = load_plant(n_sliders=n_sliders), load_plant(n_sliders=n_sliders)
    u = np.random.default_rng(2).uniform(-5, 5, (100, n_sliders))
    for p in (fast, plain):
        p.reset(0.1, -0.4)
    for k in range(100):
        y, x, xdot = fast.sense()
        mujoco.mj_forward(plain.model, plain.data)
        assert np.array_equal(x, plain.data.qpos) and np.array_equal(xdot, plain.data.qvel)
        fast.step(u[k] if n_sliders > 1 else float(u[k, 0]), 1 + k % 2)
        plain.data.ctrl[:] = u[k]
        mujoco.mj_step(plain.model, plain.data, nstep=1 + k % 2)
        for name in ("qpos", "qvel", "qacc", "time"):
            assert np.array_equal(getattr(fast.data, name), getattr(plain.data, name)), name
