"""identify(): the identifier over whole arrays, against exact ZOH samples and the streaming Identifier."""

import numpy as np
import pytest
from analytic import zoh_samples

import accfb_mujoco as ab
from accfb_mujoco.numerics.identification import Identifier, IdentifierConfig

H = 1e-3
PLANTS = [(1.0, 2.0, 4.0), (0.5, 0.1, 20.0), (2.0, 8.0, 1.5)]


def log(m, c, k, duration=2.0, bias=0.0):
    """(t, acceleration, force) in estimate()'s pairing: force[i] acts from t[i] to t[i+1]."""
    t = np.arange(int(round(duration / H)) + 1) * H
    u = 0.8 + 1.5 * np.sin(2 * np.pi * 1.7 * t) + 0.7 * np.sin(2 * np.pi * 0.6 * t + 0.3)
    X = zoh_samples(-c / m, -k / m, H, u[:-1] / m, 0.1, -0.4)
    held = np.concatenate([[0.0], u[:-1]])
    return t, (held - c * X[:, 2] - k * X[:, 1]) / m + bias, u


@pytest.mark.parametrize("plant", PLANTS)
def test_noise_free_identification_is_exact(plant):
    m, c, k = plant
    found = ab.identify(*log(m, c, k))
    errors = [abs(found.mass / m - 1), abs(found.damping / c - 1), abs(found.stiffness / k - 1)]
    assert max(errors) < 3e-5, errors  # measured 5e-10 .. 3.4e-6 over 2 s (the trapezoid's O(h^2) on z)
    assert found.excited and np.ndim(found.mass) == 0
    assert found.covariance.shape == (3, 3) and found.bias is None


def test_it_is_the_streaming_identifier_sample_by_sample():
    t, acc, u = log(*PLANTS[1], duration=0.8)
    ident = Identifier()
    held = np.concatenate([[0.0], u[:-1]])
    for k in range(t.size):
        last = ident.update(t[k], acc[k], held[k], solve=k == t.size - 1)
    found = ab.identify(t, acc, u)
    for name in ("mass", "damping", "stiffness", "condition", "noise_std"):
        assert getattr(found, name) == getattr(last, name)[0], name
    assert (found.covariance == last.covariance[0]).all()
    assert found.mass_std == np.sqrt(last.covariance[0, 0, 0])


def test_runs_in_one_call_are_the_runs_alone_and_clocks_may_differ():
    t, acc, u = log(*PLANTS[2], duration=0.6)
    rng = np.random.default_rng(5)
    noisy = acc + 0.05 * rng.standard_normal(acc.size)
    both = ab.identify(t, np.stack([acc, noisy]), u)
    alone = ab.identify(t, noisy, u)
    assert both.mass.shape == (2,) and both.stiffness[1] == alone.stiffness
    assert both.covariance.shape == (2, 3, 3) and (both.covariance[1] == alone.covariance).all()
    # a second run on a clock of its own (shifted by 1 s: the same data) is identified alone
    shifted = ab.identify(np.stack([t, t + 1.0]), np.stack([acc, noisy]), np.stack([u, u]))
    assert shifted.stiffness[0] == both.stiffness[0]
    assert abs(shifted.stiffness[1] / alone.stiffness - 1) < 1e-9


def test_the_bias_and_its_standard_error():
    m, c, k = PLANTS[0]
    found = ab.identify(*log(m, c, k, duration=3.0, bias=0.2), config=IdentifierConfig(bias=True))
    assert abs(found.bias - 0.2) < 3e-7 and abs(found.stiffness / k - 1) < 3e-6  # measured 2.3e-8, 3.1e-7
    assert found.bias_std is not None and np.isfinite(found.bias_std)


def test_the_standard_errors_match_the_spread_over_seeds():
    m, c, k = PLANTS[0]
    t, acc, u = log(m, c, k, duration=2.0)
    sigma = 0.05
    rng = np.random.default_rng(11)
    runs = 200
    found = ab.identify(t, acc + sigma * rng.standard_normal((runs, t.size)), u)
    spread = np.std(found.stiffness)
    predicted = np.sqrt(np.mean(found.stiffness_std**2))
    assert 0.8 < spread / predicted < 1.2, (spread, predicted)  # 200 runs: the ratio's own error is 5 %
    assert abs(np.median(found.noise_std) / sigma - 1) < 0.1


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ((np.zeros((5, 1)), np.zeros(5), np.zeros(5)), "same n_samples"),
        ((np.arange(5.0), np.zeros((5, 1)), np.zeros(5)), "same n_samples"),
        ((np.arange(5.0), np.zeros((2, 5)), np.zeros((3, 5))), "same n_samples and n_runs"),
        ((np.arange(5.0), np.array([0.0, 1, 2, 3, "x"], dtype=object), np.zeros(5)), "acceleration must be an array"),
        ((np.arange(5.0), (x for x in range(5)), np.zeros(5)), "acceleration must be an array"),
        ((np.arange(5.0), np.zeros(5) + 1j, np.zeros(5)), "acceleration must be an array of real numbers"),
        ((np.arange(5.0), np.ma.masked_array(np.zeros(5), [0, 1, 0, 0, 0]), np.zeros(5)), "masked"),
        ((np.arange(5.0), np.zeros(5), np.array(["a"] * 5)), "force must be an array"),
        ((np.array([0.0, 1, 1, 2, 3]), np.zeros(5), np.zeros(5)), r"t\[2\]: time must increase"),
    ],
)
def test_bad_inputs_are_refused_naming_the_argument(args, message):
    for call in (ab.identify, lambda *a: ab.estimate(*a, mass=1.0, damping=2.0, stiffness=4.0)):
        with pytest.raises(ValueError, match=message):
            call(*args)


def test_a_config_of_the_wrong_type_is_refused():
    with pytest.raises(TypeError, match="IdentifierConfig"):
        ab.identify(np.arange(5.0), np.zeros(5), np.zeros(5), config={"window": 1.0})


def test_timedelta_times_are_converted_by_their_unit():
    t, acc, u = log(*PLANTS[0], duration=0.5)
    ms = (np.round(t * 1000)).astype("timedelta64[ms]")
    assert ab.identify(ms, acc, u).stiffness == ab.identify(ms / np.timedelta64(1, "s"), acc, u).stiffness
    a = ab.estimate(ms, acc, u, mass=1.0, damping=2.0, stiffness=4.0)
    b = ab.estimate(t, acc, u, mass=1.0, damping=2.0, stiffness=4.0)
    assert np.array_equal(a.x, b.x, equal_nan=True)


@pytest.mark.parametrize(
    ("change", "error", "message"),
    [
        (dict(stiffness=1e308), ValueError, "overflowed double precision"),
        (dict(scale=1e308), ValueError, r"overflowed double precision.*\|acceleration\| up to 4e\+307"),
        (dict(step=1e6), ValueError, r"t\[1\]: the step of 1e\+06 s from the sample before is not shorter than t_max"),
        (dict(mass=np.array([1.0, 2.0])), ValueError, "mass must be one real number"),
        (dict(damping="2"), ValueError, "damping must be an array of real numbers"),
        (dict(config={"eps": 0.1}), TypeError, "config must be an EstimatorConfig"),
    ],
)
def test_estimate_refuses_what_would_be_meaningless(change, error, message):
    t = np.arange(2000) * change.pop("step", 1e-3)
    acc = -0.4 * np.cos(2e-3 * np.arange(2000)) * change.pop("scale", 1.0)
    plant = dict(mass=1.0, damping=2.0, stiffness=4.0) | change
    with np.errstate(all="raise"):  # numpy's warnings are not how the error is told
        with pytest.raises(error, match=message):
            ab.estimate(t, acc, np.zeros_like(t), **plant)


def test_a_heavy_plant_is_not_an_overflow():
    t = np.arange(2000) * 1e-3
    result = ab.estimate(t, -0.4 * np.cos(2 * t), np.ones_like(t), mass=1e300, damping=2.0, stiffness=4.0)
    assert np.isfinite(result.x[t >= 0.05]).all()


def test_identify_refuses_an_overflow_in_one_error():
    t = np.arange(3001) * 1e-3
    with np.errstate(all="raise"):  # no numpy warning is how it is told
        with pytest.raises(ValueError, match=r"overflowed double precision.*\|acceleration\| up to 1e\+200"):
            ab.identify(t, np.cos(t) * 1e200, np.sin(3 * t) * 1e200)


def test_arrays_that_are_not_measurements_are_refused():
    t = np.arange(100) * 1e-3
    for args, message in (
        ((np.arange(100).astype("timedelta64"), t, t), "durations with no unit"),
        ((t, t > 0.05, t), "acceleration must be an array of real numbers, got booleans"),
        ((np.arange(100, dtype=np.int64) + 2**62, t, t), "beyond 2\\^53"),
    ):
        with pytest.raises(ValueError, match=message):
            ab.estimate(*args, mass=1.0, damping=2.0, stiffness=4.0)
