"""Chains of carts: the linear model read from MuJoCo, the general estimator, flat-output tracking."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from analytic import zoh as exact_zoh

from accfb_mujoco.numerics.controller import PidController, PidGains
from accfb_mujoco.numerics.estimator import Estimate
from accfb_mujoco.numerics.flatness import FlatTracking, flat_output, place, rest_to_rest_polynomial
from accfb_mujoco.numerics.general_estimator import GeneralEstimator, GeneralEstimatorConfig, recommended_config
from accfb_mujoco.numerics.reference import ReferenceSample, RestToRest
from accfb_mujoco.numerics.statespace import (
    UnobservableError,
    check_observability,
    from_mechanical,
    zoh,
)
from accfb_mujoco.simulation.loop import simulate_trace
from accfb_mujoco.simulation.plant import ModelError, load_plant
from accfb_mujoco.simulation.scenario import Scenario
from accfb_mujoco.simulation.trace import PER_RUN as TRACE_ARRAYS
from accfb_mujoco.simulation.trace import summary

MODELS = Path(__file__).resolve().parents[1] / "models"
CHAINS = ("chain2.xml", "chain3.xml")


@pytest.mark.parametrize("name", CHAINS)
def test_linear_model_reproduces_mujoco_under_a_held_force(name):
    """The model read from the compiled MJCF follows MuJoCo's own trajectory to 5e-12 m over 3 s
    (measured 3.4e-13 m against SciPy's exponential)."""
    plant = load_plant(MODELS / name)
    Phi, Gamma = exact_zoh(plant.system.A, plant.system.B, plant.params.timestep)
    plant.reset()
    x = plant.params.initial_state
    worst = worst_y = 0.0
    u_prev = 0.0
    for k in range(3000):
        u = 0.8 if k < 1500 else -0.5  # a held force, changed once
        y, x_true = plant.sense()
        worst = max(worst, float(np.max(np.abs(x_true[0] - x))))
        worst_y = max(worst_y, float(np.max(np.abs(y[0] - plant.system.C @ x - plant.system.Dy * u_prev))))
        plant.step(u, 1)
        x, u_prev = Phi @ x + Gamma * u, u
    assert worst <= 5e-12
    assert worst_y <= 1e-11


def test_chain2_matrices_are_read_from_the_model():
    """M, K, D and b of chain2.xml, against the values its comments give."""
    p = load_plant(MODELS / "chain2.xml").params
    np.testing.assert_allclose(p.mass_matrix, np.diag([1.0, 0.5]), atol=1e-12)
    np.testing.assert_allclose(p.stiffness_matrix, [[6.0, -2.0], [-2.0, 2.0]], atol=1e-12)
    np.testing.assert_allclose(p.damping_matrix, [[2.3, -0.3], [-0.3, 0.3]], atol=1e-12)
    np.testing.assert_array_equal(p.input_gain, [1.0, 0.0])
    np.testing.assert_allclose(p.sensor_gain, [[0.0, 1.0]])
    np.testing.assert_array_equal(p.initial_state, [0.1, -0.05, -0.4, 0.2])


def _edit(name: str, old: str, new: str, tmp_path) -> Path:
    text = (MODELS / name).read_text()
    assert old in text
    out = tmp_path / "edited.xml"
    out.write_text(text.replace(old, new))
    return out


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ('stiffness="4" damping="2"/>', 'stiffness="0" damping="2"/>', "unobservable"),
        ('<motor name="force"', '<motor name="force2" joint="slide2"/>\n    <motor name="force"', "exactly one"),
        ('<accelerometer name="accel2" site="imu2"/>', "", "at least one accelerometer"),
        ('limited="false"/>\n      <!-- the mass', 'limited="true" range="-1 1"/>\n      <!-- the mass', "limits"),
        ('springlength="0"', 'springlength="0.2"', "springlength"),
        ('axis="1 0 0"', 'axis="0 0 1"', "horizontal"),
    ],
)
def test_the_plant_check_refuses_in_one_line(old, new, message, tmp_path):
    with pytest.raises(ModelError, match=message) as info:
        load_plant(_edit("chain2.xml", old, new, tmp_path))
    assert "\n" not in str(info.value)


def test_unobservable_direction_is_named():
    """No spring or damper to the wall: the carts' common position and velocity are invisible."""
    sys = from_mechanical(np.diag([1.0, 0.5]), np.zeros((2, 2)), [[2, -2], [-2, 2]], [1, 0], [[0, 1]])
    named = r"\[1 q1 position \+1 q2 position\] and \[1 q1 velocity \+1 q2 velocity\]$"
    with pytest.raises(UnobservableError, match=r"rank 2 < n = 4; no measurement sees " + named):
        check_observability(sys)


def test_nearly_unobservable_gets_a_warning():
    """A wall spring and damper 1e5 times weaker than the coupling: observable, with a warning figure."""
    weak = 1e-5
    sys = from_mechanical(np.diag([1.0, 0.5]), np.diag([weak, 0]), [[2 + weak, -2], [-2, 2]], [1, 0], [[0, 1]])
    obs = check_observability(sys)
    assert obs.rank == 4 and obs.relative_sigma_min < 1e-6
    assert obs.warning is not None and "nearly unobservable" in obs.warning and "8.5e+06 times" in obs.warning
    for name in CHAINS:  # the shipped chains are well observable
        assert load_plant(MODELS / name).observability.warning is None


def test_zoh_matches_the_closed_form_of_a_spring_damper():
    """Phi and Gamma of x'' = -4 x - 2 x' + u against the analytic solution (poles -1 +- i sqrt 3)."""
    A, B, h = np.array([[0.0, 1.0], [-4.0, -2.0]]), np.array([0.0, 1.0]), 0.3
    Phi, Gamma = zoh(A, B, h)
    w = np.sqrt(3.0)
    e, c, s = np.exp(-h), np.cos(w * h), np.sin(w * h)
    Phi_exact = e * np.array([[c + s / w, s / w], [-4 * s / w, c - s / w]])
    np.testing.assert_allclose(Phi, Phi_exact, rtol=0, atol=1e-15)
    # Gamma = A^-1 (Phi - I) B
    np.testing.assert_allclose(Gamma, np.linalg.solve(A, (Phi_exact - np.eye(2)) @ B), rtol=0, atol=1e-15)


def test_general_estimator_is_exact_on_a_noise_free_open_loop_with_two_accelerometers():
    """Three carts, accelerometers on carts 2 and 3, random held forces at 2 ms: exact to rounding."""
    M, Kc = np.diag([1.0, 0.7, 0.4]), np.array([[5.0, -2, 0], [-2, 3, -1], [0, -1, 1]])
    sys = from_mechanical(M, 0.1 * Kc, Kc, [0, 1, 0], [[0, 1, 0], [0, 0, 1]])
    h, runs = 2e-3, 3
    Phi, Gamma = exact_zoh(sys.A, sys.B, h)
    rng = np.random.default_rng(5)
    x = rng.normal(size=(runs, 6))
    cfg = GeneralEstimatorConfig(eps=0.3, t_max=1.2, windows=2)
    est = GeneralEstimator(sys, h, cfg, runs)
    u_prev, worst, first = np.zeros(runs), 0.0, None
    for k in range(1500):
        y = x @ sys.C.T + u_prev[:, None] * sys.Dy
        e = est.update(k * h, y, u_prev)
        if e is not None:
            first = k if first is None else first
            worst = max(worst, float(np.max(np.abs(e.state - x))))
        u = rng.normal(size=runs)
        x, u_prev = x @ Phi.T + u[:, None] * Gamma, u
    assert first == 150  # eps = 0.3 s
    assert worst <= 1e-9


def test_flat_tracking_on_the_slider_is_the_exact_law_of_eq13():
    """n = 2: the flat output is m x, the reference is the quintic, and the law is eq. (13), exact."""
    m, c, k = 1.5, 2.0, 4.0
    sys = from_mechanical(m, c, k, [1.0], [[1.0]])
    np.testing.assert_allclose(flat_output(sys.A, sys.B), [m, 0.0], atol=1e-12)
    track = FlatTracking(sys.A, sys.B, duration=1.0)
    pid = PidController(m, c, k, PidGains.from_poles(), "exact")
    t = np.linspace(-0.2, 1.6, 19)
    ref, quintic = track(t), RestToRest()(t)
    np.testing.assert_allclose(ref.x[:, 0], quintic.x, atol=1e-14)
    np.testing.assert_allclose(ref.x[:, 1], quintic.xdot, atol=5e-14)
    np.testing.assert_allclose(ref.q_int, quintic.x_int, atol=2e-15)
    np.testing.assert_allclose(ref.u, m * quintic.xddot + c * quintic.xdot + k * quintic.x, atol=5e-13)
    rng = np.random.default_rng(3)
    for j in range(t.size):
        x_hat, int_hat = rng.normal(size=(4, 2)), rng.normal(size=4)
        r = ReferenceSample(x=quintic.x[j], xdot=quintic.xdot[j], xddot=quintic.xddot[j], x_int=quintic.x_int[j])
        e = Estimate(
            x_int=int_hat,
            x=x_hat[:, 0],
            xdot=x_hat[:, 1],
            x0=int_hat,
            xdot0=int_hat,
            window_x0=int_hat,
            window_xdot0=int_hat,
            window_start=0.0,
        )
        expected = pid(r, e)
        np.testing.assert_allclose(
            track.control(ref.x[j], ref.u[j], ref.q_int[j], x_hat, int_hat), expected, rtol=0, atol=5e-12
        )


def test_rest_to_rest_polynomial_and_pole_placement():
    for n in (2, 4, 6):
        p = rest_to_rest_polynomial(n)
        assert p.degree() == 2 * n + 1 and p(0) == 0 and abs(p(1) - 1) < 1e-12
        d = p
        for _ in range(n):
            d = d.deriv()
            assert abs(d(0)) < 1e-12 and abs(d(1)) < 1e-9
    sys = load_plant(MODELS / "chain3.xml").system
    track = FlatTracking(sys.A, sys.B)
    Aa = np.zeros((7, 7))
    Aa[:6, :6], Aa[6, track.controlled_index] = sys.A, 1.0
    Ka = place(Aa, np.concatenate([sys.B, [0.0]]), [-5.0] * 7)
    closed = Aa - np.outer(np.concatenate([sys.B, [0.0]]), Ka)
    np.testing.assert_allclose(np.poly(closed), np.poly([-5.0] * 7), rtol=2e-13)
    end = track(np.array([2.0, 5.0]))
    np.testing.assert_allclose(end.x[:, :3], 1.0, atol=2e-14)  # every cart at rest at 1 m
    np.testing.assert_allclose(end.x[:, 3:], 0.0, atol=1e-14)


@pytest.fixture(scope="module", params=CHAINS)
def noise_free(request):
    plant = load_plant(MODELS / request.param)
    return request.param, simulate_trace(plant, Scenario.for_chain())


def test_noise_free_closed_loop_bounds(noise_free):
    """Chain2 and chain3, 1 kHz, 6 s: positions <= 5e-10 m, velocities <= 1e-9 m/s over t >= eps;
    the controlled (last) cart within 1e-3 m of 1 m at 6 s."""
    name, tr = noise_free
    s = summary(tr)
    eps = tr.config["estimator"]["eps"]
    assert abs(tr.t[np.argmax(tr.est_valid)] - eps) < 1e-9
    assert s["position_max_m"][0] <= 5e-10
    assert s["velocity_max_m_s"][0] <= 1e-9
    assert s["integral_max_m_s"][0] <= 2e-9
    assert abs(s["tracking_end_m"][0]) <= 1e-3
    assert tr.config["diverged_runs"] == 0


def test_eps_and_t_max_follow_the_conditioning_rule():
    """chain2: eps 1.05 s, t_max 4.2 s; chain3 (a cart further from the measurement) needs 2.7 s."""
    for name, eps in (("chain2.xml", 1.05), ("chain3.xml", 2.7)):
        cfg = recommended_config(load_plant(MODELS / name).system, 1e-3)
        assert abs(cfg.eps - eps) < 1e-9 and abs(cfg.t_max - 4 * eps) < 1e-9


def test_general_estimator_on_the_slider_is_exact():
    """The slider as a linear plant of order 2 through a chain's estimator and controller (the general
    estimator, flat-output tracking) in the one loop: noise-free error <= 1e-12 m."""
    from accfb_mujoco.simulation.controllers import flat_tracking
    from accfb_mujoco.simulation.estimators import make_chain_estimator

    slider = load_plant(MODELS / "slider.xml")
    sc = Scenario.for_chain(duration=3.0, move_duration=1.0)
    est = make_chain_estimator(slider, sc, 1)
    tr = simulate_trace(slider, sc, controller=flat_tracking(slider, sc), estimator=est)
    assert tr.config["controlled"] == 0 and tr.config["k_I"] == flat_tracking(slider, sc).track.k_I
    s = summary(tr)
    assert s["position_max_m"][0] <= 1e-12
    assert s["velocity_max_m_s"][0] <= 2e-12


def test_dropped_samples_are_predicted_and_the_estimate_stays_exact():
    """Noise-free, 5 % of samples dropped (NaN) after the first estimate: predicted through the model,
    so the estimate stays exact; drops are counted per run."""
    sys = load_plant(MODELS / "chain2.xml").system
    h, runs = 1e-3, 2
    Phi, Gamma = exact_zoh(sys.A, sys.B, h)
    rng = np.random.default_rng(11)
    x = np.tile([0.1, -0.05, -0.4, 0.2], (runs, 1))
    est = GeneralEstimator(sys, h, GeneralEstimatorConfig(eps=0.5, t_max=2.0), runs)
    u_prev, worst, dropped = np.zeros(runs), 0.0, np.zeros(runs, dtype=int)
    for k in range(2500):
        y = x @ sys.C.T + u_prev[:, None] * sys.Dy
        if k > 600:
            drop = rng.random(runs) < 0.05
            dropped += drop
            y[drop] = np.nan
        e = est.update(k * h, y, u_prev)
        if e is not None:
            worst = max(worst, float(np.max(np.abs(e.state - x))))
        u = np.sin(3 * k * h) * np.ones(runs)
        x, u_prev = x @ Phi.T + u[:, None] * Gamma, u
    np.testing.assert_array_equal(est.dropped, dropped)
    assert dropped.min() > 50
    assert worst <= 5e-11


@pytest.mark.parametrize("name", [*CHAINS, "slider.xml"])
def test_a_run_is_the_same_alone_or_in_a_batch(name):
    """Copies of a model stepped in one model (plant.replicate): run 2 of seeds 1-3 equals seed 3
    alone, bit for bit, on every model (with bias and dropped samples too)."""
    sc = Scenario.for_chain(
        duration=1.2, noise_snr_db=25.0, eps=0.5, t_max=2.0, accel_bias=0.1, drop_rate=0.01, error_bars=False
    )  # TRACE_ARRAYS hold no standard deviation: no error bars (their covariance)
    alone = simulate_trace(load_plant(MODELS / name), sc, seeds=[3])
    batch = simulate_trace(load_plant(MODELS / name, n_runs=3), sc, seeds=[1, 2, 3])
    np.testing.assert_array_equal(batch.config["noise_sigma"], alone.config["noise_sigma"])
    for name in TRACE_ARRAYS:
        np.testing.assert_array_equal(getattr(batch, name)[2], getattr(alone, name)[0], err_msg=name)  # bit for bit
    assert np.max(np.abs(batch.x[0] - batch.x[2])) > 1e-6  # different seeds, different runs


def test_accelerometer_bias_is_estimated_exactly_noise_free():
    """chain2 with a bias of 0.3 m/s^2 on its accelerometer: with bias=True, x and the bias are exact."""
    sys = load_plant(MODELS / "chain2.xml").system
    h, runs, beta = 1e-3, 2, np.array([[0.3], [-0.2]])
    Phi, Gamma = exact_zoh(sys.A, sys.B, h)
    x = np.tile([0.1, -0.05, -0.4, 0.2], (runs, 1))
    plain = GeneralEstimator(sys, h, GeneralEstimatorConfig(eps=1.0, t_max=3.0), runs)
    est = GeneralEstimator(sys, h, GeneralEstimatorConfig(eps=1.0, t_max=3.0, bias=True), runs)
    u_prev, worst, worst_bias, plain_err = np.zeros(runs), 0.0, 0.0, 0.0
    for k in range(4000):
        y = x @ sys.C.T + u_prev[:, None] * sys.Dy + beta
        e, p = est.update(k * h, y, u_prev), plain.update(k * h, y, u_prev)
        if e is not None:
            worst = max(worst, float(np.max(np.abs(e.state - x))))
            worst_bias = max(worst_bias, float(np.max(np.abs(e.bias - beta))))
            plain_err = max(plain_err, float(np.max(np.abs(p.x[:, :2] - x[:, :2]))))
        u = np.cos(2 * k * h) * np.ones(runs)
        x, u_prev = x @ Phi.T + u[:, None] * Gamma, u
    assert worst <= 5e-10 and worst_bias <= 1e-9
    assert plain_err > 1e-2  # without the bias states, a 0.3 m/s^2 bias is read as a displacement


def test_closed_loop_with_an_accelerometer_bias():
    """chain2, 0.2 m/s^2 bias, bias estimated: noise-free errors stay at rounding level, bias exact."""
    cfg = GeneralEstimatorConfig(eps=1.05, t_max=4.2, bias=True)
    tr = simulate_trace(
        load_plant(MODELS / "chain2.xml"),
        Scenario.for_chain(duration=3.0, eps=cfg.eps, t_max=cfg.t_max, windows=cfg.windows, accel_bias=0.2),
    )
    s = summary(tr)
    assert s["position_max_m"][0] <= 5e-10 and s["velocity_max_m_s"][0] <= 1e-10
    np.testing.assert_allclose(tr.est_bias[0, tr.est_valid], 0.2, rtol=0, atol=1e-9)


def test_one_noise_definition_on_every_model(tmp_path):
    """sigma per accelerometer is sigma_for_snr of its own noise-free samples: on the slider, the
    slider loop's sigma bit for bit; on a chain with two accelerometers, each at the requested SNR
    against its own signal."""
    from accfb_mujoco.numerics.noise import sigma_for_snr
    from accfb_mujoco.simulation import loop

    slider = load_plant(MODELS / "slider.xml")
    s = Scenario(noise_snr_db=25.0)
    clean = loop.clean_signal(slider, s)
    assert clean.shape == (2001, 1) and loop.noise_sigma(slider, s).shape == (1,)
    assert loop.noise_sigma(slider, s)[0] == sigma_for_snr(clean[:, 0], 25.0)
    no_bars = Scenario(noise_snr_db=25.0, error_bars=False)  # the configuration only is read
    assert loop.simulate_trace(slider, no_bars).config["noise_sigma"] == sigma_for_snr(clean[:, 0], 25.0)
    two = (
        (MODELS / "chain2.xml")
        .read_text()
        .replace(
            '<accelerometer name="accel2" site="imu2"/>',
            '<accelerometer name="accel1" site="cart1_site"/><accelerometer name="accel2" site="imu2"/>',
        )
    )
    path = tmp_path / "chain2_two_accelerometers.xml"
    path.write_text(two)
    chain = load_plant(path)
    assert chain.system.p == 2
    sc = Scenario.for_chain(duration=3.0, noise_snr_db=20.0)
    clean = loop.clean_signal(chain, sc)
    sigma = loop.noise_sigma(chain, sc)
    assert clean.shape == (loop.samples(chain, sc), chain.system.p) and sigma.shape == (chain.system.p,)
    for j in range(chain.system.p):
        assert 20 * np.log10(np.sqrt(np.mean(clean[:, j] ** 2)) / sigma[j]) == pytest.approx(20.0, abs=1e-12)
    assert abs(np.log10(sigma[0] / sigma[1])) > 0.05  # two signals of different power, two levels


def test_one_scenario_for_every_model():
    """A chain runs on the slider's Scenario: its defaults from for_chain, settings it does not honour refused."""
    from accfb_mujoco.simulation.estimators import estimator_config
    from accfb_mujoco.simulation.loop import samples
    from accfb_mujoco.simulation.scenario import CHAIN_DURATION, SettingError

    plant = load_plant(MODELS / "chain2.xml")
    sc = Scenario.for_chain()
    assert sc.duration == CHAIN_DURATION and sc.equations == "general" and sc.eps is None is sc.t_max
    assert estimator_config(plant, sc) == recommended_config(plant.system, plant.params.timestep)
    assert estimator_config(plant, Scenario.for_chain(accel_bias=0.1)).bias
    assert samples(plant, Scenario.for_chain(duration=1.0, control_period=0.002)) == 501
    with pytest.raises(SettingError, match="together"):
        Scenario(eps=None, t_max=None)  # the slider's equation sets need their windows
    for field, value in (("law", "paper"), ("identify", True), ("equations", "integral"), ("poles", (-5, -4, -5))):
        settings = {field: value} | ({"eps": 1.0, "t_max": 4.0} if field == "equations" else {})
        with pytest.raises(SettingError) as info:  # by the Scenario itself, or by the chain's loop
            simulate_trace(plant, Scenario.for_chain(**settings))
        assert info.value.field == field


def test_the_former_chain_loop_names_are_aliases_of_the_one_loop():
    """chain_loop.run_chain (named by docs before the one loop) is simulate_trace, bit for bit."""
    from accfb_mujoco.simulation import chain_loop

    sc = Scenario.for_chain(duration=1.2, noise_snr_db=25.0, eps=0.5, t_max=2.0)
    old = chain_loop.run_chain(load_plant(MODELS / "chain2.xml", n_runs=2), sc, seeds=[1, 2])
    new = simulate_trace(load_plant(MODELS / "chain2.xml", n_runs=2), sc, [1, 2])
    for name in TRACE_ARRAYS:
        np.testing.assert_array_equal(getattr(old, name), getattr(new, name), err_msg=name)
    assert chain_loop.summary is summary
