"""The estimator and the identifier over whole arrays: :func:`estimate`, :func:`identify`.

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

import dataclasses
from dataclasses import dataclass, field, replace

import numpy as np

from .estimator import AlgebraicEstimator, EstimatorConfig
from .general_estimator import GeneralEstimator, GeneralEstimatorConfig, recommended_config
from .general_uncertainty import noise_levels
from .identification import Identification, Identifier, IdentifierConfig, NoiseLevel
from .logdata import check_samples
from .series import estimate_series
from .statespace import LinearSystem, from_mechanical

FIELDS = ("x_int", "x", "xdot", "x0", "xdot0")
STD_FIELDS = tuple(f"{name}_std" for name in FIELDS)  # their standard deviations (:mod:`.uncertainty`)


@dataclass(frozen=True, eq=False)
class EstimationResult:
    """The estimates at every sample: :func:`estimate`'s result, for one cart or a chain of c carts.

    One cart (``mass``, ``damping``, ``stiffness``): arrays of the inputs' shape, (n_samples,) or
    (n_runs, n_samples). A chain (``system=``, :func:`estimate_system`): the same names with a last
    axis of c carts, (n_samples, c) or (n_runs, n_samples, c); ``bias``, ``bias_std`` and
    ``dropped`` with a last axis of p accelerometers instead; ``joints`` and ``sensors`` name those
    axes (None for one cart). Every array is NaN where no estimate exists: before eps, and with a
    single window for eps after each restart at t_max. The arrays are read-only. ``result["x"]``
    is ``result.x``.

    Attributes
    ----------
    t : ndarray
        Sample times in s, as given (one cart: broadcast to the estimates' shape; a chain: (n_samples,)
        or (n_runs, n_samples)).
    x_int : ndarray
        Integral of the position from the first sample, in m*s.
    x : ndarray
        Position in m.
    xdot : ndarray
        Velocity in m/s.
    x0, xdot0 : ndarray
        The state at the first sample, in m and m/s, as estimated so far (on a chain the first
        window's, frozen once it restarts).
    bias : ndarray or None
        Constant accelerometer bias in m/s^2, for the integral-bias set (a chain: ``config.bias``,
        one per accelerometer); otherwise None.
    dropped : ndarray of bool
        True where the acceleration was NaN (a dropped sample, predicted through the model).
    x_int_std, x_std, xdot_std, x0_std, xdot0_std : ndarray or None
        The exact standard deviation of each estimate from the accelerometers' white noise of
        standard deviation ``noise_std`` (m*s, m, m/s, m, m/s); NaN where the estimate is
        (docs/equations.md, "The variance of every estimate"); None with ``std=False``.
    bias_std : ndarray or None
        The standard deviation of ``bias`` in m/s^2 with a bias and the std; otherwise None.
    cov_x_xdot : ndarray or None
        The covariance of (x, xdot) in m^2/s (per cart); None with ``std=False``.
    noise_std : float, ndarray or None
        The sigma in m/s^2 these use: given, or estimated from the samples; one cart: per run (a
        float for 1-D inputs); a chain: (p,) or (n_runs, p). None with ``std=False``.
    config : EstimatorConfig or GeneralEstimatorConfig
        The configuration used.
    warning : str or None
        With ``eps="auto"``: one line for the runs whose estimate never reached ``max_std`` (the best
        predicted position std reached, and when); otherwise None.
    joints : tuple of str or None
        A chain's c carts' names (from the system's state names, ``"<joint> position"``).
    sensors : tuple of str or None
        A chain's p accelerometers' names (the system's output names).
    std_exact : bool, ndarray of bool (n_runs,) or None
        A chain's: False for a run whose held dropped sample was found only after its first
        estimate (a nearly unobservable plant), whose std fields leave that correction out.

    Examples
    --------
    >>> import numpy as np
    >>> from accfb_mujoco import estimate
    >>> t = np.arange(0.0, 0.2, 1e-3)
    >>> result = estimate(t, -0.4 * np.cos(2 * t), np.zeros_like(t), mass=1.0, damping=0.0, stiffness=4.0)
    >>> result.x.shape, result.valid.sum(), result.bias is None
    ((200,), np.int64(150), True)
    >>> list(result.columns())[:6]
    ['t', 'x_int', 'x', 'xdot', 'x0', 'xdot0']
    >>> list(result.columns())[6:]
    ['x_int_std', 'x_std', 'xdot_std', 'x0_std', 'xdot0_std', 'cov_x_xdot']
    >>> round(float(result["x0"][-1]), 6)
    0.1

    A chain of two carts:

    >>> import numpy as np
    >>> from accfb_mujoco import GeneralEstimatorConfig, estimate, from_mechanical
    >>> sys = from_mechanical([[1.0, 0.0], [0.0, 0.5]], np.zeros((2, 2)), [[6.0, -2.0], [-2.0, 2.0]], [1.0, 0.0],
    ...                       [[0.0, 1.0]], joint_names=["slide1", "slide2"], output_names=["accel2"])
    >>> t = np.arange(0.0, 1.0, 1e-3)
    >>> result = estimate(t, np.zeros((t.size, 1)), np.zeros_like(t), system=sys,
    ...                   config=GeneralEstimatorConfig(eps=0.5, t_max=2.0, windows=1))
    >>> result.x.shape, result.joints
    ((1000, 2), ('slide1', 'slide2'))
    >>> list(result.columns())[:5]
    ['t', 'x_int:slide1', 'x_int:slide2', 'x:slide1', 'x:slide2']
    >>> list(result.columns())[11:13], list(result.columns())[-2:]
    (['x_int_std:slide1', 'x_int_std:slide2'], ['cov_x_xdot:slide1', 'cov_x_xdot:slide2'])
    """

    t: np.ndarray
    x_int: np.ndarray
    x: np.ndarray
    xdot: np.ndarray
    x0: np.ndarray
    xdot0: np.ndarray
    bias: np.ndarray | None
    dropped: np.ndarray
    x_int_std: np.ndarray | None
    x_std: np.ndarray | None
    xdot_std: np.ndarray | None
    x0_std: np.ndarray | None
    xdot0_std: np.ndarray | None
    bias_std: np.ndarray | None
    cov_x_xdot: np.ndarray | None
    noise_std: float | np.ndarray | None
    config: EstimatorConfig | GeneralEstimatorConfig = field(repr=False)
    warning: str | None = None
    joints: tuple[str, ...] | None = None
    sensors: tuple[str, ...] | None = None
    std_exact: np.ndarray | bool | None = field(default=None, repr=False)

    @property
    def valid(self) -> np.ndarray:
        """True where an estimate exists, of the shape of ``t`` (every cart's, on a chain)."""
        ok = np.isfinite(self.x)
        return ok if self.joints is None else ok.all(axis=-1)

    def columns(self) -> dict[str, np.ndarray]:
        """The output table's columns, in order: ``t``, x_int, x, xdot, x0, xdot0[, bias], then with the
        standard deviations x_int_std ... xdot0_std[, bias_std], cov_x_xdot. On a chain each per cart
        ``<field>:<joint>`` (every joint in turn) and the bias's per accelerometer ``bias:<sensor>``; each
        column (n_samples,) for one run, (n_runs, n_samples) for several."""
        bias, std = self.bias is not None, self.x_std is not None
        names = ("t", *FIELDS) + (("bias",) if bias else ())
        if std:
            names += STD_FIELDS + (("bias_std",) if bias else ()) + ("cov_x_xdot",)
        if self.joints is None:
            return {name: getattr(self, name) for name in names}
        out = {"t": self.t}
        for name in names[1:]:
            a, labels = getattr(self, name), self.sensors if name.startswith("bias") else self.joints
            out |= {f"{name}:{j}": a[..., k] for k, j in enumerate(labels)}
        return out

    def __getitem__(self, name: str) -> np.ndarray:
        known = (*FIELDS, *STD_FIELDS, "t", "bias", "bias_std", "cov_x_xdot", "noise_std", "dropped")
        if name not in known or getattr(self, name) is None:
            raise KeyError(name)
        return getattr(self, name)


def estimate(
    t,
    acceleration,
    force,
    *,
    mass: float | None = None,
    damping: float | None = None,
    stiffness: float | None = None,
    system: LinearSystem | None = None,
    config: EstimatorConfig | GeneralEstimatorConfig | None = None,
    noise_std=None,
    std: bool = True,
) -> EstimationResult:
    r"""Estimate int x, x, xdot and the initial state from acceleration samples and the known force.

    The plant is m xddot + c xdot + k x = u, the force u held constant between samples. Row k of
    the inputs is (t_k, acceleration read at t_k, force applied from t_k until t_(k+1)): the
    acceleration of row k was read under the force of row k - 1, that of row 0 under zero force.

    With ``system`` instead of ``mass``, ``damping`` and ``stiffness``, the plant is any linear
    chain of carts read by p accelerometers, estimated by the general estimator: see
    :func:`estimate_system`, which this call is, and its shapes.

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
    system : LinearSystem, optional
        A chain of carts instead of m, c, k: see :func:`estimate_system`.
    config : EstimatorConfig, optional
        Equation set, eps, t_max, windows and quadrature; default
        :meth:`EstimatorConfig.recommended() <accfb_mujoco.numerics.estimator.EstimatorConfig.recommended>`.
        With ``system``, a :class:`GeneralEstimatorConfig`.
    noise_std : float or array_like of shape (n_runs,), optional
        The accelerometer's white-noise standard deviation sigma in m/s^2 (>= 0), for the standard
        deviations of the estimates. None (the default): estimated from the samples, per run, by
        the identifier's noise estimator (:class:`~accfb_mujoco.numerics.identification.NoiseLevel`:
        4th divided differences of the acceleration, less the force's share, subtracted exactly with
        m, c, k known where the identifier regresses it out); NaN with fewer than 40 samples.
        With ``system``: one sigma, one per accelerometer (p,) or (n_runs, p) (:func:`estimate_system`).
    std : bool, optional
        True (the default): the standard deviations below. False: neither sigma nor the variance is
        computed (the std fields, ``cov_x_xdot`` and ``noise_std`` are None, ``noise_std`` must be
        None), at no cost; the estimates are the same bit for bit either way.

    Returns
    -------
    EstimationResult
        Arrays ``x_int`` (m*s), ``x`` (m), ``xdot`` (m/s), ``x0`` (m), ``xdot0`` (m/s), and ``bias``
        (m/s^2) for the integral-bias set, of the broadcast shape of the inputs; NaN where no
        estimate exists (before eps). Their exact standard deviations ``x_int_std``, ``x_std``,
        ``xdot_std``, ``x0_std``, ``xdot0_std`` (and ``bias_std``), ``cov_x_xdot``, and
        ``noise_std``, the sigma used.

    Raises
    ------
    ValueError
        Inputs of incompatible shapes, fewer than 2 samples, non-finite or non-increasing time,
        a sample interval not shorter than t_max, non-finite force, infinite acceleration or a
        dropped first sample, a plant with m <= 0 or k = 0, or estimates that overflow double
        precision (an extreme plant or extreme samples). The message names the first bad entry,
        for example ``force[1, 17]``.
    TypeError
        A ``config`` that is not an :class:`EstimatorConfig`; no plant, or both a plant and ``system``.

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

    A chain of two carts read by one accelerometer, from its :class:`LinearSystem` (the general
    estimator; :func:`estimate_system` has the details): one column per accelerometer in, one
    column per cart out:

    >>> from accfb_mujoco import GeneralEstimatorConfig, from_mechanical
    >>> chain = from_mechanical([[1.0, 0.0], [0.0, 0.5]], [[2.3, -0.3], [-0.3, 0.3]], [[6.0, -2.0], [-2.0, 2.0]],
    ...                         [1.0, 0.0], [[0.0, 1.0]], joint_names=["slide1", "slide2"], output_names=["accel2"])
    >>> carts = estimate(t, np.zeros((t.size, 1)), np.zeros_like(t), system=chain,
    ...                  config=GeneralEstimatorConfig(eps=0.2, t_max=1.0, windows=1))
    >>> carts.x.shape, carts.xdot0.shape, carts.joints
    ((1001, 2), (1001, 2), ('slide1', 'slide2'))
    """
    given = [name for name, v in (("mass", mass), ("damping", damping), ("stiffness", stiffness)) if v is not None]
    if system is not None:
        if given:
            raise TypeError(f"give either system or mass, damping and stiffness, not both (got system and {given[0]})")
        return estimate_system(t, acceleration, force, system=system, config=config, noise_std=noise_std, std=std)
    if len(given) < 3:
        missing = [name for name in ("mass", "damping", "stiffness") if name not in given]
        raise TypeError(
            f"estimate() needs the plant: mass, damping and stiffness (missing {', '.join(missing)}), or system"
        )
    mass, damping, stiffness = (_real("mass", mass), _real("damping", damping), _real("stiffness", stiffness))
    _check_std(std, noise_std)
    if not std and config is not None and getattr(config, "auto", False):
        raise ValueError('eps="auto" starts each estimate by its standard deviation: it needs std=True')
    if config is not None and not isinstance(config, EstimatorConfig):
        raise TypeError(f"config must be an EstimatorConfig, got {type(config).__name__}")
    plain = config if config is None or not config.auto else replace(config, max_std=None)  # the probe has no sigma
    probe = AlgebraicEstimator.from_physical(mass, damping, stiffness, plain)  # checks m, c, k and config
    config = probe.config if config is None else config
    t_arr, acc, f, shape = _samples(t, acceleration, force)
    _check_steps(np.broadcast_to(t_arr, shape), config)

    runs = (1, shape[0]) if len(shape) == 1 else shape
    t2 = np.broadcast_to(t_arr, runs)
    a2 = np.broadcast_to(acc, runs)
    v2 = np.broadcast_to(f, runs) / float(mass)
    sigma = _noise_std(noise_std, runs[0])
    has_bias = "beta" in config.equations.unknowns
    stds = STD_FIELDS + ("cov_x_xdot",) + (("bias_std",) if has_bias else ()) if std else ()
    names = FIELDS + (("bias",) if has_bias else ()) + stds
    out = {name: np.full(runs, np.nan) for name in names}
    used = np.full(runs[0], np.nan) if sigma is None else sigma
    if not std:
        used = None
    if (t2 == t2[:1]).all():  # one clock for every run: estimate them together
        groups = [np.arange(runs[0])]
    else:
        groups = [np.array([r]) for r in range(runs[0])]
    notes: list[str] = []  # eps "auto": the runs that never reached max_std
    with np.errstate(all="ignore"):  # an overflow is reported below, in one error, not as numpy's warnings
        for rows in groups:
            _run(t2[rows[0]], a2[rows], v2[rows], (mass, damping, stiffness), config, rows, out, sigma, used, notes)
    _check_finite(t2, out, config, (mass, damping, stiffness), a2)

    def shaped(a: np.ndarray) -> np.ndarray:
        a = a.reshape(shape)
        a.setflags(write=False)
        return a

    t_out = np.array(np.broadcast_to(t_arr, shape))
    return EstimationResult(
        t=shaped(t_out),
        **{name: shaped(out[name]) for name in FIELDS},
        **{name: shaped(out[name]) if std else None for name in (*STD_FIELDS, "cov_x_xdot")},
        bias=shaped(out["bias"]) if has_bias else None,
        bias_std=shaped(out["bias_std"]) if has_bias and std else None,
        dropped=shaped(np.isnan(np.broadcast_to(acc, shape)).copy()),
        noise_std=None if used is None else float(used[0]) if len(shape) == 1 else used,
        config=config,
        warning=_auto_warning(notes, groups),
    )


def _check_std(std, noise_std) -> None:
    if not isinstance(std, (bool, np.bool_)):
        raise TypeError(f"std must be True or False, got {std!r}")
    if not std and noise_std is not None:
        raise ValueError("noise_std is for the standard deviations: give std=True with it, or no noise_std")


GeneralEstimationResult = EstimationResult  # the chains' result, before the two were one class


def joint_names(system: LinearSystem) -> tuple[str, ...]:
    """The c carts' names of ``system``: its first c state names without their " position" suffix."""
    return tuple(name.removesuffix(" position") for name in system.state_names[: system.c])


def estimate_system(
    t,
    acceleration,
    force,
    *,
    system: LinearSystem,
    config: GeneralEstimatorConfig | None = None,
    noise_std=None,
    std: bool = True,
) -> EstimationResult:
    r"""Estimate every cart's position, velocity, position integral and initial state of a linear chain.

    The plant is x' = A x + B u, y = C x + D_y u (``system``, a :class:`LinearSystem` with
    x = [q; qdot] over c carts and p accelerometers), the force u held constant between samples
    and paired with the samples as by :func:`estimate` (row k's force acts from t_k until
    t_(k+1)). The estimator is :class:`~accfb_mujoco.numerics.general_estimator.GeneralEstimator`,
    exact noise-free at any sample rate. ``estimate(t, acceleration, force, system=system)`` is
    this call.

    A MuJoCo model becomes a :class:`LinearSystem` in the simulation layer, which reads M, D, K,
    the motor and the accelerometers from the compiled file:
    ``accfb_mujoco.simulation.plant.load_plant("models/chain2.xml").system`` (its ``params`` hold
    the joint and sensor names and the timestep); :func:`from_mechanical` builds one from the
    matrices.

    Parameters
    ----------
    t : array_like, shape (n_samples,) or (n_runs, n_samples)
        Sample times in s, strictly increasing; irregular steps are allowed (on an even grid the
        general estimator reads per-age tables, off it each window computes its own step: slower,
        as exact). One row may serve every run.
    acceleration : array_like, shape (n_samples, p) or (n_runs, n_samples, p)
        Each accelerometer's reading in m/s^2 at each t_k, in the order of ``system.output_names``.
        NaN is a dropped sample (not in the first row), predicted through the model.
    force : array_like, shape (n_samples,) or (n_runs, n_samples)
        Force in N applied from t_k until t_(k+1); finite.
    system : LinearSystem
    config : GeneralEstimatorConfig, optional
        Windows and weights, and ``bias=True`` to estimate each accelerometer's bias. Default: eps
        and t_max chosen by conditioning for the system at the sample period
        (:func:`~accfb_mujoco.numerics.general_estimator.recommended_config`; for a bias,
        ``recommended_config(system, h, bias=True)``), for the first run's period (the median
        step of irregular times).
    noise_std : float, (p,) or (n_runs, p) array, optional
        sigma of each accelerometer's white noise in m/s^2, for the std fields. None (the default):
        estimated from the samples, per run and accelerometer, by the one-cart path's estimator
        (:func:`estimated_noise_std`, the identifier's: 4th divided differences of each
        accelerometer's samples, the force's share subtracted through ``system``; NaN with fewer
        than 40 samples).
    std : bool, optional
        False: no sigma and no variance (the std fields, ``cov_x_xdot``, ``noise_std`` and
        ``std_exact`` None), at no cost; the estimates the same bit for bit (:func:`estimate`).

    Returns
    -------
    EstimationResult
        ``x_int`` (m*s), ``x`` (m), ``xdot`` (m/s), ``x0`` (m), ``xdot0`` (m/s), each
        (n_samples, c) or (n_runs, n_samples, c); ``bias`` (m/s^2, (..., n_samples, p)) with a
        bias; NaN before eps. The exact standard deviation of each, ``x_int_std`` ... ``xdot0_std``
        (and ``bias_std``), with ``cov_x_xdot`` per cart and the ``noise_std`` they use.

    Raises
    ------
    ValueError
        As :func:`estimate` (the message names the first bad entry, as ``acceleration[1, 17, 0]``),
        or a system so nearly unobservable that no eps is chosen (give a ``config``).
    TypeError
        A ``system`` that is not a :class:`LinearSystem`, a ``config`` that is not a
        :class:`GeneralEstimatorConfig`.

    Examples
    --------
    Two carts (1 kg and 0.5 kg, springs of 4 N/m to the wall and 2 N/m between them), pushed on
    the first, one accelerometer on the second; noise-free samples at 1 kHz for 2 s:

    >>> import numpy as np
    >>> from accfb_mujoco import estimate, from_mechanical
    >>> sys = from_mechanical([[1.0, 0.0], [0.0, 0.5]], [[2.3, -0.3], [-0.3, 0.3]], [[6.0, -2.0], [-2.0, 2.0]],
    ...                       [1.0, 0.0], [[0.0, 1.0]], joint_names=["slide1", "slide2"], output_names=["accel2"])
    >>> h, n = 1e-3, 2000
    >>> t = np.arange(n) * h
    >>> u = np.sin(3.0 * t)  # held from t_k to t_(k+1)
    >>> Phi, Gamma = sys.zoh(h)
    >>> x, acc, truth = np.array([0.1, -0.05, 0.0, 0.0]), np.empty((n, 1)), np.empty((n, 4))
    >>> for k in range(n):
    ...     truth[k] = x
    ...     acc[k] = sys.C @ x + sys.Dy * (u[k - 1] if k else 0.0)  # read under the force before t_k
    ...     x = Phi @ x + Gamma * u[k]
    >>> result = estimate(t, acc, u, system=sys)  # eps = 1.05 s, chosen by conditioning
    >>> result.x.shape, result.x0.shape
    ((2000, 2), (2000, 2))
    >>> bool(np.isnan(result.x[t < 1.0]).all()), bool(np.abs(result.x[-1] - truth[-1, :2]).max() < 1e-9)
    (True, True)
    >>> np.round(result.x0[-1], 9)
    array([ 0.1 , -0.05])

    With white noise of 0.05 m/s^2 on the accelerometer, each estimate's standard deviation:

    >>> noisy = acc + 0.05 * np.random.default_rng(1).standard_normal(acc.shape)
    >>> result = estimate(t, noisy, u, system=sys, noise_std=0.05)
    >>> result.x_std.shape, result.noise_std
    ((2000, 2), array([0.05]))
    >>> print(f"x at 2 s: {result.x[-1, 1]:.4f} m +- {result.x_std[-1, 1]:.1e} m (truth {truth[-1, 1]:.4f} m)")
    x at 2 s: 0.1434 m +- 1.1e-03 m (truth 0.1451 m)

    Without ``noise_std`` sigma is estimated from the samples (here 0.0502 m/s^2).
    """
    if not isinstance(system, LinearSystem):
        raise TypeError(f"system must be a LinearSystem, got {type(system).__name__}")
    if config is not None and not isinstance(config, GeneralEstimatorConfig):
        raise TypeError(f"config must be a GeneralEstimatorConfig, got {type(config).__name__}")
    t_arr, acc, f, shape = _samples(t, acceleration, force, outputs=system.p)
    runs = (1, shape[0]) if len(shape) == 1 else shape
    R, n_samples = runs
    t2 = np.broadcast_to(t_arr, runs)
    a2 = np.broadcast_to(acc, (*runs, system.p))
    f2 = np.broadcast_to(f, runs)
    if (t2 == t2[:1]).all():  # one clock for every run: estimate them together
        groups = [np.arange(R)]
    else:
        groups = [np.array([r]) for r in range(R)]
    periods = [_period(t2, rows[0]) for rows in groups]
    if config is None:
        try:
            config = recommended_config(system, periods[0])
        except ValueError as exc:
            raise ValueError(f"{exc}: give a config (general_estimator.choose_config has a fallback)") from None
    _check_steps(t2, config)
    _check_std(std, noise_std)
    if not std and config.auto:
        raise ValueError('eps="auto" starts each estimate by its standard deviation: it needs std=True')
    c, p = system.c, system.p
    names = (*FIELDS, *STD_FIELDS, "cov_x_xdot") if std else FIELDS
    out = {name: np.full((R, n_samples, c), np.nan) for name in names}
    bias = np.full((R, n_samples, p), np.nan) if config.bias else None
    bias_std = np.full((R, n_samples, p), np.nan) if config.bias and std else None
    held = np.concatenate([np.zeros((R, 1)), f2[:, :-1]], axis=1)  # row 0 was read under no force
    if not std:
        sigma = None
    elif noise_std is None:  # from the samples, per accelerometer: the one-cart path's (the identifier's) estimator
        sigma = np.full((R, p), np.nan)
        for rows in groups:
            for j in range(p):
                sigma[rows, j] = estimated_noise_std(t2[rows[0]], a2[rows][:, :, j], held[rows], system, j)
    else:
        sigma = noise_levels(noise_std, R, p)
    known = np.isfinite(sigma).all(axis=1) if std else None  # fewer than 40 samples: no sigma, no std
    exact = np.ones(R, dtype=bool)
    notes: list[str] = []  # eps "auto": the runs that never reached max_std, or whose estimate was given up
    with np.errstate(all="ignore"):  # an overflow is reported below, in one error
        for rows, h in zip(groups, periods, strict=True):
            noise = np.nan_to_num(sigma[rows]) if std else None
            est = GeneralEstimator(system, h, config, n_runs=len(rows), noise_std=noise)
            times, a_rows, u_rows = t2[rows[0]], a2[rows], held[rows]
            for k in range(n_samples):
                e = est.update(float(times[k]), a_rows[:, k], u_rows[:, k])
                if e is None:
                    continue
                out["x"][rows, k], out["xdot"][rows, k] = e.x, e.xdot
                out["x0"][rows, k], out["xdot0"][rows, k] = e.x0, e.xdot0
                out["x_int"][rows, k] = e.x_int
                if bias is not None:
                    bias[rows, k] = e.bias
                if not std:
                    continue
                s = est.std
                for name in FIELDS:
                    out[f"{name}_std"][rows, k] = getattr(s, name)
                out["cov_x_xdot"][rows, k] = s.cov_x_xdot
                if bias is not None:
                    bias_std[rows, k] = s.bias
            if std:
                exact[rows] = est.std.exact
            if note := (est.auto_warning() if config.auto else None):
                notes.append(note)
    if std:
        gated = (*FIELDS, *STD_FIELDS, "cov_x_xdot") if config.auto else (*STD_FIELDS, "cov_x_xdot")
        for a in (*(out[name] for name in gated), bias_std, bias if config.auto else None):
            if a is not None:
                a[~known] = np.nan  # no sigma: no std (and with eps "auto", no estimate used)
    for name, a in [*((f, out[f]) for f in FIELDS), ("bias", bias)]:
        if a is not None and np.isinf(a).any():
            r, k, _ = np.argwhere(np.isinf(a))[0]
            raise ValueError(
                f"the estimate of {name} is not a finite number at t = {t2[r, k]:g} s (run {r}): it overflowed "
                "double precision; the system or the samples are beyond the estimator's range"
            )

    def shaped(a: np.ndarray) -> np.ndarray:
        a = a.reshape((*shape, a.shape[-1]))
        a.setflags(write=False)
        return a

    t_out = np.array(np.broadcast_to(t_arr, shape))
    t_out.setflags(write=False)
    dropped = np.isnan(np.broadcast_to(acc, (*shape, p))).copy()
    dropped.setflags(write=False)
    return EstimationResult(
        t=t_out,
        **{name: shaped(out[name]) for name in FIELDS},
        bias=None if bias is None else shaped(bias),
        dropped=dropped,
        joints=joint_names(system),
        sensors=tuple(system.output_names),
        config=config,
        **{name: shaped(out[name]) if std else None for name in (*STD_FIELDS, "cov_x_xdot")},
        bias_std=None if bias_std is None else shaped(bias_std),
        noise_std=None if not std else _frozen(sigma[0] if len(shape) == 1 else sigma),
        std_exact=None if not std else bool(exact[0]) if len(shape) == 1 else _frozen(exact),
        warning=_auto_warning(notes, groups),
    )


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a)
    a.setflags(write=False)
    return a


# Evenly spaced: every t_k within this fraction of a period of t_0 + k h (the general estimator's own tolerance)
UNIFORM = 1e-6


def _period(t: np.ndarray, r: int) -> float:
    """The tables' sample period in s for run r's times: the period of an even grid, else the median step.

    The general estimator takes any strictly increasing times; on an even grid it reads per-age
    tables, off it each window computes its own step (slower, as exact).
    """
    row = t[r]
    h = float(row[-1] - row[0]) / (row.size - 1)
    if np.all(np.abs(row - (row[0] + h * np.arange(row.size))) <= UNIFORM * h):
        return h
    return float(np.median(np.diff(row)))


def _real(name: str, value) -> float:
    """A plant coefficient as a float: a real scalar (one plant for every run), or a ValueError naming it."""
    arr = _real_array(name, value)
    if arr.ndim != 0:
        raise ValueError(f"{name} must be one real number (one plant for every run), got an array of shape {arr.shape}")
    return float(arr)


def _check_steps(t: np.ndarray, config: EstimatorConfig) -> None:
    """Every sample interval must be shorter than t_max: a window must hold at least two samples."""
    steps = np.diff(t, axis=-1)
    long = np.argwhere(steps >= config.t_max)
    if long.size:
        i = tuple(long[0])
        where = ", ".join(str(int(j)) for j in i[:-1]) + (", " if len(i) > 1 else "")
        raise ValueError(
            f"t[{where}{i[-1] + 1}]: the step of {steps[i]:.6g} s from the sample before is not shorter than "
            f"t_max = {config.t_max:g} s: a window would end before its next sample (raise t_max)"
        )


def _check_finite(t: np.ndarray, out: dict, config: EstimatorConfig, plant: tuple, acc: np.ndarray) -> None:
    """Refuse estimates that overflowed: an infinite value anywhere, or no value where the first window has one.

    From eps to t_max after the first sample every run has an estimate (dropped samples are
    predicted), so a NaN there is an overflow too, never "no estimate yet" (with eps "auto", where the
    position std is unknown or above max_std, no estimate is one: only infinities count there).
    """
    age = t - t[:, :1]
    first = (age >= config.eps * (1 + 1e-9)) & (age < config.t_max * (1 - 1e-9))
    if config.auto:
        first = np.isfinite(out["x_std"]) & first
    for name in FIELDS:
        a = out[name]
        bad = np.isinf(a) | (np.isnan(a) & first)
        if bad.any():
            r, k = np.argwhere(bad)[0]
            m, c, k_ = plant
            worst = np.nanmax(np.abs(acc)) if np.isfinite(acc).any() else np.nan
            raise ValueError(
                f"the estimate of {name} is not a finite number at t = {t[r, k]:g} s (run {r}): it overflowed double "
                f"precision; the plant (m = {m:g} kg, c = {c:g} N*s/m, k = {k_:g} N/m) or the samples "
                f"(|acceleration| up to {worst:.3g} m/s^2) are beyond the estimator's range"
            )


def _real_array(name: str, a) -> np.ndarray:
    """``a`` as a float array, or a ValueError naming the argument for what cannot be read faithfully.

    A ``timedelta64`` array is converted to seconds (its unit is in its dtype); complex, object,
    string and masked arrays, and objects that are not arrays (a generator), are refused.
    """
    if isinstance(a, np.ma.MaskedArray):
        raise ValueError(f"{name}: a masked array is not accepted; fill it first (NaN marks a dropped acceleration)")
    try:
        arr = np.asarray(a)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be an array of real numbers: {exc}") from None
    if arr.dtype.kind == "m":  # timedelta64: its unit says how many seconds a count is
        if np.datetime_data(arr.dtype)[0] == "generic":
            raise ValueError(
                f"{name}: durations with no unit ({arr.dtype}) cannot be read as seconds: give them a unit"
            )
        return arr / np.timedelta64(1, "s")
    if arr.dtype.kind == "b":
        raise ValueError(f"{name} must be an array of real numbers, got booleans")
    if arr.dtype.kind in "iu" and arr.size and np.max(np.abs(arr.astype(float))) > 2.0**53:
        raise ValueError(f"{name} holds integers beyond 2^53, which a float64 cannot tell apart")
    if arr.dtype.kind not in "biuf":
        what = type(a).__name__ if arr.dtype.kind == "O" else f"dtype {arr.dtype}"
        raise ValueError(f"{name} must be an array of real numbers, got {what}")
    return arr.astype(float, copy=False)


def _samples(
    t, acceleration, force, outputs: int | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[int, ...]]:
    """The three sample arrays as floats, checked; and the shape (n_samples,) or (n_runs, n_samples) of the runs.

    Each is (n_samples,) or (n_runs, n_samples), with one n_samples for all three and one n_runs
    for those that are 2-D: a 1-D array serves every run. Nothing else is broadcast (an
    (n_samples, 1) column would otherwise become n_samples x n_samples runs). With ``outputs`` = p,
    the acceleration has a last axis of p accelerometers: (n_samples, p) or (n_runs, n_samples, p).
    """
    names = ("t", "acceleration", "force")
    arrays = []
    for name, a in zip(names, (t, acceleration, force), strict=True):
        arr = _real_array(name, a)
        extra = 1 if name == "acceleration" and outputs is not None else 0
        if arr.ndim - extra not in (1, 2) or (extra and arr.shape[-1] != outputs):
            if extra:
                raise ValueError(
                    f"acceleration must have shape (n_samples, {outputs}) or (n_runs, n_samples, {outputs}): "
                    f"a column per accelerometer of the system, got {arr.shape}"
                )
            raise ValueError(f"{name} must have shape (n_samples,) or (n_runs, n_samples), got {arr.shape}")
        arrays.append(arr)
    t_arr, acc, f = arrays
    core = [t_arr.shape, acc.shape[:-1] if outputs is not None else acc.shape, f.shape]
    samples = {c[-1] for c in core}
    runs = {c[0] for c in core if len(c) == 2}
    if len(samples) > 1 or len(runs) > 1:
        p = f", {outputs}" if outputs is not None else ""
        raise ValueError(
            f"t, acceleration and force have shapes {t_arr.shape}, {acc.shape}, {f.shape}: each must be "
            f"(n_samples,) or (n_runs, n_samples) (acceleration (n_samples{p}) or (n_runs, n_samples{p})), "
            "with the same n_samples and n_runs"
        )
    shape = (*runs, *samples)
    if 0 in shape:
        raise ValueError(f"need at least 2 samples and 1 run, got shape {shape}")

    def where(column: str, index: tuple) -> str:
        given = {"t": t_arr, "acceleration": acc, "force": f}[column]
        if column == "acceleration" and outputs is not None:  # checked with the samples last: (..., p, n)
            index = (*index[:-2], index[-1], index[-2])
        own = tuple(i if n > 1 else 0 for i, n in zip(index[-given.ndim :], given.shape, strict=True))
        return f"{column}[{', '.join(str(int(i)) for i in own)}]"

    if outputs is None:
        acc_checked = np.broadcast_to(acc, shape)
    else:
        acc_checked = np.moveaxis(np.broadcast_to(acc, (*shape, outputs)), -1, -2)
    check_samples(np.broadcast_to(t_arr, shape), acc_checked, np.broadcast_to(f, shape), where)
    return t_arr, acc, f, shape


def _auto_warning(notes: list[str], groups: list) -> str | None:
    """The eps "auto" warnings of the groups of runs as one line (the first group's, with a count)."""
    if not notes:
        return None
    if len(groups) == 1:
        return notes[0]
    return f"{notes[0]} (and in {len(notes) - 1} other clocks' runs)" if len(notes) > 1 else notes[0]


def _run(t, acc, v, plant, config, rows, out, sigma, used, notes=None) -> None:
    """Estimate one clock's runs over whole arrays, with the force held over the interval before each sample.

    ``sigma``: the noise's sigma per run (m/s^2), or None: estimated here, into ``used``; ``used`` None:
    no standard deviations.
    """
    mass, damping, stiffness = plant
    held = np.concatenate([np.zeros((len(rows), 1)), v[:, :-1]], axis=1)  # row 0 was read under no force
    if sigma is None and used is not None:
        model = from_mechanical([[mass]], [[damping]], [[stiffness]], [1.0], [[1.0]])
        used[rows] = estimated_noise_std(t, acc, held * mass, model)
    noise_std = None if used is None else used[rows]
    est = AlgebraicEstimator(mass, damping, stiffness, config, n_runs=len(rows), noise_std=noise_std)
    series = estimate_series(est, t, acc, held)
    if notes is not None and (note := est.auto_warning()):
        notes.append(note)
    for name in out:
        out[name][rows] = series[name]


def estimated_noise_std(
    t: np.ndarray, acceleration: np.ndarray, held_force: np.ndarray, model=None, output: int = 0
) -> np.ndarray:
    """The white noise's sigma in m/s^2 of each run's samples, (n_runs,), as the identifier estimates it.

    One implementation for both: :class:`~.identification.NoiseLevel` (4th divided differences of y
    every 5 samples, less the held force's share; NaN with fewer than 40 samples), the identifier's
    own. ``held_force`` (n_runs, n_samples): the force in N each sample was read under. ``model``:
    the plant (a LinearSystem, read by its accelerometer ``output``), as the estimates know it: the
    force's share is then subtracted exactly, unbiased in a closed loop whose force answers the
    noise; None: regressed, as the identifier does (it does not know the plant).
    """
    noise = NoiseLevel(acceleration.shape[0], model=model, output=output)
    read_all = np.isfinite(acceleration)
    everywhere = read_all.all(axis=0)
    for k in range(t.size):
        noise.take(float(t[k]), acceleration[:, k], held_force[:, k], read_all[:, k], bool(everywhere[k]))
    return np.sqrt(noise.variance())


def _noise_std(noise_std, n_runs: int) -> np.ndarray | None:
    """The given sigma per run (m/s^2), checked; None to estimate it."""
    if noise_std is None:
        return None
    sigma = _real_array("noise_std", noise_std).reshape(-1)
    if sigma.size == 1:
        sigma = np.full(n_runs, sigma[0])
    if sigma.size != n_runs or not np.all(np.isfinite(sigma) & (sigma >= 0)):
        raise ValueError(f"noise_std must be one sigma >= 0 m/s^2, or one per run ({n_runs}), got {noise_std!r}")
    return sigma


def identify(t, acceleration, force, *, config: IdentifierConfig | None = None) -> Identification:
    r"""Identify m, c, k (and an accelerometer bias) from acceleration samples and the known force.

    The plant is m xddot + c xdot + k x = u, the force u held constant between samples, paired
    with the samples as in :func:`estimate` (row k's force acts from t_k until t_(k+1)). Every
    sample is used; the result is the identification with all of them
    (:class:`~accfb_mujoco.numerics.identification.Identifier`, equations (ID-1) to (ID-5) in its
    module). The force must excite the plant: with u = 0 the scale of (m, c, k) is not in the data.

    Parameters
    ----------
    t : array_like, shape (n_samples,) or (n_runs, n_samples)
        Sample times in s, strictly increasing along the last axis; irregular steps are allowed.
    acceleration : array_like, shape (n_samples,) or (n_runs, n_samples)
        Measured acceleration in m/s^2 at each t_k. NaN is a dropped sample (not the first).
    force : array_like, shape (n_samples,) or (n_runs, n_samples)
        Force in N applied from t_k until t_(k+1); finite.
    config : IdentifierConfig, optional
        Window, memory, whether to identify a bias (``IdentifierConfig(bias=True)``), trust bounds.

    Returns
    -------
    Identification
        ``mass`` (kg), ``damping`` (N*s/m), ``stiffness`` (N/m), their standard errors
        ``mass_std``, ``damping_std``, ``stiffness_std`` and ``covariance`` (3 x 3, from the noise,
        (ID-5)), ``bias`` and ``bias_std`` (m/s^2) with a bias, ``noise_std`` (the samples' sigma in
        m/s^2, estimated from them), ``condition`` and ``excited`` (whether the estimate is
        trusted). Each is a scalar for 1-D inputs and has shape (n_runs,) for 2-D ones
        (``covariance`` (n_runs, 3, 3)).

    Raises
    ------
    ValueError
        As :func:`estimate`, naming the first bad entry.

    Examples
    --------
    A forced slider (m = 1 kg, c = 2 N*s/m, k = 4 N/m) sampled at 1 kHz for 3 s, simulated exactly
    with :class:`~accfb_mujoco.numerics.statespace.LinearSystem`:

    >>> import numpy as np
    >>> from accfb_mujoco import from_mechanical, identify
    >>> sys = from_mechanical([[1.0]], [[2.0]], [[4.0]], [1.0], [[1.0]])
    >>> h = 1e-3
    >>> t = np.arange(3001) * h
    >>> u = np.sin(3.0 * t) + 0.5 * np.sin(7.0 * t)  # held from t_k to t_(k+1)
    >>> Phi, Gamma = sys.zoh(h)
    >>> x, acc = np.zeros(2), np.empty_like(t)
    >>> for k in range(t.size):
    ...     acc[k] = sys.C[0] @ x + sys.Dy[0] * (u[k - 1] if k else 0.0)  # read under the force before t_k
    ...     x = Phi @ x + Gamma * u[k]
    >>> found = identify(t, acc, u)
    >>> print(f"m = {found.mass:.5f} kg, c = {found.damping:.5f} N*s/m, k = {found.stiffness:.5f} N/m")
    m = 1.00000 kg, c = 2.00000 N*s/m, k = 4.00000 N/m
    >>> bool(found.excited)
    True
    """
    t_arr, acc, f, shape = _samples(t, acceleration, force)
    config = config if config is not None else IdentifierConfig()
    if not isinstance(config, IdentifierConfig):
        raise TypeError(f"config must be an IdentifierConfig, got {type(config).__name__}")
    runs = (1, shape[0]) if len(shape) == 1 else shape
    t2 = np.broadcast_to(t_arr, runs)
    a2 = np.broadcast_to(acc, runs)
    f2 = np.broadcast_to(f, runs)
    held = np.concatenate([np.zeros((runs[0], 1)), f2[:, :-1]], axis=1)  # row 0 was read under no force
    if (t2 == t2[:1]).all():  # one clock for every run: identify them together
        groups = [np.arange(runs[0])]
    else:
        groups = [np.array([r]) for r in range(runs[0])]
    parts = []
    scale = (
        f"|acceleration| up to {np.nanmax(np.abs(a2)):.3g} m/s^2, |force| up to {np.max(np.abs(f2)):.3g} N, "
        f"t up to {np.max(np.abs(t2)):.3g} s"
    )
    with np.errstate(all="ignore"):  # an overflow is one error below, not a flood of numpy's warnings
        for rows in groups:
            ident = Identifier(config, n_runs=len(rows))
            times, last = t2[rows[0]], runs[1] - 1
            try:
                for k in range(runs[1]):
                    found = ident.update(times[k], a2[rows, k], held[rows, k], solve=k == last)
            except np.linalg.LinAlgError:
                raise ValueError(
                    f"the identification overflowed double precision: the samples ({scale}) are beyond its range"
                ) from None
            if np.isinf(np.concatenate([found.mass, found.damping, found.stiffness])).any():
                raise ValueError(f"the identified m, c or k is infinite: the samples ({scale}) are beyond its range")
            parts.append((rows, found))
    order = np.concatenate([rows for rows, _ in parts])
    merged = {}
    for item in dataclasses.fields(Identification):
        values = [getattr(found, item.name) for _, found in parts]
        if values[0] is None:
            merged[item.name] = None
            continue
        stacked = np.concatenate(values)[np.argsort(order)]
        merged[item.name] = stacked[0] if len(shape) == 1 else stacked
    return Identification(**merged)
