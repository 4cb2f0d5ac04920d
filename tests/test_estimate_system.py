"""``estimate(..., system=...)``: the general estimator over whole arrays, on chains, against an outside simulation."""

import numpy as np
import pytest
from analytic import expm

from accfb_mujoco import EstimationResult, GeneralEstimatorConfig, LinearSystem, estimate, from_mechanical
from accfb_mujoco.model_files import model_file
from accfb_mujoco.numerics.api import estimate_system
from accfb_mujoco.numerics.general_estimator import GeneralEstimator, recommended_config
from accfb_mujoco.simulation.plant import load_plant

H = 1e-3
# Noise-free max |error| of every field (m, m/s, m*s): measured 7e-14 to 3.1e-12 on chain2 and chain3,
# with 5 % dropped samples the same (to 3.0e-12); with a bias state up to 1.3e-10, the bias itself 2.7e-11 m/s^2.
EXACT = 3e-11
EXACT_BIAS = 1e-9


@pytest.fixture(scope="module", params=["chain2", "chain3"])
def chain(request):
    plant = load_plant(model_file(request.param))
    return request.param, plant.system, plant.params


def zoh_chain(sys: LinearSystem, t: np.ndarray, force: np.ndarray, x0: np.ndarray, bias: float = 0.0):
    """Exact samples of x' = A x + B u, y = C x + D_y u under a zero-order hold, independent of the package.

    SciPy's exponential of the state augmented with the position integrals and the held force;
    ``force[j]`` acts on [t_j, t_(j+1)). Returns (acceleration (n, p) read at each t_j under
    force[j - 1], zero at t_0; the state [q; qdot] (n, 2c); the position integrals (n, c)).
    """
    n, c = sys.n, sys.c
    A = np.zeros((n + c + 1, n + c + 1))
    A[:n, :n], A[:n, -1] = sys.A, sys.B
    A[n : n + c, :c] = np.eye(c)
    s = np.concatenate([x0, np.zeros(c + 1)])
    states = np.empty((t.size, n + c))
    states[0] = s[:-1]
    steps: dict[float, np.ndarray] = {}  # one exponential per distinct step
    for j in range(t.size - 1):
        s[-1] = force[j]
        dt = float(t[j + 1] - t[j])
        if dt not in steps:
            steps[dt] = expm(A * dt)
        s = steps[dt] @ s
        states[j + 1] = s[:-1]
    held = np.concatenate([[0.0], force[:-1]])
    acceleration = states[:, :n] @ sys.C.T + held[:, None] * sys.Dy + bias
    return acceleration, states[:, :n], states[:, n:]


def force_of(t, phase=0.0):
    return 0.5 * np.sin(2.1 * t + phase) + 0.3 * (t > 0.7)


def run_of(sys, params, duration, phase=0.0, bias=0.0):
    t = np.arange(int(round(duration / H)) + 1) * H  # exactly k h: one step, one exponential
    u = force_of(t, phase)
    acc, x, q_int = zoh_chain(sys, t, u, params.initial_state, bias)
    return t, u, acc, x, q_int


def worst(result, x, q_int):
    """max |error| of every field over the samples with an estimate."""
    c = x.shape[-1] // 2
    v = result.valid
    return {
        "x": np.abs(result.x - x[..., :c])[v].max(),
        "xdot": np.abs(result.xdot - x[..., c:])[v].max(),
        "x_int": np.abs(result.x_int - q_int)[v].max(),
        "x0": np.abs(result.x0 - x[..., :1, :c])[v].max(),
        "xdot0": np.abs(result.xdot0 - x[..., :1, c:])[v].max(),
    }


def test_exact_on_chains(chain):
    name, sys, params = chain
    cfg = recommended_config(sys, H)
    t, u, acc, x, q_int = run_of(sys, params, cfg.eps + 1.5)
    result = estimate(t, acc, u, system=sys, std=False)
    assert isinstance(result, EstimationResult) and result.joints is not None  # one result class, a cart axis
    assert result.config == cfg  # the default: chosen by conditioning at the log's period
    c = sys.c
    assert result.x.shape == result.xdot.shape == result.x_int.shape == (t.size, c)
    assert result.x0.shape == result.xdot0.shape == (t.size, c)
    assert result.bias is None and result.dropped.shape == (t.size, sys.p) and not result.dropped.any()
    assert result.joints == params.joint_names and result.sensors == params.sensor_names
    # no estimate before eps, one at every sample from then on
    assert np.isnan(result.x[t < cfg.eps - H / 2]).all()
    assert np.isfinite(result.x[t >= cfg.eps + H / 2]).all()
    for field, err in worst(result, x, q_int).items():
        assert err < EXACT, (name, field, err)


def test_the_same_as_the_streaming_estimator(chain):
    """One run over whole arrays is the streaming estimator's update, fed as the pairing says, bit for bit."""
    _, sys, params = chain
    cfg = GeneralEstimatorConfig(eps=0.3, t_max=1.2, windows=2)
    t, u, acc, _, _ = run_of(sys, params, 1.5)
    result = estimate(t, acc, u, system=sys, config=cfg, std=False)
    est = GeneralEstimator(sys, H, cfg)
    c = sys.c
    for k in range(t.size):
        e = est.update(t[k], acc[k], u[k - 1] if k else 0.0)
        if e is None:
            assert np.isnan(result.x[k]).all()
            continue
        assert (result.x[k] == e.x[0, :c]).all() and (result.xdot[k] == e.xdot[0]).all()
        assert (result.x_int[k] == e.x_int[0]).all() and (result.xdot0[k] == e.xdot0[0]).all()


def test_runs_at_once_and_result_shapes(chain):
    _, sys, params = chain
    cfg = GeneralEstimatorConfig(eps=0.3, t_max=1.2, windows=2)
    runs = [run_of(sys, params, 1.0, phase) for phase in (0.0, 1.0, 2.0)]
    t = runs[0][0]
    u = np.stack([r[1] for r in runs])
    acc = np.stack([r[2] for r in runs])
    both = estimate(t, acc, u, system=sys, config=cfg, std=False)
    assert both.x.shape == (3, t.size, sys.c) and both.t.shape == (3, t.size) and both.valid.shape == (3, t.size)
    for r, (_, u_r, acc_r, _, _) in enumerate(runs):
        alone = estimate(t, acc_r, u_r, system=sys, config=cfg, std=False)
        for name in ("x", "xdot", "x_int", "x0", "xdot0"):  # measured 0 to 1e-17 apart
            np.testing.assert_allclose(both[name][r], alone[name], rtol=0, atol=1e-14)
    # per-run clocks: each run its own estimator
    t2 = np.stack([t, t + 5.0, t])
    shifted = estimate(t2, acc, u, system=sys, config=cfg, std=False)
    np.testing.assert_allclose(shifted.x, both.x, rtol=0, atol=1e-12)
    assert all(not a.flags.writeable for a in (both.x, both.xdot, both.x_int, both.x0, both.xdot0, both.t))


def test_estimate_and_estimate_system_are_one_call():
    sys = load_plant(model_file("chain2")).system
    cfg = GeneralEstimatorConfig(eps=0.2, t_max=0.8, windows=1)
    t = np.arange(600) * H
    acc, u = np.cos(3 * t)[:, None], np.sin(5 * t)
    a = estimate(t, acc, u, system=sys, config=cfg)
    b = estimate_system(t, acc, u, system=sys, config=cfg)
    for name in ("x", "xdot", "x_int", "x0", "xdot0"):
        assert np.array_equal(a[name], b[name], equal_nan=True)


def test_dropped_rows_are_predicted(chain):
    """Dropped samples (NaN rows), before and after the first estimate, cost no exactness."""
    name, sys, params = chain
    cfg = recommended_config(sys, H)
    t, u, acc, x, q_int = run_of(sys, params, cfg.eps + 1.0)
    acc = acc.copy()
    drops = np.random.default_rng(7).random(t.size) < 0.05
    drops[0] = False
    drops[[1, 2]] = True  # the second and third samples too
    acc[drops] = np.nan
    result = estimate(t, acc, u, system=sys, std=False)
    assert (result.dropped[:, 0] == drops).all()
    for field, err in worst(result, x, q_int).items():
        assert err < EXACT, (name, field, err)


def test_bias_per_accelerometer(chain):
    name, sys, params = chain
    cfg = recommended_config(sys, H, bias=True)
    t, u, acc, x, q_int = run_of(sys, params, cfg.eps + 1.0, bias=0.2)
    result = estimate(t, acc, u, system=sys, config=cfg)
    assert result.bias.shape == (t.size, sys.p)
    v = result.valid
    assert np.abs(result.bias[v] - 0.2).max() < EXACT_BIAS / 3
    assert max(worst(result, x, q_int).values()) < EXACT_BIAS
    names = list(result.columns())
    sensor = params.sensor_names[0]
    assert names[names.index(f"bias:{sensor}") - 1].startswith("xdot0:")  # after the estimates, before the std
    assert names[-1 - sys.c] == f"bias_std:{sensor}"  # the last std before cov_x_xdot per cart


def test_columns_are_named_per_joint():
    sys = from_mechanical(
        np.eye(2),
        np.zeros((2, 2)),
        [[3.0, -1.0], [-1.0, 1.0]],
        [1, 0],
        [[1, 0], [0, 1]],
        joint_names=["a", "b"],
        output_names=["ya", "yb"],
    )
    t = np.arange(400) * H
    result = estimate(
        t,
        np.zeros((t.size, 2)),
        np.zeros(t.size),
        system=sys,
        config=GeneralEstimatorConfig(eps=0.1, t_max=0.3, windows=1),
    )
    fields = ("x_int", "x", "xdot", "x0", "xdot0")
    names = [f"{f}:{j}" for f in (*fields, *(f"{f}_std" for f in fields), "cov_x_xdot") for j in "ab"]
    assert list(result.columns()) == ["t", *names]
    off = estimate(
        t,
        np.zeros((t.size, 2)),
        np.zeros(t.size),
        system=sys,
        config=GeneralEstimatorConfig(eps=0.1, t_max=0.3, windows=1),
        std=False,
    )
    assert list(off.columns()) == ["t", *names[:10]]
    assert result.columns()["x:b"] is not None and result["xdot0"].shape == (t.size, 2)
    with pytest.raises(KeyError):
        result["bias"]


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda t, a, u: (t, a[:, 0], u), r"acceleration must have shape \(n_samples, 1\)"),
        (lambda t, a, u: (t, np.concatenate([a, a], axis=1), u), r"acceleration must have shape \(n_samples, 1\)"),
        (lambda t, a, u: (t, a[:-1], u), "the same n_samples"),
        (lambda t, a, u: (t, a, np.where(np.arange(u.size) == 17, np.nan, u)), r"force\[17\]: the force must be"),
        (lambda t, a, u: (t, np.where(np.arange(t.size)[:, None] == 0, np.nan, a), u), r"acceleration\[0, 0\]: the"),
        (lambda t, a, u: (t, np.where(np.arange(t.size)[:, None] == 5, np.inf, a), u), r"acceleration\[5, 0\]"),
        (lambda t, a, u: (np.where(np.arange(t.size) == 9, t[8], t), a, u), r"t\[9\]: time must increase"),
    ],
)
def test_bad_inputs_get_one_line(change, message):
    sys = load_plant(model_file("chain2")).system
    t = np.arange(500) * H
    args = change(t, np.zeros((t.size, 1)), np.zeros(t.size))
    with pytest.raises(ValueError, match=message) as info:
        estimate(*args, system=sys, config=GeneralEstimatorConfig(eps=0.1, t_max=0.3, windows=1))
    assert "\n" not in str(info.value)


def test_plant_arguments_are_either_or():
    sys = load_plant(model_file("chain2")).system
    t = np.arange(10) * H
    with pytest.raises(TypeError, match="not both"):
        estimate(t, np.zeros((10, 1)), np.zeros(10), system=sys, mass=1.0)
    with pytest.raises(TypeError, match="missing damping, stiffness"):
        estimate(t, np.zeros(10), np.zeros(10), mass=1.0)
    with pytest.raises(TypeError, match="GeneralEstimatorConfig"):
        estimate(t, np.zeros((10, 1)), np.zeros(10), system=sys, config=object())
    with pytest.raises(TypeError, match="LinearSystem"):
        estimate_system(t, np.zeros((10, 1)), np.zeros(10), system="chain2")


def test_general_estimate_shares_the_slider_names():
    sys = load_plant(model_file("chain2")).system
    est = GeneralEstimator(sys, H, GeneralEstimatorConfig(eps=0.1, t_max=0.4, windows=1), n_runs=2)
    for k in range(150):
        e = est.update(k * H, np.full((2, 1), 0.1), 0.0)
    c = sys.c
    assert e.x.shape == e.xdot.shape == e.x_int.shape == e.x0.shape == e.xdot0.shape == (2, c)
    assert (e.x == e.state[:, :c]).all() and (e.xdot == e.state[:, c:]).all()
    assert (e.x0 == e.state0[:, :c]).all() and (e.xdot0 == e.state0[:, c:]).all()
    assert (e.window_x0 == e.window_state0[:, :c]).all() and (e.window_xdot0 == e.window_state0[:, c:]).all()
