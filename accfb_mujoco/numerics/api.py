"""The estimator over whole arrays: :func:`estimate`.

The pairing of samples with forces (zero-order hold), used everywhere in this project:

* row k holds t_k, the acceleration read at t_k, and the force applied from t_k until t_(k+1);
* so the acceleration of row k was read under the force of row k - 1, and that of row 0 under
  zero force; the force of the last row is never used;
* the t_k may be irregular; a NaN acceleration is a dropped sample.

The streaming estimators take the same pairing one sample at a time: ``update(t, y, u)`` with y
the acceleration read at t and u the force in N held over the interval that ends at t, that is
row k - 1's force with row k's sample (zero, or the force acting before it, with the first).

Pairing a sample with the force that starts at its own time instead is wrong by O(h): noise-free
at 1 kHz, 1.7e-2 m instead of 1.3e-14 m (docs/equations.md, "The pairing of samples and forces").
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .estimator import AlgebraicEstimator, EstimatorConfig
from .logdata import check_samples
from .series import estimate_series

FIELDS = ("x_int", "x", "xdot", "x0", "xdot0")


@dataclass(frozen=True, eq=False)
class EstimationResult:
    """The estimates at every sample; arrays of the inputs' shape, (n_samples,) or (n_runs, n_samples).

    Every array is NaN where no estimate exists: before eps, and with a single window for eps
    after each restart at t_max. The arrays are read-only. ``result["x"]`` is ``result.x``.

    Attributes
    ----------
    t : ndarray
        Sample times in s, as given (broadcast to the estimates' shape).
    x_int : ndarray
        Integral of the position from the first sample, in m*s.
    x : ndarray
        Position in m.
    xdot : ndarray
        Velocity in m/s.
    x0, xdot0 : ndarray
        The state at the first sample, in m and m/s, as estimated so far.
    bias : ndarray or None
        Constant accelerometer bias in m/s^2, for the integral-bias set; otherwise None.
    dropped : ndarray of bool
        True where the acceleration was NaN (a dropped sample, predicted through the model).
    config : EstimatorConfig
        The configuration used.
    """

    t: np.ndarray
    x_int: np.ndarray
    x: np.ndarray
    xdot: np.ndarray
    x0: np.ndarray
    xdot0: np.ndarray
    bias: np.ndarray | None
    dropped: np.ndarray
    config: EstimatorConfig = field(repr=False)

    @property
    def valid(self) -> np.ndarray:
        """True where an estimate exists."""
        return np.isfinite(self.x)

    def columns(self) -> dict[str, np.ndarray]:
        """``{"t", "x_int", "x", "xdot", "x0", "xdot0"[, "bias"]}``: the output table's columns, in order."""
        names = ("t", *FIELDS) + (("bias",) if self.bias is not None else ())
        return {name: getattr(self, name) for name in names}

    def __getitem__(self, name: str) -> np.ndarray:
        if name not in self.columns():
            raise KeyError(name)
        return getattr(self, name)


def estimate(
    t,
    acceleration,
    force,
    *,
    mass: float,
    damping: float,
    stiffness: float,
    config: EstimatorConfig | None = None,
) -> EstimationResult:
    r"""Estimate int x, x, xdot and the initial state from acceleration samples and the known force.

    The plant is m xddot + c xdot + k x = u, the force u held constant between samples. Row k of
    the inputs is (t_k, acceleration read at t_k, force applied from t_k until t_(k+1)): the
    acceleration of row k was read under the force of row k - 1, that of row 0 under zero force.

    Parameters
    ----------
    t : array_like, shape (n_samples,) or (n_runs, n_samples)
        Sample times in s, strictly increasing along the last axis; irregular steps are allowed.
        One row of times may serve every run.
    acceleration : array_like, shape (n_samples,) or (n_runs, n_samples)
        Measured acceleration in m/s^2 at each t_k. NaN is a dropped sample (not the first).
    force : array_like, shape (n_samples,) or (n_runs, n_samples)
        Force in N applied from t_k until t_(k+1); finite.
    mass : float
        m in kg, > 0.
    damping : float
        c in N*s/m.
    stiffness : float
        k in N/m, nonzero (without a spring the position is unobservable).
    config : EstimatorConfig, optional
        Equation set, eps, t_max, windows and quadrature; default
        :meth:`EstimatorConfig.recommended() <accfb_mujoco.numerics.estimator.EstimatorConfig.recommended>`.

    Returns
    -------
    EstimationResult
        Arrays ``x_int`` (m*s), ``x`` (m), ``xdot`` (m/s), ``x0`` (m), ``xdot0`` (m/s), and ``bias``
        (m/s^2) for the integral-bias set, of the broadcast shape of the inputs; NaN where no
        estimate exists (before eps).

    Raises
    ------
    ValueError
        Inputs of incompatible shapes, fewer than 2 samples, non-finite or non-increasing time,
        non-finite force, infinite acceleration or a dropped first sample, or a plant with
        m <= 0 or k = 0. The message names the first bad entry, for example ``force[1, 17]``.

    Examples
    --------
    The free oscillation x = 0.1 cos(2t) of m = 1 kg, c = 0, k = 4 N/m, sampled at 1 kHz:

    >>> import numpy as np
    >>> from accfb_mujoco import estimate
    >>> t = np.linspace(0.0, 1.0, 1001)
    >>> acceleration = -0.4 * np.cos(2.0 * t)
    >>> result = estimate(t, acceleration, np.zeros_like(t), mass=1.0, damping=0.0, stiffness=4.0)
    >>> bool(np.isnan(result.x[t < 0.049]).all())  # no estimate before eps = 0.05 s
    True
    >>> bool(abs(result.x[-1] - 0.1 * np.cos(2.0)) < 1e-9)
    True
    >>> print(f"x(0) = {result.x0[-1]:.6f} m, xdot(0) = {abs(result.xdot0[-1]):.6f} m/s")
    x(0) = 0.100000 m, xdot(0) = 0.000000 m/s

    Several runs at once, sharing one row of times:

    >>> runs = estimate(t, [acceleration, 2 * acceleration], np.zeros((2, t.size)), mass=1.0, damping=0.0,
    ...                 stiffness=4.0)
    >>> runs.x.shape
    (2, 1001)
    >>> np.round(runs.x0[:, -1], 6)
    array([0.1, 0.2])
    """
    probe = AlgebraicEstimator.from_physical(mass, damping, stiffness, config)  # checks m, c, k and config
    config = probe.config if config is None else config
    t_arr = np.asarray(t, dtype=float)
    acc = np.asarray(acceleration, dtype=float)
    f = np.asarray(force, dtype=float)
    names = ("t", "acceleration", "force")
    for name, a in zip(names, (t_arr, acc, f), strict=True):
        if a.ndim not in (1, 2):
            raise ValueError(f"{name} must have shape (n_samples,) or (n_runs, n_samples), got {a.shape}")
    try:
        shape = np.broadcast_shapes(t_arr.shape, acc.shape, f.shape)
    except ValueError:
        raise ValueError(
            f"t, acceleration and force have shapes {t_arr.shape}, {acc.shape}, {f.shape}: "
            "they must agree, (n_samples,) or (n_runs, n_samples)"
        ) from None
    if 0 in shape:
        raise ValueError(f"need at least 2 samples and 1 run, got shape {shape}")

    def where(column: str, index: tuple) -> str:
        given = {"t": t_arr, "acceleration": acc, "force": f}[column]
        own = tuple(i if n > 1 else 0 for i, n in zip(index[-given.ndim :], given.shape, strict=True))
        return f"{column}[{', '.join(str(int(i)) for i in own)}]"

    check_samples(np.broadcast_to(t_arr, shape), np.broadcast_to(acc, shape), np.broadcast_to(f, shape), where)

    runs = (1, shape[0]) if len(shape) == 1 else shape
    t2 = np.broadcast_to(t_arr, runs)
    a2 = np.broadcast_to(acc, runs)
    v2 = np.broadcast_to(f, runs) / float(mass)
    out = {name: np.full(runs, np.nan) for name in FIELDS}
    bias = np.full(runs, np.nan) if "beta" in config.equations.unknowns else None
    if (t2 == t2[:1]).all():  # one clock for every run: estimate them together
        groups = [np.arange(runs[0])]
    else:
        groups = [np.array([r]) for r in range(runs[0])]
    for rows in groups:
        _run(t2[rows[0]], a2[rows], v2[rows], mass, damping, stiffness, config, rows, out, bias)

    def shaped(a: np.ndarray) -> np.ndarray:
        a = a.reshape(shape)
        a.setflags(write=False)
        return a

    t_out = np.array(np.broadcast_to(t_arr, shape))
    return EstimationResult(
        t=shaped(t_out),
        **{name: shaped(out[name]) for name in FIELDS},
        bias=None if bias is None else shaped(bias),
        dropped=shaped(np.isnan(np.broadcast_to(acc, shape)).copy()),
        config=config,
    )


def _run(t, acc, v, mass, damping, stiffness, config, rows, out, bias) -> None:
    """Estimate one clock's runs over whole arrays, with the force held over the interval before each sample."""
    est = AlgebraicEstimator.from_physical(mass, damping, stiffness, config, n_runs=len(rows))
    held = np.concatenate([np.zeros((len(rows), 1)), v[:, :-1]], axis=1)  # row 0 was read under no force
    series = estimate_series(est, t, acc, held)
    for name in FIELDS:
        out[name][rows] = series[name]
    if bias is not None:
        bias[rows] = series["bias"]
