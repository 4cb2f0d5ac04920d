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
        x[k] = plant.sense()[1][0, 0]
        if k < n:
            plant.step(u[k], 1)
    assert np.max(np.abs(x - exact[:, 1])) <= 5e-13


def test_accelerometer_reads_the_acceleration_with_the_held_force():
    plant = load_plant()
    p = plant.params
    plant.reset(p.x0, p.xdot0)
    plant.step(3.0, 5)  # hold 3 N for five steps; sense before the next command
    y, x, xdot = plant.read()
    assert y == pytest.approx(p.b * x + p.a * xdot + 3.0 / p.mass, abs=1e-12)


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
    single, batch = load_plant(), load_plant(n_runs=7)
    assert batch.n_runs == 7 and batch.params == single.params
    u = np.random.default_rng(1).uniform(-5, 5, (200, 7))
    single_x = []
    for j in (0, 6):
        single.reset(0.1, -0.4)
        xs = []
        for k in range(200):
            xs.append(single.sense()[1][0, 0])
            single.step(u[k, j], 1)
        single_x.append(xs)
    batch.reset(0.1, -0.4)
    for k in range(200):
        x = batch.sense()[1][:, 0]
        assert x[0] == single_x[0][k] and x[6] == single_x[1][k]
        batch.step(u[k], 1)


@pytest.mark.parametrize("n_runs", [1, 3])
def test_a_step_after_sense_is_mj_step_bit_for_bit(n_runs):
    """sense() then step() skips the stages sense computed: the same trajectory as mj_forward + mj_step."""
    import mujoco

    fast, plain = load_plant(n_runs=n_runs), load_plant(n_runs=n_runs)
    u = np.random.default_rng(2).uniform(-5, 5, (100, n_runs))
    for p in (fast, plain):
        p.reset(0.1, -0.4)
    for k in range(100):
        y, x, xdot = (np.atleast_1d(v) for v in fast.read())
        mujoco.mj_forward(plain.model, plain.data)
        assert np.array_equal(x, plain.data.qpos) and np.array_equal(xdot, plain.data.qvel)
        fast.step(u[k] if n_runs > 1 else float(u[k, 0]), 1 + k % 2)
        plain.data.ctrl[:] = u[k]
        mujoco.mj_step(plain.model, plain.data, nstep=1 + k % 2)
        for name in ("qpos", "qvel", "qacc", "time"):
            assert np.array_equal(getattr(fast.data, name), getattr(plain.data, name)), name


@pytest.mark.parametrize("model", ["slider.xml", "chain2.xml"])
def test_the_one_run_fast_path_is_the_generic_path_bit_for_bit(model):
    """One run of one cart reads and steps through closures on plain floats: the same bits as
    sense() and the array step; a chain has only the generic path, and the slider is its one-cart case."""
    path = default_model_path().parent / model
    fast, generic = load_plant(path), load_plant(path)
    u = np.random.default_rng(3).uniform(-5, 5, 300)
    fast.reset()
    generic.reset()
    for k in range(300):
        y, state = generic.sense()
        if fast.n_carts == 1:
            assert fast.read() == (y[0, 0], state[0, 0], state[0, 1])  # floats, ==
            fast.step(float(u[k]), 1 + k % 3)
        else:
            with pytest.raises(ValueError, match="use sense"):
                fast.read()
            y_fast, state_fast = fast.sense()
            assert np.array_equal(y_fast, y) and np.array_equal(state_fast, state)
            fast.step(np.array([u[k]]), 1 + k % 3)
        generic.step(np.array([u[k]]), 1 + k % 3)
        for name in ("qpos", "qvel", "qacc", "ctrl", "time"):
            assert np.array_equal(getattr(fast.data, name), getattr(generic.data, name)), name


@pytest.mark.parametrize("model", [None, "chain2.xml"])
def test_a_command_compiles_its_model_file_once(tmp_path, monkeypatch, capsys, model):
    """accfb-sim reads its model in several places (option checks, the noise-free run, the run): one compile."""
    import mujoco

    from accfb_mujoco.cli import sim as sim_cli
    from accfb_mujoco.simulation import plant as plant_module

    path = str(default_model_path() if model is None else default_model_path().parent / model)
    compiled = []
    real = mujoco.MjModel.from_xml_path
    monkeypatch.setattr(plant_module, "_COMPILED", {})
    monkeypatch.setattr(mujoco.MjModel, "from_xml_path", lambda p, *a: compiled.append(p) or real(p, *a))
    argv = ["--model", path, "--noise-snr", "25", "--duration", "2.5", "--out", str(tmp_path / "x.rrd")]
    assert sim_cli.main(argv) == 0
    assert compiled.count(path) == 1, compiled


def test_a_model_file_is_checked_and_read_once_while_unchanged(tmp_path, monkeypatch):
    """Loads of an unchanged file, and a batch's model of copies, share one reading of the single model; a
    changed file is read again, and a model the caller compiled (which it may edit) at every construction."""
    import mujoco

    from accfb_mujoco.simulation import plant as plant_module

    reads = []
    real = plant_module._read
    monkeypatch.setattr(plant_module, "_COMPILED", {})
    monkeypatch.setattr(plant_module, "_READINGS", {})
    monkeypatch.setattr(plant_module, "_read", lambda m, path: reads.append(path) or real(m, path))
    path = tmp_path / "m.xml"
    path.write_text(default_model_path().read_text())
    first, again, batch = load_plant(path), load_plant(path), load_plant(path, n_runs=3)
    assert reads == [str(path)]
    assert again.params is first.params and batch.params is first.params and batch.n_runs == 3
    text = path.read_text().replace('mass="1"', 'mass="2.5"', 1)  # another size: another version
    assert text != path.read_text()
    path.write_text(text)
    changed = load_plant(path)
    assert reads == [str(path)] * 2 and changed.params.mass == 2.5
    m = mujoco.MjModel.from_xml_path(str(path))
    plant_module.Plant(m, "mine")
    m.dof_damping[0] = 3.0
    assert plant_module.Plant(m, "mine").params.damping == 3.0 and len(reads) == 4
