"""The estimator's settings and output: :class:`EstimatorConfig` (with its presets), :class:`Estimate`.

Validation of the settings lives here too, so that a bad setting is refused before anything runs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .equations import EQUATION_SETS, INTEGRAL, PAPER, EquationSet
from .quadrature import QUADRATURES

# The cross-fade lasts this fraction of the stagger t_max / windows. Shorter fades keep the
# younger (noisier) window's share small; 1/4 keeps each hand-over's per-sample step far below the
# noise's own (measured at 25 dB, t_max = 1 s: the RMS error is 2.4e-3 m at 1/4 against 3.0e-3 m
# at 1/2, for the integral set).
FADE_FRACTION = 0.25

# eps="auto" (a window supplies once its predicted position std is at most max_std): the youngest
# age in s at which a window may supply at all, the guard of a noise-free run (sigma = 0, std 0 from
# the first sample). Near t = 0 the matrix P(t) inverted by the solve is nearly singular (its
# entries scale as powers of t). Measured noise-free in the shipped slider's closed loop at
# h = 1 ms (scripts/eps_auto_figure.py --guard), the worst |x - x_hat| from this age on is
# 1e-13 m (paper), 8e-12 m (integral), 5e-8 m (integral-bias); from 1 ms on, the integral-bias
# set's first solves give 2.7 m. Ten samples at 1 kHz, a fifth of the paper's eps.
AUTO_MIN_AGE = 0.01


# The order of an estimate's fields as per-run values (AlgebraicEstimator.update_values); bias is
# NaN there for sets that do not estimate it.
ESTIMATE_FIELDS = ("x_int", "x", "xdot", "x0", "xdot0", "window_x0", "window_xdot0", "window_start", "bias")


@dataclass(frozen=True)
class Estimate:
    """The estimator's output at one sample time; each array has shape (n_runs,).

    Attributes
    ----------
    x_int : integral of x since t = 0 of the run, in m*s (continued across window restarts).
    x : position in m.
    xdot : velocity in m/s.
    x0, xdot0 : the run's initial state x(0) in m and xdot(0) in m/s, as estimated by the first
        window (frozen once that window ends).
    window_x0, window_xdot0 : the supplying window's own initial state, at ``window_start``.
    window_start : time in s at which the supplying window began.
    bias : accelerometer bias in m/s^2, for sets that estimate it; otherwise None.

    Examples
    --------
    Two runs at once (x = 0.1 cos(2t) and 0.2 cos(2t) of m = 1 kg, c = 0, k = 4 N/m, no force):

    >>> import numpy as np
    >>> from accfb_mujoco import AlgebraicEstimator
    >>> est = AlgebraicEstimator(1.0, 0.0, 4.0, n_runs=2)
    >>> for k in range(101):
    ...     e = est.update(k * 1e-3, -0.4 * np.cos(2e-3 * k) * np.array([1.0, 2.0]), 0.0)
    >>> e.x.shape, e.bias is None
    ((2,), True)
    >>> np.round(e.x0, 6), np.round(e.x, 6)
    (array([0.1, 0.2]), array([0.098007, 0.196013]))
    """

    x_int: np.ndarray
    x: np.ndarray
    xdot: np.ndarray
    x0: np.ndarray
    xdot0: np.ndarray
    window_x0: np.ndarray
    window_xdot0: np.ndarray
    window_start: float
    bias: np.ndarray | None = None


@dataclass(frozen=True)
class EstimatorConfig:
    """Tunables of the algebraic estimator.

    Two named presets hold every default: :meth:`recommended` (the field defaults, used by every
    command and by ``Scenario``) and :meth:`paper`, the paper's own formulation.

    Parameters
    ----------
    eps : float
        epsilon in s: window time after which P(t) is inverted (P(0) is singular). > 0.
    t_max : float
        Window length in s: at window time t_max a window restarts (the paper's time reset).
    equations : EquationSet or str
        Which set of equations to solve: an :class:`EquationSet` or its name ("paper", "integral",
        "integral-bias").
    quadrature : str
        How z is integrated over a sample interval: "exact-zoh" or "trapezoid".
    windows : int
        Number of staggered windows; 1 is the paper's single restarting window. With N >= 2,
        0.75 t_max / N (the next window's age when a hand-over starts) must be at least eps.
    max_std : float or None
        With ``eps="auto"``: the largest predicted standard deviation in m of the position estimate
        that is used. A window's estimate is returned, per run, from the first instant at which its
        predicted std is at most max_std until the first instant after that at which it is above
        (then none until the next window reaches it; the estimator needs the noise's sigma, its
        ``noise_std``); ``eps`` becomes the guard :data:`AUTO_MIN_AGE`, the youngest age at which a
        window may supply (a numeric eps with max_std sets that guard itself). None (the default):
        the fixed eps.

    Examples
    --------
    >>> from accfb_mujoco import EstimatorConfig
    >>> cfg = EstimatorConfig.recommended()
    >>> cfg.equations.name, cfg.eps, cfg.t_max, cfg.windows, cfg.quadrature
    ('integral', 0.05, 2.0, 2, 'exact-zoh')
    >>> EstimatorConfig.paper().equations.name, EstimatorConfig.paper().windows
    ('paper', 1)
    >>> EstimatorConfig.recommended(eps=0.1).eps  # a preset with one setting changed
    0.1
    >>> try:
    ...     EstimatorConfig(eps=0.0)
    ... except ValueError as exc:
    ...     print("refused:", str(exc)[:40])
    refused: eps must be a finite time > 0 s, got 0.0
    >>> EstimatorConfig(equations="integral-bias").equations.name  # a set by its name
    'integral-bias'
    >>> auto = EstimatorConfig.paper(eps="auto", max_std=5e-3)  # eps chosen by the variance
    >>> auto.auto, auto.eps, auto.max_std
    (True, 0.01, 0.005)
    """

    eps: float = 0.05
    t_max: float = 2.0
    equations: EquationSet = INTEGRAL
    quadrature: str = "exact-zoh"
    windows: int = 2
    max_std: float | None = None

    @classmethod
    def recommended(cls, **changes) -> EstimatorConfig:
        """The recommended formulation: the integral set (y only inside integrals, far less noise
        in x and xdot), exact-ZOH quadrature, two staggered windows with t_max = 2 s, eps = 0.05 s."""
        return cls(**changes)

    @classmethod
    def paper(cls, **changes) -> EstimatorConfig:
        """The paper's formulation: its equations (1)-(11) and its single window, reset at t_max.

        The quadrature is exact-ZOH, so that noise-free estimates are exact to rounding; pass
        ``quadrature="trapezoid"`` for the model-free rule.
        """
        return cls(**{"equations": PAPER, "windows": 1, **changes})

    def __post_init__(self) -> None:
        if isinstance(self.equations, str) and self.equations in EQUATION_SETS:  # the set by its name
            object.__setattr__(self, "equations", EQUATION_SETS[self.equations])
        if not isinstance(self.equations, EquationSet):
            names = tuple(EQUATION_SETS)
            raise ValueError(f"equations must be one of {names} or an EquationSet, got {self.equations!r}")
        check_auto(self.eps, self.max_std)
        if self.eps == "auto":  # the variance decides; the schedule keeps the guard as its eps
            object.__setattr__(self, "eps", AUTO_MIN_AGE)
        check_windows(self.eps, self.t_max, self.windows)
        if self.quadrature not in QUADRATURES:
            raise ValueError(f"quadrature must be one of {QUADRATURES}, got {self.quadrature!r}")

    @property
    def auto(self) -> bool:
        """Whether eps is chosen by the variance (``max_std`` given)."""
        return self.max_std is not None

    @property
    def fade(self) -> float:
        """Duration in s of the cross-fade at the end of a window's life (0 with one window)."""
        return window_fade(self.t_max, self.windows)


def is_number(x) -> bool:
    """Whether ``x`` is one finite real number (an int or a float, numpy's too; not a bool, a string or None)."""
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool) and bool(np.isfinite(x))


def check_flag(name: str, value) -> None:
    """Refuse a setting that must be True or False (numpy's bool too) but is not."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be True or False, got {value!r}")


def check_auto(eps, max_std) -> None:
    """Refuse eps="auto" without max_std, a max_std that is not a finite length > 0 m, any other string."""
    if isinstance(eps, str) and eps != "auto":
        raise ValueError(f"eps must be a time in s or 'auto', got {eps!r}")
    if eps == "auto" and max_std is None:
        raise ValueError("eps='auto' needs max_std, the largest predicted position std in m to use")
    if max_std is not None and not (is_number(max_std) and max_std > 0):
        raise ValueError(f"max_std must be a finite length > 0 m, got {max_std}")


def check_windows(eps: float, t_max: float, windows: int) -> None:
    """Refuse window settings the schedule (:mod:`.schedule`) cannot run, for every estimator.

    eps > 0 s, t_max > eps, a whole number of windows >= 1; with N >= 2 windows, the next window
    must be past eps when a hand-over starts: (1 - FADE_FRACTION) t_max / N >= eps.
    """
    if not (is_number(eps) and eps > 0):
        raise ValueError(f"eps must be a finite time > 0 s, got {eps!r}")
    if not (is_number(t_max) and t_max > eps):
        raise ValueError(f"t_max must be a finite time > eps = {eps} s, got {t_max!r}")
    if not (isinstance(windows, int) and not isinstance(windows, bool) and windows >= 1):
        raise ValueError(f"windows must be a whole number >= 1, got {windows}")
    if windows > 1 and (1 - FADE_FRACTION) * t_max / windows < eps:
        raise ValueError(
            f"with {windows} windows, t_max = {t_max:g} s is too short for eps = {eps:g} s: "
            f"the next window must be past eps when a hand-over starts, "
            f"so t_max must be at least {eps * windows / (1 - FADE_FRACTION):g} s"
        )


def window_fade(t_max: float, windows: int) -> float:
    """The cross-fade in s at the end of a window's life: FADE_FRACTION t_max / N (0 with one window)."""
    return FADE_FRACTION * t_max / windows if windows > 1 else 0.0


def per_run(value, n_runs: int) -> np.ndarray:
    """``value`` as an array of one float per run: a scalar is repeated, any other size refused."""
    if type(value) is np.ndarray and value.shape == (n_runs,) and value.dtype == np.float64:
        return value  # the common case, per sample: nothing to convert
    a = np.asarray(value, dtype=float).reshape(-1)
    if a.size == n_runs:
        return a
    if a.size == 1:
        return np.full(n_runs, a[0])
    raise ValueError(f"expected {n_runs} values, one per run, got {a.size}")
