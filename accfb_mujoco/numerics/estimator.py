r"""The algebraic state estimator: running moments of the measured acceleration, then P^-1 q.

Delpoux et al. (CDC 2013), eqs. (1)-(11), and the other equation sets of
:mod:`accfb_mujoco.numerics.equations`. The estimator is fed one accelerometer sample at a time, paired
with the normalised force v = u/m that was acting when the sample was taken:

* a digital controller holds u constant over each sample interval (zero-order hold);
* the accelerometer feeds the force straight through, y = b x + a xdot + v, so y jumps by
  Delta v each time the command changes;
* the sample y_k read at t_k was taken with the old command v_{k-1}, and the interval
  [t_{k-1}, t_k] ran with that same command.

So z = y - v = b x + a xdot is continuous, and on every interval y = z + v with v constant.
The moments are advanced interval by interval, O(1) work per sample, never re-integrating the
history: z by a quadrature (:mod:`accfb_mujoco.numerics.quadrature`; the trapezoid is O(h^2)) and the
held force exactly,

.. math::
    \int_{t_{k-1}}^{t_k} \tau^n v\,d\tau = v_{k-1}\,\frac{t_k^{n+1} - t_{k-1}^{n+1}}{n + 1}.

Ignoring the jump instead costs a whole order, O(h).

The parts, one module each:

* :mod:`.config`: the settings (:class:`EstimatorConfig`, its presets and validation) and the output
  (:class:`Estimate`);
* :mod:`.schedule`: when windows start and restart, which one supplies the estimate, the cross-fade;
* :mod:`.windows`: the moments of all windows, stacked in one array, updated by one fused product;
* :mod:`.tables`: the matrices of a step (the interval update K and the solve G), computed for
  many ages at once, and tabled once per process on a uniform grid (the fast path);
* :mod:`.dropout`: dropped (non-finite) samples predicted through the plant model;
* this module: :class:`AlgebraicEstimator`, which runs them sample by sample;
* :mod:`.series`: :func:`~.series.estimate_series`, whole arrays at once, irregular times included.

Everything is vectorised over independent runs: y, v and every estimate have shape (n_runs,).
"""

from __future__ import annotations

import numpy as np

from .config import FADE_FRACTION, Estimate, EstimatorConfig, per_run
from .dropout import DropoutRepair
from .quadrature import make_quadrature
from .schedule import Schedule
from .tables import AgeTables, StepMatrices
from .windows import WindowBank

__all__ = ["FADE_FRACTION", "AlgebraicEstimator", "Estimate", "EstimatorConfig", "per_run"]


class AlgebraicEstimator:
    r"""Estimates int x, x, xdot, x(0) and xdot(0) from acceleration samples and the known force.

    Parameters
    ----------
    a, b : float
        The plant's normalised coefficients, a = -c/m in 1/s and b = -k/m in 1/s^2. b must be
        nonzero: without a spring the position is unobservable from acceleration.
    config : EstimatorConfig
        epsilon, t_max, the equation set, the quadrature and the number of windows.
    n_runs : int
        Number of independent runs estimated at once.
    tabled : bool
        Use the tables of a uniform grid while the samples are uniform (the fast path). False
        computes every step directly, as irregular timestamps do; the results agree to rounding.

    Notes
    -----
    Call :meth:`update` once per sample, in time order. It returns ``None`` while no estimate
    exists: before eps, and with a single window for eps after each restart at t_max. Non-finite
    samples of y are dropped reads (:mod:`.dropout`); the force v must be finite.
    """

    def __init__(self, a: float, b: float, config: EstimatorConfig | None = None, n_runs: int = 1,
                 *, tabled: bool = True):  # fmt: skip
        if not (np.isfinite(a) and np.isfinite(b)):
            raise ValueError(f"plant coefficients must be finite, got a={a}, b={b}")
        if b == 0:
            raise ValueError("b = -k/m is 0: without a spring, position is unobservable from acceleration")
        if n_runs < 1:
            raise ValueError(f"n_runs must be >= 1, got {n_runs}")
        self.a, self.b = float(a), float(b)
        self.config = cfg = config or EstimatorConfig()
        self.n_runs = n_runs
        eq = cfg.equations
        self._mats = mats = StepMatrices(eq, self.a, self.b)
        n, W = mats.n, cfg.windows
        self._quad = make_quadrature(cfg.quadrature, self.a, self.b)
        self._schedule = Schedule(cfg)
        self._bank = WindowBank(W, n_runs, n)
        self._repair = DropoutRepair(self.a, self.b, self._quad, n, n_runs)
        self._tabled = tabled  # tables wanted, and the grid uniform so far
        self._tables: AgeTables | None = None
        self._series = None  # a SeriesMatrices while estimate_series runs (:mod:`.series`)
        self._U = np.zeros((W, n))  # moments of 1 of each slot, off the tables
        self._K = np.zeros((W, 3, 2 * n))  # the step's matrices off the tables; 0 for empty slots
        self._zzv = np.empty((n_runs, 3))  # [z0, z1, v] of the interval
        self._i = {name: eq.index(name) for name in ("x_int", "x", "xdot", "x0", "xdot0")}
        self._i_bias = eq.index("beta") if "beta" in eq.unknowns else None
        self._nan = np.full(n_runs, np.nan)
        self._zeros = np.zeros(n_runs)
        self._run_x0: tuple[np.ndarray, np.ndarray] | None = None  # frozen when window 0 first ends
        self._last: Estimate | None = None
        self._t_prev: float | None = None
        self._z_prev: np.ndarray | None = None

    @property
    def dropped(self) -> np.ndarray:
        """Non-finite samples replaced so far, per run."""
        return self._repair.dropped

    @classmethod
    def from_physical(
        cls, mass: float, damping: float, stiffness: float, config: EstimatorConfig | None = None, n_runs: int = 1
    ) -> AlgebraicEstimator:
        """The estimator for the plant m xddot + c xdot + k x = u, from m in kg, c in N*s/m, k in N/m.

        Feed it the normalised force v = u/m (m/s^2) in :meth:`update`. m must be > 0 and k
        nonzero; all three finite.
        """
        m, c, k = float(mass), float(damping), float(stiffness)
        if not (np.isfinite(m) and m > 0):
            raise ValueError(f"mass must be a finite mass > 0 kg, got {mass}")
        if not np.isfinite(c):
            raise ValueError(f"damping must be a finite value in N*s/m, got {damping}")
        if not (np.isfinite(k) and k != 0):
            raise ValueError(
                f"stiffness must be finite and nonzero in N/m, got {stiffness}: "
                "without a spring, position is unobservable from acceleration"
            )
        return cls(-c / m, -k / m, config, n_runs)

    def update(self, t: float, y: np.ndarray, v: np.ndarray) -> Estimate | None:
        """Take the sample y (m/s^2) read at time t (s), while the normalised force v (m/s^2) acted.

        ``v`` is the command held over the interval that ends at t, which is also the command
        still acting when y was read. Non-finite entries of y are treated as dropped samples.
        """
        return self._update(float(t), per_run(y, self.n_runs), per_run(v, self.n_runs), None)

    def _update(self, t: float, y: np.ndarray, v: np.ndarray, weights) -> Estimate | None:
        """:meth:`update`, with the interval's quadrature weights given (or None: computed here)."""
        if self._t_prev is not None and not t > self._t_prev:
            raise ValueError(f"samples must come in increasing time: got t = {t} s after {self._t_prev} s")
        z = y - v
        if not np.isfinite(z).all():  # a dropped sample, or a bad force
            if not np.isfinite(v).all():
                raise ValueError("the force v must be finite: only samples of y may be dropped")
            z = self._repair.continuous_part(t, y, v, self._t_prev, self._z_prev, self._last)
        elif self._repair.bad_any:
            self._repair.clear()
        sch, bank = self._schedule, self._bank
        K_series = None if self._series is None else self._series.step()

        if self._t_prev is None:  # the first sample starts window 0
            sch.first(t)
            bank.open(0, z, self._zeros)
            self._t_prev, self._z_prev = t, z
            return None

        h = t - self._t_prev
        tables = self._grid(h, max(sch.index) + 1)
        active = sch.advance(t, None if tables is None else tables.h)
        zzv = self._zzv
        zzv[:, 0], zzv[:, 1], zzv[:, 2] = self._z_prev, z, v
        if tables is not None:
            idx = [i if s is not None else 0 for i, s in zip(sch.index, sch.start, strict=True)]
            tables.ensure(max(idx))
            bank.advance(zzv, tables.K[idx])
        elif K_series is not None:
            bank.advance(zzv, K_series)
        else:
            if weights is None:
                weights = self._quad.weights(h, self._mats.n)
            s0 = [sch.prev_age[j] for j in active]
            s1 = [sch.age[j] for j in active]
            K, dU = self._mats.interval(s0, s1, weights)
            self._K[active] = K
            self._U[active] += dU
            bank.advance(zzv, self._K)
        z_prev = self._z_prev
        if self._repair.pending(t):
            z_prev = self._repair.mend(t, z, v, self._t_prev, z_prev, bank, sch.start)

        estimate = self._estimate()
        self._last = estimate

        # restarts (the paper's time reset) and the staggered starts, after this sample's estimate
        for j, restart in sch.resets(t):
            if restart:
                # The ending window, now t_max old, knows int x up to t best: carry its own value.
                ending = self._solution(j)
                if j == 0 and self._run_x0 is None:
                    self._run_x0 = (ending.x0.copy(), ending.xdot0.copy())
                offset = ending.x_int
            else:
                offset = estimate.x_int if estimate is not None else self._zeros
            bank.open(j, z, offset)
            sch.open(j, t)
            self._U[j] = 0.0
            self._K[j] = 0.0
        self._repair.record(z_prev, v, h)  # for the next sample's prediction
        self._t_prev, self._z_prev = t, z
        return estimate

    def _grid(self, h: float, oldest: int) -> AgeTables | None:
        """The tables while the grid is uniform (and the oldest window within them), else None."""
        if not self._tabled or self._series is not None:
            return None
        tables = self._tables
        if tables is None:
            self._tables = AgeTables.shared(self._mats, self._quad, h)
            return self._tables
        if abs(h - tables.h) <= 1e-9 * tables.h and tables.fits(oldest):
            return tables
        # an irregular interval, or a window older than the tables: compute directly from now on
        sch = self._schedule
        for j, s in enumerate(sch.start):
            if s is not None:
                tables.ensure(sch.index[j])
                self._U[j] = tables.U[sch.index[j]]
        self._tabled, self._tables = False, None
        return None

    def _estimate(self) -> Estimate | None:
        supply = self._schedule.supply()
        if supply is None:
            return None
        old_j, new_j, weight = supply
        old = self._solution(old_j)
        # the oldest supplies the estimate; near its end it fades into the next oldest
        if weight == 1.0:
            return old
        new = self._solution(new_j)
        mixed = {
            name: weight * getattr(old, name) + (1.0 - weight) * getattr(new, name) for name in ("x_int", "x", "xdot")
        }
        if old.bias is not None:
            mixed["bias"] = weight * old.bias + (1.0 - weight) * new.bias
        # a window's own initial state belongs to one window: report the dominant one's
        dominant = old if weight >= 0.5 else new
        return Estimate(
            x0=old.x0,
            xdot0=old.xdot0,
            window_x0=dominant.window_x0,
            window_xdot0=dominant.window_xdot0,
            window_start=dominant.window_start,
            **mixed,
        )

    def _solution(self, j: int) -> Estimate:
        """The estimate of the window in slot j alone."""
        sch = self._schedule
        if self._tables is not None:
            G = self._tables.G[sch.index[j]]
        elif self._series is not None:
            G = self._series.G(j)
        else:
            G = self._mats.solver(sch.age[j], self._U[j])
        gamma = self._bank.solve(j, G)
        i = self._i
        wx0, wv0 = gamma[:, i["x0"]], gamma[:, i["xdot0"]]
        if self._run_x0 is not None:  # the first window has ended: its final estimate stands
            x0, v0 = self._run_x0
        elif j == 0:  # the first window, still running
            x0, v0 = wx0, wv0
        else:  # a younger window while the first still runs: it never supplies x(0) (see _estimate)
            x0 = v0 = self._nan
        return Estimate(
            x_int=self._bank.x_int_offset[j] + gamma[:, i["x_int"]],
            x=gamma[:, i["x"]],
            xdot=gamma[:, i["xdot"]],
            x0=x0,
            xdot0=v0,
            window_x0=wx0,
            window_xdot0=wv0,
            window_start=sch.start[j],
            bias=None if self._i_bias is None else gamma[:, self._i_bias],
        )
