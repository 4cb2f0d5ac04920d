"""The live core: one sample at a time, it gives the offline loop's estimates and forces, bit for bit."""

import math

import mujoco
import numpy as np
import pytest

from accfb_mujoco.numerics import api
from accfb_mujoco.numerics.live import MAX_FORCE, LiveController
from accfb_mujoco.simulation import chain_loop, loop
from accfb_mujoco.simulation.live import live_controller
from accfb_mujoco.simulation.plant import load_plant
from accfb_mujoco.simulation.scenario import Scenario, SettingError

SLIDER_FIELDS = ("x", "xdot", "x_int", "x0", "xdot0", "window_x0", "window_xdot0")

SLIDER_SCENARIOS = {
    "integral": Scenario(),
    "noise and drops": Scenario(noise_snr_db=25.0, drop_rate=0.05, seed=3),
    "paper, one window": Scenario(equations="paper", windows=1),
    "bias": Scenario(equations="integral-bias", accel_bias=0.2, noise_snr_db=30.0, seed=2),
    "trapezoid, exact law off": Scenario(quadrature="trapezoid", law="paper"),
    "general": Scenario(equations="general"),
    "identify": Scenario(identify=True, duration=3.0, probe_rms=0.05, prior_mass=1.3),
    "periodic, 2 ms": Scenario(reference="periodic", duration=3.0, control_period=0.002),
}


def feed(live: LiveController, tr, run: int = 0):
    """Feed the trace's own samples of run ``run`` to ``live``; the forces it returned and its estimates."""
    forces, estimates = [], []
    for k, t in enumerate(tr.t):
        y = tr.y_meas[run, k, 0] if tr.y_meas.shape[2] == 1 else tr.y_meas[run, k]
        forces.append(live.step(t, y))
        estimates.append(live.estimate)
    return np.array(forces), estimates


@pytest.mark.parametrize("name", SLIDER_SCENARIOS)
def test_the_slider_core_fed_the_loops_samples_gives_its_estimates_and_forces_bit_for_bit(name):
    sc = SLIDER_SCENARIOS[name]
    plant = load_plant()
    tr = loop.simulate_trace(plant, sc, [sc.seed])
    live = live_controller(plant, sc)
    forces, estimates = feed(live, tr)
    assert (forces == tr.u[0]).all()
    valid = np.array([e is not None for e in estimates])
    assert (valid == tr.est_valid).all()
    for field in SLIDER_FIELDS:
        got = np.array([getattr(e, field)[0] for e in estimates if e is not None])
        assert (got == getattr(tr, f"est_{field}")[0, valid, 0]).all(), field
    starts = np.array([e.window_start for e in estimates if e is not None])
    assert (starts == tr.est_window_start[0, valid]).all()
    if sc.accel_bias:
        assert (np.array([e.bias[0] for e in estimates if e is not None]) == tr.est_bias[0, valid, 0]).all()
    if sc.identify:
        assert live.identification is not None
        assert live.identification.mass[0] == tr.id_mass[0, -1]
    else:
        assert live.identification is None
    assert live.k == tr.t.size and live.t == tr.t[-1] and live.force == forces[-1] == live.command


CHAIN_SCENARIOS = {
    "noise-free": Scenario.for_chain(),
    # the core gives no standard deviation: the offline run without error bars (their covariance, 0.5 s of CPU)
    "noise, drops, bias": Scenario.for_chain(
        noise_snr_db=30.0, drop_rate=0.02, accel_bias=0.1, seed=5, error_bars=False
    ),
}


@pytest.mark.parametrize("name", CHAIN_SCENARIOS)
def test_the_chain_core_fed_the_loops_samples_gives_its_estimates_and_forces_bit_for_bit(name):
    sc = CHAIN_SCENARIOS[name]
    plant = load_plant("models/chain2.xml")
    tr = chain_loop.run_chain(plant, sc)
    live = live_controller(plant, sc)
    forces, estimates = feed(live, tr)
    assert (forces == tr.u[0]).all()
    valid = np.array([e is not None for e in estimates])
    assert (valid == tr.est_valid).all()
    for field in ("x", "xdot", "x_int", "x0", "xdot0", "window_x0", "window_xdot0"):  # the slider's names, per cart
        got = np.array([getattr(e, field)[0] for e in estimates if e is not None])
        want = getattr(tr, f"est_{field}")[0, valid]
        assert (got == want).all(), field
    if sc.accel_bias:
        assert (np.array([e.bias[0] for e in estimates if e is not None]) == tr.est_bias[0, valid]).all()


def test_the_core_takes_irregular_times_as_the_offline_estimate_of_its_own_log():
    """Irregular sample times on the slider, closed through the exact ZOH solution in numpy: the
    estimates are the offline estimate() of the log (t, y, the forces returned), and the state's."""
    plant = load_plant()
    p = plant.params
    sc = Scenario(duration=2.0)
    live = live_controller(plant, sc)
    rng = np.random.default_rng(7)
    t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.5e-3, 1.5e-3, 1800))])
    A = np.array([[0.0, 1.0], [p.b, p.a]])
    state, u, ys, us, xs = np.array([p.x0, p.xdot0]), 0.0, [], [], []
    for k, tk in enumerate(t):
        if k:  # the exact solution over [t_(k-1), t_k] with u held: the free part and the forced part
            h = tk - t[k - 1]
            w, V = np.linalg.eig(A)
            Phi = (V @ np.diag(np.exp(w * h)) @ np.linalg.inv(V)).real
            state = Phi @ state + np.linalg.solve(A, Phi - np.eye(2)) @ np.array([0.0, u / p.mass])
        y = float(A[1] @ state + u / p.mass)
        u = live.step(tk, y)
        ys.append(y), us.append(u), xs.append(state[0])
    e = live.estimate
    plant_mck = {"mass": p.mass, "damping": p.damping, "stiffness": p.stiffness}
    offline = api.estimate(t, ys, us, **plant_mck, config=sc.estimator_config())
    # the same estimator on the same rows; the whole-array call forms v = u/m on arrays (1 ulp apart)
    assert abs(e.x[0] - offline["x"][-1]) <= 1e-12 and abs(e.x_int[0] - offline["x_int"][-1]) <= 1e-12
    assert abs(e.x[0] - xs[-1]) < 1e-9


def test_the_core_refuses_times_that_do_not_increase_and_the_wrong_number_of_samples():
    live = live_controller(load_plant(), Scenario())
    live.step(0.0, 0.0)
    for bad in (0.0, -1e-3, math.nan, math.inf):
        with pytest.raises(ValueError, match="sample time"):
            live.step(bad, 0.0)
    with pytest.raises(ValueError, match="expected 1 accelerometer sample"):
        live.step(1e-3, [0.0, 0.0])
    chain = live_controller(load_plant("models/chain2.xml"), Scenario.for_chain())
    with pytest.raises(ValueError, match="expected 1 accelerometer sample"):
        chain.step(0.0, [0.0, 0.0])


def test_a_dropped_sample_is_nan_and_the_first_force_is_the_feed_forward():
    plant = load_plant()
    live = live_controller(plant, Scenario())
    u0 = live.step(0.0, 0.0)
    assert u0 == 0.0  # the reference starts at rest at x* = 0: u*(0) = 0
    u1 = live.step(1e-3, math.nan)
    assert math.isfinite(u1) and live.estimate is None


def test_a_diverging_force_is_held_at_zero_and_commanded_as_nan_from_then_on():
    class Estimator:  # the loop's protocol: no estimate; records the held force it is given
        held = []

        def step(self, t, y, u):
            self.held.append(u)

    class Controller:
        forces = iter([1.0, 2e10, 3.0])

        def plan(self, t, n_runs):
            return {}, [None]

        def force(self, ref, est):
            return next(self.forces)

    est = Estimator()
    live = LiveController(est, Controller(), 1, True)
    assert live.step(0.0, 0.0) == 1.0 and not live.diverged
    assert live.step(1.0, 0.0) == 0.0 and live.diverged and math.isnan(live.command)
    assert live.step(2.0, 0.0) == 0.0 and math.isnan(live.command)
    assert est.held == [0.0, 1.0, 0.0]  # each sample paired with the force held before it
    assert MAX_FORCE == mujoco.mjMAXVAL


def test_the_factory_refuses_what_a_run_would():
    with pytest.raises(SettingError, match="general"):
        live_controller(load_plant("models/chain2.xml"), Scenario())
    with pytest.raises(SettingError, match="eps"):
        live_controller(load_plant(), Scenario(eps=1e-4, control_period=0.002))


@pytest.mark.parametrize("model", ["models/slider.xml", "models/chain2.xml"])
def test_the_core_carries_the_standard_deviation_the_offline_estimator_gives(model):
    """With the sensor's sigma stated (Scenario.noise_std) the live core's std is the estimator's own:
    the same samples through the same estimator offline (built by the same factory) give the same numbers."""
    from dataclasses import replace

    from accfb_mujoco.simulation.estimators import make_estimator
    from accfb_mujoco.simulation.scenario import Scenario as Sc

    plant = load_plant(model)
    sc = Sc(duration=2.0, noise_std=0.05) if plant.scalar else replace(Sc.for_chain(), duration=2.5, noise_std=0.05)
    tr = loop.simulate_trace(plant, sc, [3])
    live = live_controller(plant, sc)
    assert live_controller(plant, replace(sc, noise_std=None)).std is None
    offline = make_estimator(plant, sc, 1, sc.noise_std).estimator
    last = None
    for k in range(tr.t.size):
        y = tr.y_meas[0, k]
        live.step(float(tr.t[k]), y if plant.scalar else y[None])
        if live.estimate is not None:
            last = live.std
    assert last is not None and np.isfinite(last.x).all() and (last.x > 0).all()
    held = np.concatenate([[0.0], tr.u[0, :-1]])
    for k in range(tr.t.size):
        y = tr.y_meas[0, k]
        offline.update(
            float(tr.t[k]), np.atleast_2d(y) if not plant.scalar else np.atleast_1d(y), np.atleast_1d(held[k])
        )
    np.testing.assert_allclose(np.asarray(offline.std.x).reshape(-1), np.asarray(last.x).reshape(-1), rtol=1e-12)
