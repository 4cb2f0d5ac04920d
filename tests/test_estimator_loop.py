"""The closed loop with the estimator: the single run is the batch of one, bit for bit."""

import numpy as np

from accfb_mujoco.simulation.loop import Scenario, simulate, simulate_batch
from accfb_mujoco.simulation.plant import load_plant


def test_a_closed_loop_run_alone_equals_its_run_in_a_batch_bit_for_bit():
    """Noise, drops and the controller's one-run float path: == on every estimate, not a tolerance."""
    # the fields compared hold no standard deviation: no error bars (their covariance, half the CPU here)
    sc = Scenario(noise_snr_db=25.0, seed=20, drop_rate=0.01, duration=2 * Scenario().t_max, error_bars=False)
    seeds = [20, 21, 22]
    batch = simulate_batch(load_plant(n_runs=len(seeds)), sc, seeds=seeds)
    for j in (0, 2):
        single = simulate(load_plant(), Scenario(**{**sc.as_dict(), "seed": seeds[j]}))
        for name in ("x", "xdot", "u", "y_meas", "dropped", "est_x", "est_xdot", "est_x_int", "est_x0", "est_xdot0"):
            assert np.array_equal(getattr(batch[j], name), getattr(single, name), equal_nan=True), name
        assert single.dropped.any()  # the drops are part of what is compared


def test_a_self_tuning_run_alone_equals_its_run_in_a_batch_bit_for_bit():
    """--identify: the identifier's and the self-tuning estimator's products must not depend on the batch size."""
    sc = Scenario(
        noise_snr_db=25.0, seed=20, duration=0.6, identify=True, prior_mass=1.1, prior_damping=2.4, prior_stiffness=4.8
    )
    seeds = [20, 21, 22]
    batch = simulate_batch(load_plant(n_runs=len(seeds)), sc, seeds=seeds)
    for j in (0, 2):
        single = simulate(load_plant(), Scenario(**{**sc.as_dict(), "seed": seeds[j]}))
        for name in ("x", "u", "est_x", "est_xdot", "id_mass", "id_damping", "id_stiffness", "id_excited"):
            assert np.array_equal(getattr(batch[j], name), getattr(single, name), equal_nan=True), name
        assert np.isfinite(single.id_mass).any()
