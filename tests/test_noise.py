import numpy as np
import pytest

from accfb_mujoco.numerics.noise import GaussianNoise, sigma_for_snr, snr_db


def test_sigma_reproduces_the_requested_snr():
    rng = np.random.default_rng(0)
    y = np.sin(np.linspace(0, 20, 200_000)) * 3.0
    sigma = sigma_for_snr(y, 25.0)
    e = sigma * rng.standard_normal(y.size)
    assert snr_db(y, e) == pytest.approx(25.0, abs=0.05)


def test_streams_are_seeded_and_independent_of_the_batch():
    batch = GaussianNoise(0.5, [7, 8, 9], block=16)
    single = GaussianNoise(0.5, [8], block=16)
    a = np.stack([batch.draw() for _ in range(40)])
    b = np.stack([single.draw() for _ in range(40)])
    np.testing.assert_array_equal(a[:, 1], b[:, 0])
    again = GaussianNoise(0.5, [7, 8, 9], block=5)
    np.testing.assert_array_equal(np.stack([again.draw() for _ in range(40)]), a)


def test_non_finite_snr_is_refused():
    with pytest.raises(ValueError, match="finite"):
        sigma_for_snr(np.ones(3), float("inf"))
