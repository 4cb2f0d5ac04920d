"""The estimator of a run, made from its scenario and plant: one factory, outside the loop that runs it.

The closed loop (:func:`~accfb_mujoco.simulation.loop.run_batch`) runs any estimator through one
protocol, :class:`LoopEstimator`: ``step(t, y, u)`` takes the samples y read at t and the force u
in N held over the interval that ends at t, and returns the estimate as the loop records it, per
run and in the order of :data:`~accfb_mujoco.simulation.loop.ESTIMATE_ROW` (x_int, x, xdot, x0,
xdot0, window_x0, window_xdot0 each one value per cart, window_start, bias one per
accelerometer), or None before the first estimate; an estimator with ``error_bars`` appends its
predicted standard deviations in the order of :data:`~accfb_mujoco.simulation.loop.STD_ROW`
(x_int, x, xdot, x0, xdot0 per cart, bias per accelerometer, the covariance of x and xdot per
cart). :func:`loop_estimator` wraps an estimator in it:

- on a one-cart plant (the slider), any object with the slider estimators' ``update(t, y, v)``,
  v = u/m with the plant's m, arrays (n_runs,) (the algebraic estimator through its
  ``update_values``: plain floats for a single run);
- on a chain (or a :class:`~accfb_mujoco.numerics.general_estimator.GeneralEstimator` on any
  plant), any object with the general estimator's ``update(t, y, u)``, y (n_runs, p), u in N.

:func:`make_estimator` builds the scenario's: on a one-cart plant, the algebraic estimator of the
scenario's equation set, the general estimator of any linear plant (``equations="general"``), or
the self-tuning estimator (``identify``, whose identification the loop records); on a chain, the
general estimator of the plant's linear model with the tunables of :func:`estimator_config`.
Given the noise sigma (above 0, and the scenario's ``error_bars``), every one of them carries its
standard deviations, and the loop records them: the slider's algebraic estimator
(:mod:`accfb_mujoco.numerics.uncertainty`), the general estimator on a chain or on the slider
(``equations="general"``, :mod:`accfb_mujoco.numerics.general_uncertainty`), and the self-tuning
estimator (:mod:`accfb_mujoco.numerics.selftuning_uncertainty`: the noise's share with the model in
use, plus the identified model's own uncertainty propagated to first order).

Run:  python -c "from accfb_mujoco.simulation import estimators as e, plant, scenario as s
      print(e.make_estimator(plant.load_plant(), s.Scenario(), 1))"
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..numerics.estimator import AlgebraicEstimator, Estimate
from ..numerics.general_estimator import GeneralEstimator, GeneralEstimatorConfig, recommended_config
from ..numerics.general_slider import GENERAL, GeneralSliderEstimator
from ..numerics.identification import Identification
from ..numerics.runs import array, values
from ..numerics.selftuning import NormalisedInput, SelfTuningConfig, SelfTuningEstimator
from ..numerics.selftuning_uncertainty import std_rows
from .plant import Plant
from .scenario import Scenario, SettingError, control_steps


class LoopEstimator:
    """The loop's estimator protocol: ``step(t, y, u)`` -> the estimate's row values, or None.

    ``tuner`` is the self-tuning estimator behind it (whose identification the loop records), or
    None; ``dropped`` the samples each run's estimator replaced (chains: recorded in the run's
    configuration). Subclasses: one per estimator convention (see the module docstring).
    """

    tuner: SelfTuningEstimator | None = None
    error_bars = False  # whether step's row carries the predicted standard deviations after the estimate

    def step(self, t: float, y, u) -> tuple | None:  # pragma: no cover - the protocol
        raise NotImplementedError

    def defer(self) -> bool:
        """Asked by a loop that hands its rows over a block at a time: whether the standard deviations
        are then left out of ``step``'s rows (placeholders) and set for the whole block by
        ``fill_std(rows)`` before it is handed over. By default not: a live loop never asks."""
        return False

    def identification(self) -> tuple | None:
        """The tuner's latest solution as per-run values (mass, damping, stiffness, bias, excited), or None."""
        ident = self.tuner.identification
        return None if ident is None else _identification(ident)

    @property
    def dropped(self) -> np.ndarray:
        return self.estimator.dropped


class _Values(LoopEstimator):
    """The algebraic estimator of one cart, through ``update_values(t, y, v)`` on per-run values;
    with its standard deviations (made with ``noise_std``) appended, through ``std_values()``."""

    def __init__(self, estimator, mass: float, error_bars: bool | None = None) -> None:
        self.estimator = estimator
        update = estimator.update_values
        # recorded when asked, or by default when it was made with noise_std (it then carries the
        # covariance of its noise state, numerics/uncertainty.py)
        carries = getattr(estimator, "_variance", None) is not None
        self.error_bars = carries if error_bars is None else error_bars and carries

        self._mass = mass
        if self.error_bars:
            std = estimator.std_values

            def step(t: float, y, u) -> tuple | None:
                e = update(t, y, u / mass)
                return None if e is None else e + std()

        else:

            def step(t: float, y, u) -> tuple | None:  # a closure: a single run's step has few calls to spare
                return update(t, y, u / mass)

        self.step = step

    def defer(self) -> bool:
        """A batch loop that records the rows a block at a time (:func:`~.loop.run_batch`) asks for the
        block's standard deviations at once (:meth:`fill_std`): the drops of a block are then taken at
        once. Only a batch with error bars, eps fixed; returns whether it does."""
        est = self.estimator
        if not (self.error_bars and est.n_runs > 1 and getattr(est, "_gate", None) is None):
            return False
        est.defer_std()
        update, mass = est.update_values, self._mass

        def step(t: float, y, u) -> tuple | None:
            return update(t, y, u / mass)

        self.step = step
        return True

    def fill_std(self, rows) -> None:
        """The standard deviations of the block's rows (``_Rows`` of the loop), after :meth:`defer`."""
        rows.put_std(self.estimator.take_std())


class _Normalised(LoopEstimator):
    """Any one-cart estimator with ``update(t, y, v)`` on arrays (n_runs,), v = u/m; with its
    standard deviations appended (STD_ROW) when it carries them (``carries_std``, read as ``std``)."""

    def __init__(self, estimator, mass: float, n_runs: int) -> None:
        self.estimator, self._mass, self._n = estimator, mass, n_runs
        self.tuner = identifier(estimator)
        self.error_bars = bool(getattr(estimator, "carries_std", False))
        self._parts: list = []  # deferred: what each row's std is made from (std_parts), None without an estimate
        self._defer = False

    def defer(self) -> bool:
        """A loop that records the rows a block at a time (:func:`~.loop.run_batch`) asks for the block's
        standard deviations at once (:meth:`fill_std`): with error bars, of an estimator that keeps what
        they are made from (the self-tuning one, eps fixed). Returns whether it does."""
        self._defer = self.error_bars and bool(getattr(self.estimator, "defers_std", False))
        return self._defer

    def step(self, t: float, y, u) -> tuple | None:
        n = self._n
        e = self.estimator.update(t, array(y, n), array(u / self._mass, n))
        if self._defer:
            self._parts.append(None if e is None else self.estimator.std_parts())
            return None if e is None else _per_run(e) + _LATER
        if e is None:
            return None
        if self.error_bars:
            return _per_run(e) + _std_per_run(self.estimator.std)
        return _per_run(e)

    def fill_std(self, rows) -> None:
        """The standard deviations of the block's rows (``_Rows`` of the loop), made at once (after :meth:`defer`)."""
        parts, self._parts = self._parts, []
        made = std_rows(parts, self._n)  # (rows, 7, runs), sigma included
        rows.put_std(tuple(made[:, f] for f in range(7)))


class _General(LoopEstimator):
    """An estimator of a chain of c carts with the general estimator's ``update(t, y, u)``.

    On a one-cart plant (``scalar``) it takes and gives the slider's per-run values (floats for a
    single run), as the loop carries them there.
    """

    def __init__(self, estimator, c: int, scalar: bool, n_runs: int, error_bars: bool | None = None) -> None:
        self.estimator, self._c, self._scalar, self._n = estimator, c, scalar, n_runs
        # made with noise_std (a chain's): its standard deviations follow the estimate (STD_ROW), unless
        # error_bars is False (eps "auto" needs the std to decide, --no-error-bars records none)
        carries = not scalar and getattr(estimator, "_var", None) is not None
        self.error_bars = carries if error_bars is None else error_bars and carries

    def step(self, t: float, y, u) -> tuple | None:
        if self._scalar:
            y, u = array(y, self._n)[:, None], array(u, self._n)
        e = self.estimator.update(t, y, u)
        if e is None:
            return None
        c, x, x0, w0 = self._c, e.state, e.state0, e.window_state0
        bias = np.nan if e.bias is None else e.bias
        row = (e.x_int, x[:, :c], x[:, c:], x0[:, :c], x0[:, c:], w0[:, :c], w0[:, c:])
        if not self._scalar:
            if self.error_bars:
                return (*row, e.window_start, bias, *_std_row(self.estimator.std))
            return (*row, e.window_start, bias)
        bias = bias if e.bias is None else values(bias[:, 0])
        return (*(values(a[:, 0]) for a in row), e.window_start, bias)

    def std_row_for(self, sigma) -> tuple:
        """A chain's std values of the latest row (the loop's STD_ROW) for the accelerometers' noise sigma
        ``sigma`` (p,) in m/s^2 instead of the estimator's own (``GeneralEstimator.std_for``: the same
        bits as an estimator made with it); with error bars only."""
        return _std_row(self.estimator.std_for(sigma))


def _std_row(s) -> tuple:
    """A chain's :class:`~accfb_mujoco.numerics.general_uncertainty.GeneralEstimateStd` as the loop's STD_ROW values."""
    return (s.x_int, s.x, s.xdot, s.x0, s.xdot0, np.nan if s.bias is None else s.bias, s.cov_x_xdot)


def loop_estimator(plant: Plant, estimator, n_runs: int) -> LoopEstimator:
    """``estimator`` in the loop's protocol on ``plant`` (as it is if it already has it)."""
    if isinstance(estimator, LoopEstimator):
        return estimator
    if not plant.scalar or isinstance(estimator, GeneralEstimator):
        return _General(estimator, plant.system.c, plant.scalar, n_runs)
    if isinstance(estimator, AlgebraicEstimator):  # its per-run values: floats for a single run
        return _Values(estimator, plant.params.mass)
    return _Normalised(estimator, plant.params.mass, n_runs)


def make_estimator(plant: Plant, sc: Scenario, n_runs: int, sigma=None) -> LoopEstimator:
    """The loop's estimator of ``sc`` on ``plant``, for ``n_runs`` runs (see the module docstring).

    ``sigma``: the simulation's noise sigma in m/s^2 (one value, or per accelerometer), which
    eps="auto" (``sc.estimator.max_std``) needs: it is the estimator's noise_std then.

    On a one-cart plant the self-tuning estimator, which takes newtons, is fed through
    ``NormalisedInput`` with the plant's m, as the other slider estimators are fed v = u/m.
    Above 0, with the scenario's ``error_bars``, ``sigma`` is also the noise every estimator carries
    its standard deviations for, and the loop records them; None (a rig's sensor of unstated sigma):
    only the self-tuning estimator carries them, for the sigma its identifier estimates.
    """
    if not plant.scalar:
        check_chain(sc)
        bars = error_bar_sigma(sc, sigma)
        noise_std = None if bars is None else np.asarray(sigma, dtype=float)
        if sc.estimator.max_std is not None:  # eps "auto" decides from the std, whatever error_bars says
            noise_std = _auto_sigma(sigma)
        chain = make_chain_estimator(plant, sc, n_runs, noise_std=noise_std)
        return _General(chain, plant.system.c, plant.scalar, n_runs, error_bars=bars is not None)
    p = plant.params
    _, _, h = control_steps(sc, p.timestep)
    if sc.identify:
        bars = error_bar_sigma(sc, sigma)
        if sigma is None and sc.error_bars:  # a rig's sensor, its sigma not stated: the identifier's estimate
            bars = "estimated"
        noise_std = bars
        if sc.estimator.max_std is not None:  # eps "auto" decides from the std, whatever error_bars says
            noise_std = "estimated" if sigma is None else float(np.max(np.atleast_1d(sigma)))  # a rig: the sigma-hat
        tuner = SelfTuningEstimator(
            *sc.prior(p), SelfTuningConfig(estimator=sc.estimator_config()), n_runs=n_runs, noise_std=noise_std
        )
        looped = loop_estimator(plant, NormalisedInput(tuner, p.mass), n_runs)  # the loop passes u/m: back to u
        looped.error_bars = looped.error_bars and bars is not None  # eps "auto" alone: its std not recorded
        return looped
    if sc.equations == GENERAL:
        bars = error_bar_sigma(sc, sigma)
        noise_std = bars
        if sc.estimator.max_std is not None:  # eps "auto" decides from the std, whatever error_bars says
            noise_std = float(np.max(np.atleast_1d(_auto_sigma(sigma))))
        est = GeneralSliderEstimator(
            p.mass,
            p.damping,
            p.stiffness,
            h,
            sc.general_config(),
            n_runs,
            noise_std=noise_std,
            error_bars=bars is not None,
        )
    else:
        cfg = sc.estimator_config()
        bars = error_bar_sigma(sc, sigma)
        noise_std = bars
        if cfg.auto:
            noise_std = float(np.max(np.atleast_1d(_auto_sigma(sigma))))
        est = AlgebraicEstimator.normalised(p.a, p.b, cfg, n_runs=n_runs, noise_std=noise_std)
        return _Values(est, p.mass, error_bars=bars is not None)  # eps "auto" alone: its std not recorded
    return loop_estimator(plant, est, n_runs)


def _auto_sigma(sigma) -> np.ndarray:
    """The noise's sigma in m/s^2 that eps "auto" needs, or the one-line refusal of a run that does not know it."""
    if sigma is None:  # a rig's sensor: its sigma is not known here
        raise SettingError(
            "max_std", "eps 'auto' needs the accelerometer noise's sigma in m/s^2, which this run does not know"
        )
    return np.asarray(sigma, dtype=float)


def error_bar_sigma(sc: Scenario, noise_std) -> float | None:
    """The sigma in m/s^2 the slider's estimator carries its standard deviations for: the noise's,
    when above 0 and the scenario has ``error_bars``; None (off: nothing computed) otherwise."""
    if noise_std is None or not sc.error_bars:
        return None
    sigma = float(np.max(np.asarray(noise_std, dtype=float)))
    return sigma if sigma > 0 else None


def identifier(estimator) -> SelfTuningEstimator | None:
    """The self-tuning estimator behind ``estimator`` (whose identification a run records), or None."""
    if isinstance(estimator, LoopEstimator):
        return estimator.tuner
    inner = getattr(estimator, "estimator", None)
    return inner if isinstance(inner, SelfTuningEstimator) else None


def check_chain(sc: Scenario) -> None:
    """Refuse the scenario's settings that a chain's loop does not honour (they must keep their defaults)."""
    if sc.equations != GENERAL:
        raise SettingError("equations", f"a chain of carts runs the '{GENERAL}' estimator, not {sc.equations!r}")
    if len(set(sc.poles)) != 1:
        raise SettingError(
            "poles", "a chain's flat-output tracking places its n + 1 poles at one value: give equal poles"
        )
    defaults = Scenario(equations=GENERAL)
    ignored = ("law", "reference", "probe_rms", "x0", "xdot0", "identify")
    changed = [name for name in ignored if getattr(sc, name) != getattr(defaults, name)]
    if changed:
        raise SettingError(changed[0], f"a chain's loop does not honour {', '.join(changed)}")


def estimator_config(plant: Plant, sc: Scenario) -> GeneralEstimatorConfig:
    """The general estimator's tunables of a run on ``plant``: the scenario's eps, t_max and windows,
    or, with both None, chosen by conditioning for the plant at the control period; a bias per
    accelerometer is estimated when the scenario has ``accel_bias``."""
    _, _, h = control_steps(sc, plant.params.timestep)
    if sc.eps is None or sc.t_max is None:
        cfg = recommended_config(plant.system, h, bias=bool(sc.accel_bias))
        if sc.estimator.max_std is None:
            return cfg
        return replace(cfg, eps=sc.eps, max_std=sc.estimator.max_std)  # eps "auto": its guard, t_max conditioned
    return sc.general_config(bias=bool(sc.accel_bias))


def make_chain_estimator(
    plant: Plant, sc: Scenario, n_runs: int, config: GeneralEstimatorConfig | None = None, noise_std=None
) -> GeneralEstimator:
    """The general estimator of ``plant``'s linear model, for ``n_runs`` runs, with ``config``
    (default: :func:`estimator_config`'s, which may cost a conditioning search); ``update(t, y, u)``
    takes the readings (n_runs, p) and the force in N. ``noise_std`` (p,) in m/s^2: it carries the
    standard deviations of its estimates for that noise."""
    _, _, h = control_steps(sc, plant.params.timestep)
    cfg = estimator_config(plant, sc) if config is None else config
    if not sc.duration > cfg.eps:
        raise ValueError(f"duration {sc.duration:g} s must exceed eps = {cfg.eps:g} s, or no estimate would exist")
    return GeneralEstimator(plant.system, h, cfg, n_runs, noise_std=noise_std)


_LATER = (float("nan"),) * 7  # a deferred row's standard deviations, set with its block's (fill_std)


def _per_run(e: Estimate) -> tuple:
    """An :class:`Estimate` of one cart as per-run values, in the order of the loop's row."""
    return tuple(
        values(getattr(e, name)) for name in ("x_int", "x", "xdot", "x0", "xdot0", "window_x0", "window_xdot0")
    ) + (
        e.window_start,
        float("nan") if e.bias is None else values(e.bias),
    )


def _std_per_run(s) -> tuple:
    """An ``EstimateStd`` of one cart as per-run values, in the order of the loop's STD_ROW."""
    bias = float("nan") if s.bias is None else values(s.bias)
    return tuple(values(getattr(s, name)) for name in ("x_int", "x", "xdot", "x0", "xdot0")) + (
        bias,
        values(s.cov_x_xdot),
    )


def _identification(ident: Identification) -> tuple:
    """The identification's recorded fields as per-run values (mass, damping, stiffness, bias,
    excited, then the standard errors of mass, damping, stiffness and bias: the square roots of its
    covariance's diagonal, and its bias_std)."""
    nan = float("nan")
    bias = nan if ident.bias is None else values(ident.bias)
    bias_std = nan if ident.bias_std is None else values(ident.bias_std)
    se = np.sqrt(np.diagonal(ident.covariance, axis1=1, axis2=2))  # (n_runs, 3); NaN before any estimate
    return (
        values(ident.mass),
        values(ident.damping),
        values(ident.stiffness),
        bias,
        values(ident.excited),
        *(values(se[:, i]) for i in range(3)),
        bias_std,
    )
