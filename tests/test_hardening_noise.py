"""The noise level from an SNR, tried as a tester would: extreme but finite signals, and signals with no level.

sigma_for_snr squared the samples: above 1.3e154 m/s^2 the squares overflowed (a numpy warning,
sigma = inf), below 1e-162 they underflowed (sigma = 0: a run asked for 20 dB got no noise at
all, silently); a zero or empty signal gave sigma 0 or a "Mean of empty slice" warning and NaN.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from accfb_mujoco.numerics.noise import sigma_for_snr, snr_db


@pytest.mark.parametrize("scale", [1e-300, 1e-200, 1e-160, 1.0, 1e155, 1e200, 1e300])
def test_the_level_is_exact_at_any_finite_scale(scale):
    y = scale * np.array([3.0, -4.0, 0.0, 5.0])  # rms = scale * sqrt(50 / 4)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sigma = sigma_for_snr(y, 20.0)
    assert sigma == pytest.approx(scale * np.sqrt(12.5) / 10, rel=1e-15)


def test_the_usual_range_keeps_its_bits():
    y = np.random.default_rng(3).normal(size=4001)
    assert sigma_for_snr(y, 25.0) == float(np.sqrt(np.mean(y**2)) / 10 ** (25.0 / 20))


@pytest.mark.parametrize(
    "y, message",
    [
        (np.zeros(5), "zero at every sample"),
        (np.array([]), "no noise-free samples"),
        (np.array([1.0, np.inf]), "not finite"),
        (np.array([1.0, np.nan]), "not finite"),
    ],
)
def test_a_signal_with_no_level_is_refused(y, message):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match=message):
            sigma_for_snr(y, 20.0)


def test_the_realised_snr_of_no_noise_is_infinite_without_a_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert snr_db(np.ones(3), np.zeros(3)) == np.inf
