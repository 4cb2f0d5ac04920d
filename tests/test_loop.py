"""The closed loop as a whole, in memory."""

import functools
from pathlib import Path

import numpy as np
import pytest

from accfb_mujoco.simulation.loop import Scenario, simulate
from accfb_mujoco.simulation.plant import load_plant
from accfb_mujoco.simulation.trace import IDENTIFICATION, PER_RUN

NOISY = Scenario(noise_snr_db=25.0, seed=4)


@pytest.fixture(scope="module")
def noisy():
    """The run of NOISY, made once for the module."""
    return simulate(load_plant(), NOISY)


def test_two_runs_in_one_process_are_identical(noisy):
    again = simulate(load_plant(), NOISY)
    for name in ("x", "xdot", "u", "y_meas", "est_x", "est_x_int"):
        np.testing.assert_array_equal(getattr(again, name), getattr(noisy, name))


def test_trace_layout_and_missing_estimates_before_eps():
    plant = load_plant()
    sc = Scenario(eps=0.02)
    tr = simulate(plant, sc)
    h = plant.params.timestep
    assert tr.t.shape == (round(sc.duration / h) + 1,) and tr.t[-1] == pytest.approx(sc.duration)
    np.testing.assert_array_equal(tr.est_valid, tr.t >= sc.eps - 1e-12)
    assert np.all(np.isnan(tr.est_x[~tr.est_valid])) and np.all(np.isfinite(tr.est_x[tr.est_valid]))
    # the true integral starts at 0 and grows by about x dt
    assert tr.x_int[0] == 0.0 and tr.x_int[1] == pytest.approx(h * tr.x[0], rel=1e-2)


def test_noise_is_seeded_and_sets_the_requested_snr(noisy):
    plant = load_plant()
    a = noisy
    b = simulate(plant, Scenario(noise_snr_db=25.0, seed=5))
    assert not np.array_equal(a.y_meas, b.y_meas)
    clean = simulate(plant, Scenario())
    e = a.y_meas - a.y_true
    assert np.sqrt(np.mean(e**2)) == pytest.approx(np.sqrt(np.mean(clean.y_true**2)) / 10 ** (25 / 20), rel=0.05)


def test_scenario_refuses_nonsense():
    with pytest.raises(ValueError, match="eps"):
        Scenario(eps=-1.0)
    with pytest.raises(ValueError, match="SNR"):
        Scenario(noise_snr_db=float("nan"))


def test_a_diverging_loop_is_marked_and_never_sends_nan_to_the_plant():
    """An estimate that blows up makes a huge force: the run is marked unstable, not fed NaN."""
    from accfb_mujoco.simulation.loop import run_batch

    class Exploding:
        def update(self, t, y, v):
            from accfb_mujoco.numerics.estimator import Estimate

            big = np.array([np.exp(40.0 * t)])
            return Estimate(big, big, big, big, big, big, big, 0.0)

    plant = load_plant()
    forces, states = [], []
    config = run_batch(
        plant, Scenario(), [1], 0.0, lambda st: (forces.append(st.u[0]), states.append(st.x[0])), estimator=Exploding()
    )
    forces, states = np.array(forces), np.array(states)
    assert config["diverged_runs"] == 1
    first = np.argmax(np.isnan(forces))
    assert first > 0 and np.all(np.isnan(forces[first:])) and np.all(np.isfinite(forces[:first]))
    assert np.all(np.isfinite(states))  # the plant never received the non-finite force


def test_the_scenario_nests_one_estimator_configuration():
    """The estimator's settings live in Scenario.estimator; flat keywords (commands, sweeps, recordings) fill it."""
    import dataclasses

    from accfb_mujoco.simulation.scenario import EstimatorSettings, SettingError, setting_defaults

    nested = Scenario(estimator=EstimatorSettings(eps=0.3, t_max=1.2, windows=3, equations="integral-bias"), seed=4)
    flat = Scenario(eps=0.3, t_max=1.2, windows=3, equations="integral-bias", seed=4)
    assert nested == flat and hash(nested) == hash(flat) and flat.estimator.windows == flat.windows == 3
    assert Scenario(**flat.as_dict()) == flat and "estimator" not in flat.as_dict()
    assert dataclasses.replace(flat, eps=0.25).estimator == EstimatorSettings(0.25, 1.2, 3, "integral-bias")
    assert Scenario(estimator=flat.estimator, eps=0.2).eps == 0.2  # a flat setting replaces the nested one
    assert setting_defaults()["eps"] == Scenario().eps and set(flat.as_dict()) == set(setting_defaults())
    with pytest.raises(TypeError, match="unexpected settings"):
        Scenario(epsilon=0.3)
    with pytest.raises(SettingError, match="t_max"):
        Scenario(estimator=EstimatorSettings(eps=0.3, t_max=0.2))  # checked as the flat settings are


MODELS = Path(__file__).resolve().parent.parent / "models"
CHAIN = dict(duration=1.2, eps=0.5, t_max=2.0)
CASES = {  # model, scenario, seeds: every model, with noise, drops and bias
    "batch-noise-drops": ("slider.xml", Scenario(noise_snr_db=20.0, drop_rate=0.02, seed=4), [4, 5, 6]),
    "bias-drops": ("slider.xml", Scenario(equations="integral-bias", accel_bias=0.2, drop_rate=0.02), [1]),
    "general": ("slider.xml", Scenario(equations="general", noise_snr_db=30.0, windows=1), [2]),
    "identify": ("slider.xml", Scenario(identify=True, noise_snr_db=25.0, duration=1.0), [1, 2]),
    "chain2": ("chain2.xml", Scenario.for_chain(noise_snr_db=25.0, accel_bias=0.1, drop_rate=0.05, **CHAIN), [4, 5]),
    "chain3": ("chain3.xml", Scenario.for_chain(noise_snr_db=25.0, drop_rate=0.05, **CHAIN), [7]),
}


def _recorded(model: str, sc, seeds, sizes=None, steps=None, **options):
    """A recorder of the run of ``seeds`` (one batch), and its sigma and configuration; ``sizes``, a list, gets
    each block's (first instant, instants) as the recorder takes it; ``steps``, a list, each instant of the
    same blocks as the per-step adaptor hands it to a callable (``steps.append``)."""
    from accfb_mujoco.simulation.loop import PerStep, TraceRecorder, noise_sigma, run_batch, samples

    plant = load_plant(MODELS / model, n_runs=len(seeds))
    sigma = noise_sigma(plant, sc)
    recorder = TraceRecorder(len(seeds), samples(plant, sc))
    observers = [recorder] if steps is None else [recorder, PerStep(steps.append)]

    class Observed:
        def take_block(self, block) -> None:
            if sizes is not None:
                sizes.append((block.k0, block.t.size))
            for observer in observers:
                observer.take_block(block)

    config = run_batch(plant, sc, seeds, sigma, Observed(), **options)
    return recorder, sigma, config


@functools.cache
def _default(case: str):
    """``_recorded`` of a case with the default block, and its instants as the per-step adaptor hands them on:
    one run shared by the tests that only read it."""
    steps = []
    return (*_recorded(*CASES[case], steps=steps), steps)


# the tests that read _default's runs share one pytest worker, so each run is made once under xdist too
SHARED = pytest.mark.xdist_group("test_loop_default_runs")


@SHARED
@pytest.mark.parametrize("case", list(CASES))
def test_the_per_step_adaptor_sees_the_blocks_bit_for_bit(case):
    """One observer protocol on every model: a callable gets each instant through PerStep, the very
    values of the blocks (the recorder's arrays, (R, K+1, carts)): both observe the one run."""
    model, sc, _ = CASES[case]
    blocks, _, _, steps = _default(case)
    assert [st.k for st in steps] == list(range(len(steps)))
    cols = blocks.cols

    def stacked(values) -> np.ndarray:
        return np.stack(values, axis=1)  # (R, instants, ...)

    for name in ("x", "xdot", "x_int", "y_true", "y_meas", "u"):
        got = stacked([getattr(st, name) for st in steps])
        assert got.shape == cols[name].shape and np.array_equal(got, cols[name], equal_nan=True), name
    assert np.array_equal(stacked([st.dropped for st in steps]), blocks.dropped)
    assert blocks.dropped.any() == (sc.drop_rate > 0)
    valid = np.array([st.est is not None for st in steps])
    assert np.array_equal(valid, blocks.valid) and valid.any() and not valid.all()
    for name in ("x_int", "x", "xdot", "x0", "xdot0", "window_x0", "window_xdot0"):
        got = stacked([getattr(st.est, name) for st in steps if st.est is not None])
        assert np.array_equal(got, cols[f"est_{name}"][:, valid], equal_nan=True), name
    starts = [st.est.window_start for st in steps if st.est is not None]
    assert np.array_equal(starts, cols["est_window_start"][0, valid])
    has_bias = sc.equations == "integral-bias" or (sc.equations == "general" and bool(sc.accel_bias))
    assert all((st.est.bias is not None) == has_bias for st in steps if st.est is not None)
    if has_bias:
        got = stacked([st.est.bias for st in steps if st.est is not None])
        assert np.array_equal(got, cols["est_bias"][:, valid])
    applied = stacked([st.u_applied for st in steps])
    assert np.array_equal(applied, np.where(np.isnan(cols["u"]), 0.0, cols["u"]))
    for name in ("x", "xdot", "xddot", "x_int"):
        assert np.array_equal(np.array([getattr(st.ref, name) for st in steps]), blocks.ref[name]), name
    h = load_plant(MODELS / model).params.timestep  # every case at the model's own timestep
    assert [st.t for st in steps] == [float(k) * h for k in range(len(steps))]


@pytest.mark.parametrize("case", ["batch-noise-drops", "identify", "chain2"])
def test_a_run_alone_is_its_run_in_a_batch(case):
    """Run j of a batch equals the run of its seed alone, bit for bit, on every model (the trace's arrays)."""
    from accfb_mujoco.simulation.loop import simulate_trace

    model, sc, seeds = CASES[case]
    batch = simulate_trace(load_plant(MODELS / model, n_runs=len(seeds)), sc, seeds)
    alone = simulate_trace(load_plant(MODELS / model), sc, [seeds[-1]])
    for name in PER_RUN + IDENTIFICATION:
        if getattr(batch, name) is not None:
            assert np.array_equal(getattr(batch, name)[-1], getattr(alone, name)[0], equal_nan=True), name
    assert batch.runs[-1] == alone.runs[0]


@SHARED
@pytest.mark.parametrize("case", ["batch-noise-drops", "identify", "chain2"])
def test_the_observers_block_size_and_the_pace_hook_change_nothing(case):
    """Blocks of 16 instants (a live viewer's) and a pace hook give the same arrays as blocks of 64;
    pace is called at every instant k with t_k, in order, before the plant is read."""
    model, sc, seeds = CASES[case]
    default, _, config, _ = _default(case)
    paced, sizes = [], []
    small, _, small_config = _recorded(model, sc, seeds, sizes, block=16, pace=lambda k, t: paced.append((k, t)))
    for name, values in default.cols.items():
        assert np.array_equal(values, small.cols[name], equal_nan=True), name
    assert np.array_equal(default.dropped, small.dropped) and np.array_equal(default.valid, small.valid)
    assert all(np.array_equal(default.ref[name], small.ref[name]) for name in default.ref)
    assert (default.ident is None) == (small.ident is None)
    for name, values in (default.ident or {}).items():
        assert np.array_equal(values, small.ident[name], equal_nan=True), name
    h = config["control_period_s"]
    assert paced == [(k, k * h) for k in range(default.cols["u"].shape[1])] and config == small_config
    n = default.cols["u"].shape[1]  # the blocks the small run's recorder took
    assert [k0 for k0, _ in sizes] == list(range(0, n, 16)) and [b for _, b in sizes][:-1] == [16] * (len(sizes) - 1)
    assert sum(b for _, b in sizes) == n


def test_pace_runs_before_the_plant_is_read():
    """pace(k, t_k) sees the plant at t_k with the force u_(k-1) still acting: the physics clock reads t_k."""
    from accfb_mujoco.simulation.loop import run_batch

    plant = load_plant()
    clock = []
    sc = Scenario(duration=0.1)
    run_batch(plant, sc, [1], 0.0, lambda step: None, pace=lambda k, t: clock.append(plant.data.time - t))
    assert len(clock) == 101 and max(abs(c) for c in clock) < 1e-15
    with pytest.raises(ValueError, match="block"):
        run_batch(plant, sc, [1], 0.0, lambda step: None, block=0)


def test_the_estimator_factory_lives_outside_the_loop():
    """run_batch with no estimator runs make_estimator's: passing the factory's own gives the same bits."""
    from accfb_mujoco.simulation.estimators import make_estimator
    from accfb_mujoco.simulation.loop import TraceRecorder, run_batch

    for sc in (Scenario(noise_snr_db=25.0, seed=2), Scenario(equations="general")):
        plant = load_plant()
        default, given = TraceRecorder(1, 2001), TraceRecorder(1, 2001)
        run_batch(plant, sc, [sc.seed], 0.01, default)
        run_batch(plant, sc, [sc.seed], 0.01, given, estimator=make_estimator(plant, sc, 1))
        for name, values in default.cols.items():
            assert np.array_equal(values, given.cols[name], equal_nan=True), name
