r"""Accelerometer measurement noise: zero-mean Gaussian, one draw per sample, seeded.

The paper (docs/equations.md, section 8) defines the signal-to-noise ratio of a run as

.. math::
    \mathrm{SNR} = 10 \log_{10} \frac{\sum_i y_i^2}{\sum_i e_i^2}\ \mathrm{dB},

so a requested SNR sets the standard deviation from the power of the clean signal:
sigma = rms(y) / 10^(SNR / 20).
"""

from __future__ import annotations

import numpy as np

# The largest seed: a batch holds its seeds in an int64 array, so run k's seed S + k must fit in one.
SEED_MAX = int(np.iinfo(np.int64).max)
# Beyond this SNR (313 dB) the noise is below the rounding of the signal itself (float64 epsilon),
# and as far below it the signal is below the rounding of the noise: the range of a meaningful SNR.
SNR_LIMIT_DB = float(-20 * np.log10(np.finfo(float).eps))


def check_snr(snr_db: float) -> None:
    """Refuse an SNR outside [-SNR_LIMIT_DB, SNR_LIMIT_DB] (ValueError)."""
    if not (np.isfinite(snr_db) and abs(snr_db) <= SNR_LIMIT_DB):
        raise ValueError(
            f"the SNR must be a finite number of dB from {-SNR_LIMIT_DB:.0f} to {SNR_LIMIT_DB:.0f} "
            f"(beyond, noise or signal is below the other's rounding), got {snr_db:g}"
        )


def check_seeds(first: int, n_runs: int = 1) -> None:
    """Refuse seeds first, ..., first + n_runs - 1 outside [0, SEED_MAX] (ValueError)."""
    if not (0 <= first and first + n_runs - 1 <= SEED_MAX):
        top = SEED_MAX - n_runs + 1
        raise ValueError(
            f"the seed must be a whole number from 0 to {top} (with {n_runs} runs, seeds S to S + {n_runs - 1} "
            f"must stay within 0 to {SEED_MAX}), got {first}"
        )


# Within these magnitudes the squares of the samples neither overflow nor underflow (1e150^2 = 1e300).
_SQUARES_SAFE = (1e-150, 1e150)


def sigma_for_snr(y_clean: np.ndarray, snr_db: float) -> float:
    """Standard deviation in m/s^2 that gives ``snr_db`` against the clean samples ``y_clean``.

    Raises ValueError for no samples, a sample that is not finite, or a signal of zero power (an
    SNR then sets no noise level at all). Samples too large or too small to square in double
    precision are scaled by the largest first, so the level is still exact to rounding.
    """
    check_snr(snr_db)
    y_clean = np.asarray(y_clean, dtype=float)
    if y_clean.size == 0:
        raise ValueError("no noise-free samples to set the noise level from")
    if not np.isfinite(y_clean).all():
        raise ValueError("the noise-free signal is not finite (the run diverged): an SNR sets no noise level from it")
    scale = float(np.max(np.abs(y_clean)))
    if scale == 0:
        raise ValueError("the noise-free signal is zero at every sample: an SNR sets no noise level from it")
    if _SQUARES_SAFE[0] <= scale <= _SQUARES_SAFE[1]:  # as always: the same bits as before the scaled path
        rms = float(np.sqrt(np.mean(y_clean**2)))
    else:
        rms = scale * float(np.sqrt(np.mean((y_clean / scale) ** 2)))
    return rms / 10 ** (snr_db / 20)


def snr_db(y_clean: np.ndarray, noise: np.ndarray) -> float:
    """The realised SNR in dB of noise samples against clean samples (inf for no noise, with no numpy warning)."""
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        return float(10 * np.log10(np.sum(np.square(y_clean)) / np.sum(np.square(noise))))


class GaussianNoise:
    """Independent N(0, sigma^2) draws for each of n runs, run j seeded with ``seeds[j]``.

    Run j's stream depends only on its own seed, so run j of a batch sees exactly the noise
    of a single run with that seed. Draws are made in blocks to keep the per-sample cost low.

    Parameters
    ----------
    sigma : float
        Standard deviation in m/s^2 (>= 0; 0 gives exact zeros).
    seeds : sequence of int
        One seed per run.
    block : int
        Samples drawn at a time from each stream.
    stream : int
        Which independent stream of each seed: 0 (the default, the slider's own) or, for a second,
        third, ... accelerometer of the same run, 1, 2, ... (seeded by (seed, 2, stream)).
    """

    def __init__(self, sigma: float, seeds, block: int = 512, stream: int = 0) -> None:
        if not (np.isfinite(sigma) and sigma >= 0):
            raise ValueError(f"noise sigma must be a finite value >= 0 m/s^2, got {sigma}")
        self.sigma = float(sigma)
        seeds = [int(s) for s in np.atleast_1d(seeds)]
        if seeds:
            check_seeds(min(seeds), max(seeds) - min(seeds) + 1)
        self._rngs = [np.random.default_rng(s if stream == 0 else [s, 2, int(stream)]) for s in seeds]
        self._block = block
        self._buf = np.empty((len(self._rngs), 0))
        self._pos = 0

    def draw(self) -> np.ndarray:
        """The next noise sample of every run, shape (n_runs,), in m/s^2."""
        if self._pos == self._buf.shape[1]:
            self._buf = self.sigma * np.stack([r.standard_normal(self._block) for r in self._rngs])
            self._pos = 0
        e = self._buf[:, self._pos]
        self._pos += 1
        return e


class SampleDropper:
    """Marks samples as dropped (a failed sensor read) with probability ``rate``, per run.

    Run j's draws come from a stream seeded by (seeds[j], 1), independent of its noise stream;
    ``stream`` 1, 2, ... gives the independent draws of a second, third, ... accelerometer
    (seeded by (seeds[j], 1, stream)).
    """

    def __init__(self, rate: float, seeds, block: int = 512, stream: int = 0) -> None:
        if not (np.isfinite(rate) and 0 <= rate < 1):
            raise ValueError(f"drop rate must be a probability in [0, 1), got {rate}")
        self.rate = float(rate)
        tail = [int(stream)] if stream else []
        self._rngs = [np.random.default_rng([int(s), 1, *tail]) for s in np.atleast_1d(seeds)]
        self._block = block
        self._buf = np.empty((len(self._rngs), 0), dtype=bool)
        self._pos = 0

    def draw(self) -> np.ndarray:
        """Whether each run's next sample is dropped, shape (n_runs,)."""
        if self._pos == self._buf.shape[1]:
            self._buf = np.stack([r.random(self._block) < self.rate for r in self._rngs])
            self._pos = 0
        d = self._buf[:, self._pos]
        self._pos += 1
        return d


def noise_std_from_samples(t, z) -> np.ndarray:
    r"""sigma of white noise on the samples z = s + e of a smooth signal s, estimated from z alone, per row.

    Every three consecutive samples give

    .. math::
        d_k = \sum_{j=0}^{2} c_j z_{k+j}, \qquad \sum_j c_j^2 = 1,

    with c the weights of the second divided difference on their own times (any spacing), scaled:
    d_k is blind to constants and straight lines in t, so for white noise E d_k^2 = sigma^2 exactly,
    and a smooth signal leaks only its curvature, h^2 s'' / sqrt(6) on a grid of period h (at 1 kHz,
    1e-5 m/s^2 for s'' = 25 m/s^4). The estimate is sqrt(mean d_k^2) over the stencils whose three
    samples are finite (NaN marks a dropped sample): unbiased in sigma^2, with a relative standard
    deviation of about 1 / sqrt(n) for sigma itself over n samples (overlapping stencils counted).

    Feed it the part of the samples that is continuous in time: an accelerometer's reading less
    the force it feeds straight through (y - D_y u, the force held over the interval before each
    sample), which jumps wherever the force does.

    Parameters
    ----------
    t : array_like, shape (n,) or (..., n)
        Sample times in s, strictly increasing.
    z : array_like, shape (..., n)

    Returns
    -------
    ndarray, shape z.shape[:-1]
        sigma in the units of z; NaN for a row without a finite stencil.

    Examples
    --------
    >>> import numpy as np
    >>> from accfb_mujoco.numerics.noise import noise_std_from_samples
    >>> t = np.arange(5000) * 1e-3
    >>> z = np.sin(3 * t) + 0.05 * np.random.default_rng(1).standard_normal(t.size)
    >>> round(float(noise_std_from_samples(t, z)), 3)
    0.05
    """
    z = np.asarray(z, dtype=float)
    t = np.broadcast_to(np.asarray(t, dtype=float), z.shape)
    t0, t1, t2 = t[..., :-2], t[..., 1:-1], t[..., 2:]
    c0, c1, c2 = 1 / ((t1 - t0) * (t2 - t0)), -1 / ((t1 - t0) * (t2 - t1)), 1 / ((t2 - t1) * (t2 - t0))
    norm = np.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
    d = (c0 * z[..., :-2] + c1 * z[..., 1:-1] + c2 * z[..., 2:]) / norm
    ok = np.isfinite(d)
    n = ok.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sqrt(np.where(ok, d * d, 0.0).sum(axis=-1) / n)
