"""The identifier of m, c, k (and the bias) and the self-tuning estimator, against exact ZOH samples."""

import numpy as np
import pytest
from analytic import zoh_samples

from accfb_mujoco.numerics.equations import EQUATION_SETS
from accfb_mujoco.numerics.estimator import EstimatorConfig
from accfb_mujoco.numerics.identification import Identifier, IdentifierConfig
from accfb_mujoco.numerics.selftuning import (
    NormalisedInput,
    SelfTuningConfig,
    SelfTuningEstimator,
    check_prior,
)

H = 1e-3
# (m kg, c N*s/m, k N/m): the shipped slider, a lightly damped one (zeta = 0.016), a heavy overdamped one
PLANTS = [(1.0, 2.0, 4.0), (0.5, 0.1, 20.0), (2.0, 8.0, 1.5)]
X0, XDOT0 = 0.1, -0.4


def samples(m, c, k, duration=2.0, bias=0.0, force=None):
    """(t, y, held): exact ZOH samples; y[i] read at t[i] under held[i], the force over [t[i-1], t[i]]."""
    n = int(round(duration / H))
    t = np.arange(n + 1) * H
    u = 0.8 + 1.5 * np.sin(2 * np.pi * 1.7 * t) + 0.7 * np.sin(2 * np.pi * 0.6 * t + 0.3) if force is None else force(t)
    X = zoh_samples(-c / m, -k / m, H, u[:-1] / m, X0, XDOT0)
    held = np.concatenate([[0.0], u[:-1]])
    y = (held - c * X[:, 2] - k * X[:, 1]) / m + bias
    return t, y, held, X


def identify(t, y, held, config=None, every=10, n_runs=1):
    ident = Identifier(config, n_runs=n_runs)
    out = {}
    for i in range(t.size):
        r = ident.update(t[i], y[..., i] if y.ndim > 1 else y[i], held[i], solve=(i % every == 0))
        if r is not None:
            out[i] = r
    return out


@pytest.mark.parametrize("plant", PLANTS)
def test_noise_free_identification_is_exact_to_1e4_from_half_a_second(plant):
    m, c, k = plant
    t, y, held, X = samples(m, c, k)
    out = identify(t, y, held, every=20)
    for i, r in out.items():
        if t[i] >= 0.5:
            assert abs(r.mass[0] / m - 1) <= 5e-5, t[i]
            assert abs(r.damping[0] / c - 1) <= 5e-5, t[i]
            assert abs(r.stiffness[0] / k - 1) <= 5e-5, t[i]
            assert r.excited[0]
    last = out[max(out)]
    # the window's own initial state: the run's, since the first window (3 s) covers the whole run
    r = out[1500]
    assert r.window_start == 0.0
    assert abs(r.x0[0] - X0) < 2e-5 and abs(r.xdot0[0] - XDOT0) < 2e-5
    assert np.isfinite(last.condition[0]) and last.condition[0] < 1e8


def test_pairing_each_sample_with_its_own_rows_force_is_wrong_by_far_more():
    m, c, k = PLANTS[0]
    t, y, held, _ = samples(m, c, k, duration=1.0)
    right = identify(t, y, held, every=1000)[1000]
    own_row = np.concatenate([held[1:], held[-1:]])  # the force that starts at the sample's own time
    wrong = identify(t, y, own_row, every=1000)[1000]
    err = lambda r: max(abs(r.mass[0] / m - 1), abs(r.damping[0] / c - 1), abs(r.stiffness[0] / k - 1))  # noqa: E731
    assert err(right) < 1e-5
    assert err(wrong) > 100 * err(right)


def test_bias_variant_identifies_the_bias_and_the_plant():
    m, c, k = PLANTS[1]
    t, y, held, _ = samples(m, c, k, bias=0.2)
    out = identify(t, y, held, IdentifierConfig(bias=True))
    for i, r in out.items():
        if t[i] >= 1.0:
            assert abs(r.mass[0] / m - 1) <= 5e-5 and abs(r.damping[0] / c - 1) <= 5e-5
            assert abs(r.stiffness[0] / k - 1) <= 5e-5
            assert abs(r.bias[0] - 0.2) <= 1e-6
    # without the bias unknown, the same data give a biased plant
    plain = identify(t[:1001], y[:1001], held[:1001], every=1000)[1000]
    assert abs(plain.stiffness[0] / k - 1) > 1e-3


def test_windows_restart_and_keep_the_information_of_the_ended_ones():
    m, c, k = PLANTS[0]
    t, y, held, _ = samples(m, c, k, duration=3.0)
    out = identify(t, y, held, IdentifierConfig(window=1.0), every=25)
    starts = {float(r.window_start[0]) for r in out.values()}
    assert starts == {0.0, 1.0, 2.0}
    for i, r in out.items():
        if t[i] >= 0.5:  # right after each restart too: the ended windows carry the estimate
            assert abs(r.stiffness[0] / k - 1) <= 1e-5 and r.excited[0], t[i]


def test_batched_runs_are_the_runs_alone():
    m, c, k = PLANTS[2]
    t, y1, held, _ = samples(m, c, k, duration=0.6)
    rng = np.random.default_rng(5)
    y = np.stack([y1, y1 + 0.05 * rng.standard_normal(y1.size)])
    both = identify(t, y, held, n_runs=2)[600]
    alone = identify(t, y[1], held)[600]
    for name in ("mass", "damping", "stiffness"):  # bit for bit: no table depends on the batch size
        assert getattr(both, name)[1] == getattr(alone, name)[0], name
    assert abs(both.stiffness[0] / k - 1) < 5e-5


def test_no_excitation_is_reported_and_never_garbage():
    rng = np.random.default_rng(1)
    n = 500
    t = np.arange(n + 1) * H
    # a plant at rest under a constant force: y = 0, u constant
    at_rest = identify(t, np.zeros(n + 1), np.full(n + 1, 2.0), every=50)
    for r in at_rest.values():
        assert not r.excited.any()
    # noise alone, no force: nothing fixes the scale
    noisy = identify(t, 0.3 * rng.standard_normal((4, n + 1)), np.zeros(n + 1), every=50, n_runs=4)
    for r in noisy.values():
        assert not r.excited.any()
    # and the self-tuning estimator keeps its prior, with finite estimates
    st = SelfTuningEstimator(1.1, 2.4, 4.8, SelfTuningConfig(update_period=0.01), n_runs=4)
    y = 0.3 * rng.standard_normal((4, n + 1))
    for i in range(n + 1):
        e = st.update(t[i], y[:, i], 0.0)
        assert e is None or np.all(np.isfinite(e.x))
    assert not st.identified.any()
    assert np.all(st.mass == 1.1) and np.all(st.damping == 2.4) and np.all(st.stiffness == 4.8)


@pytest.mark.parametrize("plant", PLANTS[:2])
def test_self_tuning_state_is_exact_once_identified_from_a_wrong_prior(plant):
    m, c, k = plant
    t, y, held, X = samples(m, c, k, duration=0.6)
    st = SelfTuningEstimator(1.1 * m, 1.2 * c, 1.2 * k)
    errors = []
    for i in range(t.size):
        e = st.update(t[i], y[i], held[i])
        if e is not None and t[i] >= 0.2:
            errors.append((abs(e.x[0] - X[i, 1]), abs(e.xdot[0] - X[i, 2]), abs(e.x_int[0] - X[i, 0])))
    assert st.identified.all()
    assert np.allclose([st.mass[0], st.damping[0], st.stiffness[0]], plant, rtol=5e-5, atol=0)  # measured 3.4e-6
    assert np.max(errors) < 1e-5
    # the prior alone is far off: the same estimator that never identifies
    frozen = SelfTuningEstimator(1.1 * m, 1.2 * c, 1.2 * k, SelfTuningConfig(adopt=False))
    worst = 0.0
    for i in range(t.size):
        e = frozen.update(t[i], y[i], held[i])
        if e is not None and t[i] >= 0.2:
            worst = max(worst, abs(e.x[0] - X[i, 1]))
    assert worst > 1e-3


def test_self_tuning_bias_set_estimates_the_bias():
    m, c, k = PLANTS[0]
    t, y, held, X = samples(m, c, k, duration=0.8, bias=0.2)
    cfg = SelfTuningConfig(estimator=EstimatorConfig(equations=EQUATION_SETS["integral-bias"]))
    st = SelfTuningEstimator(1.1, 2.4, 4.8, cfg)
    for i in range(t.size):
        e = st.update(t[i], y[i], held[i])
    assert abs(e.bias[0] - 0.2) < 5e-6 and abs(e.x[0] - X[-1, 1]) < 5e-6
    assert abs(st.identification.bias[0] - 0.2) < 5e-6


@pytest.mark.parametrize(
    "prior, name",
    [
        ((0.0, 2.0, 4.0), "mass"),
        ((-1.0, 2.0, 4.0), "mass"),
        ((np.nan, 2.0, 4.0), "mass"),
        ((1.0, -0.1, 4.0), "damping"),
        ((1.0, np.inf, 4.0), "damping"),
        ((1.0, 2.0, 0.0), "stiffness"),
        ((1.0, 2.0, 1e11), "stiffness"),
        ((1.0, "two", 4.0), "damping"),
    ],
)
def test_bad_priors_are_refused_by_name(prior, name):
    with pytest.raises(ValueError, match=f"prior {name} must be"):
        SelfTuningEstimator(*prior)
    with pytest.raises(ValueError, match=f"prior {name}"):
        check_prior(*prior)


def test_bad_settings_and_inputs_are_refused():
    with pytest.raises(ValueError, match="window"):
        IdentifierConfig(window=0.0)
    with pytest.raises(ValueError, match="memory"):
        IdentifierConfig(memory=1.5)
    with pytest.raises(ValueError, match="update_period"):
        SelfTuningConfig(update_period=np.nan)
    ident = Identifier()
    ident.update(0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="increasing time"):
        ident.update(0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="finite forces"):
        ident.update(0.001, 0.0, np.nan)
    with pytest.raises(ValueError, match="first sample"):  # a dropped read needs a read one before it
        Identifier().update(0.0, np.nan, 0.0)
    with pytest.raises(ValueError, match="first sample"):
        SelfTuningEstimator(1.0, 2.0, 4.0).update(0.0, np.nan, 0.0)


def test_closed_loop_self_tuning_from_a_wrong_prior():
    """Through the loop's own interface (v = u/m with the model's m), noise-free and at 25 dB."""
    from accfb_mujoco.simulation.loop import run_batch
    from accfb_mujoco.simulation.plant import load_plant
    from accfb_mujoco.simulation.scenario import Scenario

    seeds = [1, 2]
    noisy = Scenario(noise_snr_db=25.0, duration=2.0)
    sigma = 0.18  # m/s^2: 25 dB of the default run (noise_sigma gives 0.18), without running it here
    for s, sc in ((0.0, Scenario(duration=0.6)), (sigma, noisy)):
        plant = load_plant(n_runs=len(seeds))
        p = plant.params
        cfg = SelfTuningConfig(update_period=0.1)
        st = SelfTuningEstimator(1.1 * p.mass, 1.2 * p.damping, 1.2 * p.stiffness, cfg, n_runs=len(seeds))
        errors = []

        def on_step(step, errors=errors):
            if step.est is not None and step.t >= 0.3:
                errors.append(np.abs(step.x - step.est.x))
                assert np.all(np.isfinite(step.est.x))

        config = run_batch(plant, sc, seeds, s, on_step, estimator=NormalisedInput(st, p.mass))
        assert config["diverged_runs"] == 0
        ident = st.identifier.last
        rel = np.abs(np.stack([ident.mass / p.mass, ident.damping / p.damping, ident.stiffness / p.stiffness]) - 1)
        if s == 0.0:
            assert st.identified.all() and rel.max() < 1e-5 and np.max(errors) < 2e-6
        else:
            # at 25 dB the prior serves until about 2 s (the trust criterion), then the identified model
            assert st.identified.all() and rel.max() < 0.05 and np.max(errors[-1]) < 0.02


def _piecewise_samples(steps, plants, force):
    """Exact ZOH samples with interval lengths ``steps`` and plant ``plants[i]`` over interval i."""
    from analytic import expm

    t = np.concatenate([[0.0], np.cumsum(steps)])
    u = force(t)
    state = np.array([X0, XDOT0])
    y = np.empty(t.size)
    held = np.concatenate([[0.0], u[:-1]])
    m, c, k = plants[0]
    y[0] = (held[0] - c * state[1] - k * state[0]) / m
    for i, h in enumerate(steps):
        m, c, k = plants[i]
        A = np.array([[0, 1, 0], [-k / m, -c / m, 1 / m], [0, 0, 0]], dtype=float)
        s = expm(A * h) @ np.array([state[0], state[1], u[i]])
        state = s[:2]
        y[i + 1] = (u[i] - c * state[1] - k * state[0]) / m
    return t, y, held


def test_irregular_sample_times_are_integrated_exactly():
    m, c, k = PLANTS[1]
    steps = np.tile([0.8e-3, 1.2e-3, 1.0e-3], 250)  # 0.75 s
    t, y, held = _piecewise_samples(steps, [PLANTS[1]] * steps.size, lambda t: 0.8 + 1.5 * np.sin(2 * np.pi * 1.7 * t))
    r = identify(t, y, held, every=t.size - 1)[t.size - 1]
    assert abs(r.mass[0] / m - 1) < 1e-4 and abs(r.damping[0] / c - 1) < 1e-4 and abs(r.stiffness[0] / k - 1) < 1e-4


def test_memory_below_one_tracks_a_plant_that_changes():
    before, after = (1.0, 2.0, 4.0), (1.0, 2.0, 6.0)
    steps = np.full(3000, H)
    plants = [before] * 1000 + [after] * 2000  # k steps from 4 to 6 N/m at t = 1 s
    t, y, held = _piecewise_samples(steps, plants, lambda t: 0.8 + 1.5 * np.sin(2 * np.pi * 1.7 * t))
    keep = identify(t, y, held, IdentifierConfig(window=0.5), every=3000)[3000]
    forget = identify(t, y, held, IdentifierConfig(window=0.5, memory=0.01), every=3000)[3000]
    assert abs(forget.stiffness[0] / 6.0 - 1) < 1e-3
    assert abs(keep.stiffness[0] / 6.0 - 1) > 10 * abs(forget.stiffness[0] / 6.0 - 1)


def test_the_bias_is_shared_by_the_windows_and_does_not_jump_at_a_restart():
    """It was a nuisance unknown of the current window alone: 40 samples after a restart fitted it (49 m/s^2)."""
    m, c, k = PLANTS[0]
    t, y, held, _ = samples(m, c, k, duration=1.6, bias=0.2)
    rng = np.random.default_rng(7)
    Y = np.vstack([y, y + 0.1 * rng.standard_normal((6, y.size))])  # run 0 noise-free
    out = identify(t, Y, held, IdentifierConfig(bias=True, window=0.5), every=20, n_runs=7)
    keys = sorted(out)
    restarts = 0
    for before, after in zip(keys, keys[1:], strict=False):
        b, a = out[before], out[after]
        if t[after] >= 0.3:
            assert abs(a.bias[0] - 0.2) <= 1e-4, t[after]  # measured 9e-6, right after each restart too
        if a.window_start[0] != b.window_start[0]:
            restarts += 1
            # the ended windows carry the bias: a restart moves it by a small part of its error (measured 0.024)
            assert np.all(np.abs(a.bias[1:] - b.bias[1:]) <= 0.1 * b.bias_std[1:])
    assert restarts == 3
    final = out[keys[-1]]
    assert np.all(np.abs(final.bias[1:] - 0.2) <= 4 * final.bias_std[1:])  # measured at most 0.73


def test_the_error_figures_match_the_spread_of_the_estimates_over_seeds():
    """(ID-5) against 64 seeds on the lightly damped plant (measured 0.91-0.95 of the predicted spread)."""
    m, c, k = PLANTS[1]
    t, y, held, _ = samples(m, c, k, duration=1.0)
    rng = np.random.default_rng(3)
    Y = np.vstack([y, y + 0.1 * rng.standard_normal((64, y.size))])  # run 0 noise-free
    r = identify(t, Y, held, every=1000, n_runs=65)[1000]
    estimates = np.stack([r.mass, r.damping, r.stiffness], axis=1)[1:]
    predicted = np.sqrt(np.median(np.einsum("rii->ri", r.covariance[1:]), axis=0))
    assert np.all(np.abs(np.std(estimates, axis=0) / predicted - 1) < 0.25)
    # sigma from the samples' 4th differences, the forces' share regressed out
    assert abs(np.median(r.noise_std[1:]) / 0.1 - 1) < 0.02 and np.all(np.abs(r.noise_std[1:] / 0.1 - 1) < 0.2)
    assert r.noise_std[0] < 1e-9 and r.rel_std[0] < 1e-9 and r.excited[0]  # noise-free: trusted as exact


def test_dropped_samples_are_joined_over_and_a_run_is_the_same_alone():
    m, c, k = PLANTS[1]  # the lightly damped plant (the slider: test_self_tuning_takes_dropped_samples)
    t, y, held, _ = samples(m, c, k, duration=0.7)
    rng = np.random.default_rng(5)
    dropped = rng.random(y.size) < 0.05
    dropped[0] = False
    yd = np.where(dropped, np.nan, y)
    both = identify(t, np.vstack([yd, y]), held, every=100, n_runs=2)
    alone = identify(t, yd, held, every=100)
    clean = identify(t, y, held, every=100)
    for i, r in both.items():
        for name in ("mass", "damping", "stiffness"):  # bit for bit, a run with drops or without
            assert np.array_equal(getattr(r, name)[:1], getattr(alone[i], name), equal_nan=True)
            assert np.array_equal(getattr(r, name)[1:], getattr(clean[i], name), equal_nan=True)
        if t[i] >= 0.5:
            err = max(abs(r.mass[0] / m - 1), abs(r.damping[0] / c - 1), abs(r.stiffness[0] / k - 1))
            assert err < 1e-3 and r.excited[0]  # measured 7.6e-5 (2.0e-4 without the kinks, ID-6): the chord of z


# the worst relative error of m, c, k from 1 s, noise-free, per gap pattern: (bound, measured) with the kinks of
# (ID-6); the straight chord of z over each gap alone gave (slider; heavy plant) 9.4e-6, 3.8e-4, 3.1e-4,
# 5.6e-3, 1.2e-4; 1.4e-4, 5.9e-3, 1.5e-2, 1.8e-3 (at least 4 times every bound). Every other sample dropped, the
# heavy plant's fixed point on rho did not contract (4.9 % with the kinks, 2500 % without): Newton's steps (ID-7)
GAP_BOUNDS = {
    PLANTS[0]: {"one": 1e-6, "two in a row": 1e-6, "5 %": 2e-6, "every other": 1e-5, "at switches": 2e-6},
    PLANTS[2]: {"one": 2e-5, "two in a row": 1e-5, "5 %": 3e-4, "every other": 3e-3, "at switches": 1e-5},
}  # measured: 2.5e-7, 2.3e-7, 5.4e-7, 3.8e-6, 5.6e-7 (clean 2.5e-7, steps 5.7e-7); 6.6e-6, 2.6e-6, 9.0e-5, 9.5e-4,
# 2.3e-6 (clean 2.4e-6, steps 2.6e-6)


@pytest.mark.parametrize("plant", [PLANTS[0], PLANTS[2]])
def test_a_gap_over_force_switches_leaves_the_noise_free_identification_exact(plant):
    """(ID-6): a white-noise force switches at every sample, so each dropped one hides a kink of z; a force of
    steps switches every 0.1 s, and the samples at half of its switches are dropped."""
    m, c, k = plant
    rng = np.random.default_rng(7)
    white = rng.standard_normal(2001)
    steps = np.repeat(rng.choice([-1.0, 1.0], 21), 100)[:2001] + 0.5
    bounds = GAP_BOUNDS[plant]
    for force, patterns in (
        (
            white,
            {
                "one": [1234],
                "two in a row": [800, 801],
                "5 %": rng.random(2001) < 0.05,
                "every other": slice(1, None, 2),
            },
        ),
        (steps, {"at switches": np.arange(100, 2001, 200)}),
    ):
        t, y, held, _ = samples(m, c, k, duration=2.0, force=lambda t, f=force: f[: t.size])
        for name, dropped in patterns.items():
            if name not in bounds:
                continue
            yd = y.copy()
            yd[dropped] = np.nan
            yd[0] = y[0]
            out = identify(t, yd, held, every=50)
            err = max(
                max(abs(r.mass[0] / m - 1), abs(r.damping[0] / c - 1), abs(r.stiffness[0] / k - 1))
                for i, r in out.items()
                if t[i] >= 1.0
            )
            assert err <= bounds[name], (name, err)


def test_the_error_is_calibrated_with_drops_under_a_force_that_jumps_at_every_sample():
    """(ID-5) with (ID-7)'s sensitivity J^-1, 64 seeds: a 300 N white force (the closed loop's, which feeds the
    noise back), sigma = 1 m/s^2, 2 % dropped. With the fixed point on rho and N^-1 the errors were 11-18 of
    their standard errors (measured z std 0.89-1.16 now)."""
    m, c, k = PLANTS[0]
    rng = np.random.default_rng(11)
    white = 300.0 * rng.standard_normal(1001)
    t, y, held, _ = samples(m, c, k, duration=0.5, force=lambda t: white[: t.size])
    Y = y + 1.0 * rng.standard_normal((64, y.size))
    Y[:, 1:][rng.random((64, y.size - 1)) < 0.02] = np.nan
    out = identify(t, Y, held, every=10, n_runs=64)
    for i in (300, 500):
        r = out[i]
        z = (np.stack([r.mass, r.damping, r.stiffness], 1) - [m, c, k]) / np.sqrt(np.einsum("rii->ri", r.covariance))
        assert np.all(np.abs(z.std(axis=0) - 1) < 0.3), (i, z.std(axis=0))


def test_self_tuning_takes_dropped_samples():
    m, c, k = PLANTS[0]
    t, y, held, X = samples(m, c, k, duration=0.6)
    rng = np.random.default_rng(3)
    dropped = rng.random(y.size) < 0.05
    dropped[0] = False
    st = SelfTuningEstimator(1.1 * m, 1.2 * c, 1.2 * k)
    worst = 0.0
    for i in range(t.size):
        e = st.update(t[i], np.nan if dropped[i] else y[i], held[i])
        if e is not None and t[i] >= 0.2:
            worst = max(worst, abs(e.x[0] - X[i, 1]))
    assert st.identified[0] and worst < 1e-3  # measured 1.9e-4 (2.7e-4 without the kinks of ID-6)


def test_a_prior_the_data_cannot_reject_is_kept():
    """(ST-1) at sigma = 0.05 m/s^2, 4 seeds: the plant's own values are never replaced; a prior 20 % off is."""
    m, c, k = PLANTS[0]
    t, y, held, _ = samples(m, c, k, duration=1.0)
    rng = np.random.default_rng(2)
    Y = y + 0.05 * rng.standard_normal((4, y.size))
    for prior, replaced in (((m, c, k), False), ((1.1 * m, 1.2 * c, 1.2 * k), True)):
        st = SelfTuningEstimator(*prior, n_runs=4)
        ever = np.zeros(4, dtype=bool)
        for i in range(t.size):
            st.update(t[i], Y[:, i], held[i])
            ever |= st.identified
        assert st.identification.excited.all()
        if replaced:
            assert st.identified.all() and np.all(st.prior_distance > st.config.prior_chi2)
        else:
            assert not ever.any() and np.all(st.stiffness == k) and np.all(st.mass == m)


@pytest.mark.parametrize("bias", [False, True])
def test_a_run_alone_on_its_float_path_is_the_run_in_a_batch(bias):
    """A run alone takes Identifier._advance_one (Python floats) while every sample is read; in a batch of
    3 the same run takes the array path. Every figure is the same bit for bit, through window restarts,
    the error's folds and the noise level, and after a drop (the run alone then leaves the float path)."""
    m, c, k = PLANTS[1]
    t, y, held, _ = samples(m, c, k, duration=1.2, bias=0.3 if bias else 0.0)
    rng = np.random.default_rng(11)
    Y = y + 0.01 * rng.standard_normal((3, y.size))
    Y[1, 900] = np.nan  # the run alone, run 1: a drop late in the run
    config = IdentifierConfig(bias=bias, window=0.4)
    alone = identify(t, Y[1], held, config, every=7)
    batch = identify(t, Y, held, config, every=7, n_runs=3)
    assert alone.keys() == batch.keys() and len(alone) > 100
    for i in alone:
        for name in ("mass", "damping", "stiffness", "x0", "xdot0", "covariance", "noise_std") + (("bias",) * bias):
            assert np.array_equal(getattr(alone[i], name)[0], getattr(batch[i], name)[1], equal_nan=True), (name, i)


def test_a_self_tuning_run_is_the_same_alone_as_in_a_batch_of_forty():
    """Bit for bit, with drops and a model adopted at a refresh: no table may depend on the batch size.

    A plan length that shrank with the number of runs once made a run in a batch of 40 differ from
    itself alone in its last bits from 0.43 s on.
    """
    m, c, k = PLANTS[0]
    t, y, held, _ = samples(m, c, k, duration=1.0)
    rng = np.random.default_rng(3)
    n_runs = 40  # more than PLAN_RUNS and than the runs at which the old plan length began to shrink
    Y = y + 0.01 * rng.standard_normal((n_runs, y.size))
    Y[rng.random(Y.shape) < 0.02] = np.nan
    Y[:, 0] = y[0]
    alone = SelfTuningEstimator(1.1 * m, 1.2 * c, 1.2 * k, SelfTuningConfig(), n_runs=1)
    batch = SelfTuningEstimator(1.1 * m, 1.2 * c, 1.2 * k, SelfTuningConfig(), n_runs=n_runs)
    for i in range(t.size):
        a, b = alone.update(t[i], Y[0, i], held[i]), batch.update(t[i], Y[:, i], held[i])
        assert (a is None) == (b is None)
        if a is not None:
            for name in ("x", "xdot", "x_int", "mass", "damping", "stiffness"):
                assert getattr(a, name)[0] == getattr(b, name)[0], (name, t[i])
    assert alone.identified[0]  # the model in use changed on the way: the plans were rebuilt with it
