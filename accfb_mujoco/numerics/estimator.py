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
* :mod:`.handover`: the estimate from the windows' solutions: the cross-fade's blend, the x(0) freeze;
* :mod:`.windows`: the moments of all windows, stacked in one array; a step of every window,
  update and solve, is one product with the step matrices;
* :mod:`.tables`: the matrices of a step (the interval update K, the solve G, and the step matrix
  that fuses them), computed for many ages at once, and tabled once per process on a uniform
  grid (the fast path);
* :mod:`.dropout`: dropped (non-finite) samples predicted through the plant model;
* :mod:`.autogate`: with eps="auto", which runs' estimates are used (their predicted std);
* this module: :class:`AlgebraicEstimator`, which runs them sample by sample;
* :mod:`.series`: :func:`~.series.estimate_series`, whole arrays at once, irregular times included.

Everything is vectorised over independent runs: y, v and every estimate have shape (n_runs,).
Inside, a single run carries its per-run values as plain floats (:mod:`.runs`), with the same bits.
"""

from __future__ import annotations

import operator
from dataclasses import replace
from math import isfinite

import numpy as np

from .autogate import AutoGate
from .block_drops import replay
from .config import ESTIMATE_FIELDS, FADE_FRACTION, Estimate, EstimatorConfig, per_run
from .dropout import DropoutRepair, noise_weights
from .handover import Handover
from .quadrature import make_quadrature, shift, zoh_step
from .runs import all_finite, array, kept, values
from .samples import check_force, check_time
from .schedule import Schedule
from .tables import AgeTables, StepMatrices
from .uncertainty import EstimateStd, NoiseCovariance, StdTable, from_row
from .windows import COLUMNS, WindowBank, stored

__all__ = ["ESTIMATE_FIELDS", "FADE_FRACTION", "AlgebraicEstimator", "Estimate", "EstimatorConfig", "per_run"]


class AlgebraicEstimator:
    r"""Estimates int x, x, xdot, x(0) and xdot(0) from acceleration samples and the known force.

    Parameters
    ----------
    plant : float or LinearSystem
        The mass m in kg (> 0), with ``damping`` c in N*s/m and ``stiffness`` k in N/m (finite,
        k nonzero: without a spring the position is unobservable from acceleration); or the
        one-cart :class:`~accfb_mujoco.numerics.statespace.LinearSystem` of m xddot + c xdot +
        k x = u read by an accelerometer on the cart (``from_mechanical(m, c, k, [1], [1])``).
    damping, stiffness : float
        c and k, with a mass; None with a LinearSystem.
    config : EstimatorConfig
        epsilon, t_max, the equation set, the quadrature and the number of windows.
    n_runs : int
        Number of independent runs estimated at once.
    tabled : bool
        Use the tables of a uniform grid while the samples are uniform (the fast path). False
        computes every step directly, as irregular timestamps do; the results agree to rounding.
    noise_std : float or array of shape (n_runs,), optional
        The accelerometer's white-noise standard deviation sigma in m/s^2. Given, the estimator
        carries the exact standard deviation of every estimate (:mod:`.uncertainty`), read as
        :attr:`std` after each :meth:`update` (NaN sigma: unknown, NaN std). None (the default):
        off, at no cost.

    Notes
    -----
    Call :meth:`update` once per sample, in time order, with the force in N held over the
    interval that ends at t (the pairing of :mod:`accfb_mujoco.numerics.api`). It returns
    ``None`` while no estimate exists: before eps, and with a single window for eps after each
    restart at t_max. Non-finite samples of y are dropped reads (:mod:`.dropout`); the force must
    be finite. :meth:`normalised` builds it from a = -c/m and b = -k/m, fed v = u/m.

    Examples
    --------
    x = 0.1 cos(2t) of m = 1 kg, c = 0, k = 4 N/m, no force, one sample at a time:

    >>> import numpy as np
    >>> from accfb_mujoco import AlgebraicEstimator
    >>> est = AlgebraicEstimator(1.0, 0.0, 4.0)
    >>> for t in np.arange(0.0, 0.5, 1e-3):
    ...     e = est.update(t, -0.4 * np.cos(2 * t), 0.0)  # y in m/s^2 read at t, u in N held until t
    >>> print(e.x.shape, f"x({t:g} s) = {e.x[0]:.6f} m, true {0.1 * np.cos(2 * t):.6f} m")
    (1,) x(0.499 s) = 0.054198 m, true 0.054198 m
    """

    def __init__(
        self,
        plant,
        damping: float | None = None,
        stiffness: float | None = None,
        config: EstimatorConfig | None = None,
        n_runs: int = 1,
        *,
        tabled: bool = True,
        noise_std=None,
    ):
        mass, damping, stiffness = _physical(plant, damping, stiffness)
        self._setup(-damping / mass, -stiffness / mass, mass, config, n_runs, tabled, noise_std)

    @classmethod
    def normalised(
        cls,
        a: float,
        b: float,
        config: EstimatorConfig | None = None,
        n_runs: int = 1,
        *,
        tabled: bool = True,
        noise_std=None,
    ) -> AlgebraicEstimator:
        """The estimator of x'' = a x' + b x + v from a = -c/m in 1/s and b = -k/m in 1/s^2 (nonzero).

        Its mass is 1: :meth:`update` takes the normalised force v = u/m in m/s^2 (the closed
        loop's own form).
        """
        est = cls.__new__(cls)
        est._setup(a, b, 1.0, config, n_runs, tabled, noise_std)
        return est

    @classmethod
    def from_physical(
        cls, mass: float, damping: float, stiffness: float, config: EstimatorConfig | None = None, n_runs: int = 1
    ) -> AlgebraicEstimator:
        """``AlgebraicEstimator(mass, damping, stiffness, config, n_runs)``."""
        return cls(mass, damping, stiffness, config, n_runs)

    def _setup(self, a: float, b: float, mass: float, config, n_runs: int, tabled: bool, noise_std=None) -> None:
        if not (np.isfinite(a) and np.isfinite(b)):
            raise ValueError(f"plant coefficients must be finite, got a={a}, b={b}")
        if b == 0:
            raise ValueError("b = -k/m is 0: without a spring, position is unobservable from acceleration")
        if n_runs < 1:
            raise ValueError(f"n_runs must be >= 1, got {n_runs}")
        self.a, self.b, self.mass = float(a), float(b), float(mass)
        self.config = cfg = config or EstimatorConfig()
        self.n_runs = n_runs
        eq = cfg.equations
        self._mats = mats = StepMatrices(eq, self.a, self.b)
        self._i_bias = eq.index("beta") if "beta" in eq.unknowns else None
        n, W, u = mats.n, cfg.windows, mats.n_unknowns
        self._quad = make_quadrature(cfg.quadrature, self.a, self.b)
        self._schedule = Schedule(cfg)
        self._bank = WindowBank(W, n_runs, n, u)
        # with noise_std, the repair keeps how it predicted samples before the first estimate (:meth:`_cover_early`)
        self._repair = slider_repair(self.a, self.b, self._i_bias is not None, n_runs, track=noise_std is not None)
        self._tabled = tabled  # tables wanted, and the grid uniform so far
        self._tables: AgeTables | None = None
        self._series = None  # a SeriesMatrices while estimate_series runs (:mod:`.series`)
        # off the tables: each slot's moments of 1, and its K and G at the latest sample
        self._U = np.zeros((W, n))
        self._K = np.zeros((W, 3, 2 * n))  # 0 for empty slots
        self._G = np.full((W, u, mats.n_features), np.nan)
        self._S = np.empty((W, 2 * n + u, (3 + 2 * n) * (2 if self._bank.single else 1)))  # gathered, stored()
        self._unknowns = tuple(eq.index(name) for name in ("x_int", "x", "xdot", "x0", "xdot0"))
        self._pick = operator.itemgetter(*self._unknowns)  # gamma's rows of those unknowns, in one call
        self._single = n_runs == 1  # per-run values are floats (:mod:`.runs`)
        self._finite = isfinite if n_runs == 1 else all_finite
        self._nan = float("nan") if n_runs == 1 else np.full(n_runs, np.nan)
        self._zero = 0.0 if n_runs == 1 else np.zeros(n_runs)
        # the hand-over (ESTIMATE_FIELDS) blends int x, x, xdot (and the bias); a window's own x(0) and start
        # are the dominant's; x(0) of the run is frozen when window 0 first ends; int x goes into new windows
        mixed = (0, 1, 2) + (() if self._i_bias is None else (8,))
        self._handover = Handover(self._solution, mixed, (5, 6, 7), (3, 4), 0, (self._nan, self._nan))
        self._x0_of = self._handover.initial.of  # bound once: _solution runs at every sample
        self._last: tuple | None = None  # the estimate at the latest sample (per-run values)
        self._anchor: tuple | None = None  # (t, estimate) the latest estimate before a blind spell
        self._t_prev: float | None = None
        self._z_prev = None
        self._variance: NoiseCovariance | None = None  # the noise state's covariance, when asked for
        self._std: EstimateStd | None = None  # the latest sample's standard deviations (None: off, or not read yet)
        self._std_rows: np.ndarray | None = None  # off the table: theirs at unit sigma, (1 or n_runs, 7), once read
        self._early: list | None = []  # (t, dropped runs or None) of each sample before the first estimate
        self._early_fit = np.zeros(n_runs, dtype=bool)  # runs whose dropped samples were fitted (least squares)
        self._std_supplied = None  # what supplied the latest estimate, for its standard deviations when read
        self._std_table: StdTable | None = None  # while the grid is uniform and nothing dropped: the tabled ones
        self._std_index = -1  # the latest sample's index in the run
        self._std_tabled = True  # may use the tables (False: this is their reference run)
        self._left_table: StdTable | None = None  # the table left at a drop or an irregular interval
        # after a drop, while the grid stays uniform (V11): the table the run's covariance is a constant
        # difference Q from, self._variance holding Q, or the run's own covariance where ``_carried``
        # (per covariance: the runs in a drop, until their next read sample)
        self._home: StdTable | None = None
        self._carried: np.ndarray | None = None
        self._n_carried = 0  # how many are
        self._differs: np.ndarray | None = None  # the covariances whose Q is not zero (they dropped a sample)
        self._reader = None  # the block's StdTable.reader
        self._block: np.ndarray | None = None  # the next samples' rows from Q, (n, 7, 1 or n_runs)
        self._block_k = 0  # the sample index of the block's first
        self._released_at = -1  # the sample at which the step returned the carried runs that read it (V11)
        self._read_at = -1  # the sample whose block rows the step set for the runs in a drop
        self._gate: AutoGate | None = None  # eps="auto": which runs' estimates are used (:class:`AutoGate`)
        # defer_std(): the rows of every sample kept for take_std(), the drops of a block taken at once
        self._deferred: list | None = None  # the rows so far, (m, 1 or n_runs, 7) chunks
        self._pending: list | None = None  # the samples not taken yet (:mod:`.block_drops`): None or their drops
        self._pending_k = 0  # the first of them
        self._pend_clear = 0  # the samples before it known to restart no window, inside the table's P_f
        if cfg.auto:
            if noise_std is None:
                raise ValueError("eps='auto' needs the noise's standard deviation: give noise_std in m/s^2")
            self._gate = AutoGate(cfg.max_std, n_runs)
        if noise_std is not None:
            sigma = per_run(noise_std, n_runs)
            if np.any((sigma < 0) | np.isinf(sigma)):  # NaN: unknown (its standard deviations are NaN)
                raise ValueError(f"noise_std must be a finite sigma >= 0 m/s^2, got {noise_std}")
            self._sigma = sigma
            self._sigma_float = float(sigma[0])  # a single run's, as a float (std_values)
            self._variance = NoiseCovariance(W, n, (*self._unknowns, self._i_bias), n_runs)

    @property
    def std(self) -> EstimateStd | None:
        """The standard deviations of the latest sample's estimate, per run (:mod:`.uncertainty`):
        NaN where no estimate exists (with eps="auto", where the run's estimate is not used yet);
        None without ``noise_std``."""
        s = self._raw_std()
        gate = self._gate
        if gate is None or s is None or gate.all_used:
            return s
        return EstimateStd(*(None if v is None else np.where(gate.used, v, np.nan) for v in astuple_std(s)))

    def _raw_std_x(self):
        """The supplying windows' position std in m as per-run values (a float for a single run)."""
        table = self._std_table
        if table is None:
            unit = self._unit_rows()[:, 1]
            return float(unit[0]) * self._sigma_float if self._single else unit * self._sigma
        k = self._std_index
        if k >= table.values.shape[0]:
            table.ensure(k)
        unit = table.values[k, 1]
        return float(unit) * self._sigma_float if self._single else unit * self._sigma

    def _raw_std(self) -> EstimateStd | None:
        """:attr:`std` of the supplying windows, whether used or not (eps="auto" decides from it)."""
        table = self._std_table
        if table is None:
            if self._std is None and self._variance is not None:
                self._std = from_row(self._unit_rows(), self._sigma, self._i_bias is not None)
            return self._std
        k = self._std_index
        if k >= table.values.shape[0]:
            table.ensure(k)
        return from_row(table.values[k], self._sigma, self._i_bias is not None)

    def _unit_rows(self) -> np.ndarray:
        """Off the table: the latest sample's standard deviations at unit sigma (computed when first read)."""
        if self._pending:
            self._settle()
        if self._std_rows is None:
            self._std_rows = self._rows_now(self._std_supplied)
        return self._std_rows

    def _rows_now(self, supplied) -> np.ndarray:
        """The latest sample's unit-sigma rows, (1 or n_runs, 7): carried, or the table's with Q (V11)."""
        var = self._variance
        carried = self._carried
        if self._home is None or self._n_carried == carried.size:
            return var.unit_rows(supplied, self._G_of)
        k = self._std_index
        block = self._block
        if block is None or k - self._block_k >= block.shape[0]:
            block = self._block_from(k)
        rows = block[k - self._block_k].T
        if not self._n_carried or self._read_at == k:  # (the carried runs' rows set by the step)
            return rows
        rows = rows.copy()  # the runs in a drop: their own covariance (one per run here)
        runs = np.flatnonzero(carried)
        rows[runs] = var.unit_rows(supplied, self._G_of, runs)
        rows[var.lost] = np.nan
        return rows

    def _block_from(self, k: int) -> np.ndarray:
        """The rows of the next samples from k, while Q holds (V11): the table's where Q is zero."""
        home = self._home
        home.ensure(k + self.READ_BLOCK - 1)  # the whole block (the table grows AHEAD rows at a time)
        n = min(k + self.READ_BLOCK, home.cov_max, home.values.shape[0]) - k
        self._reader = reader = home.reader(k, n)
        Q = self._variance.P
        if Q.shape[0] == 1 and not self._differs[0]:
            block = home.values[k : k + n, :, None].copy()
        else:  # every run's at once: where Q is zero, the table's to the bit (sqrt(v^2) = v)
            block = np.ascontiguousarray(home.rows_with(reader, Q).transpose(2, 1, 0))
            if self._n_carried:  # not a difference: their rows come from their own covariance when read
                block[:, :, self._carried] = home.values[k : k + n, :, None]
        self._block, self._block_k, self._read_at = block, k, -1
        return block

    def std_values(self) -> tuple | None:
        """:attr:`std` as per-run values (:mod:`.runs`), for a loop that reads them every sample:
        (x_int, x, xdot, x0, xdot0, bias, cov_x_xdot), floats for a single run (bias NaN without
        one); None without ``noise_std``. The same numbers as :attr:`std`, without its arrays."""
        gate = self._gate
        if gate is not None and not gate.all_used:  # NaN where the estimate is not used yet
            s = self.std
            bias = s.bias if s.bias is not None else np.full(self.n_runs, np.nan)
            return tuple(values(v) for v in (s.x_int, s.x, s.xdot, s.x0, s.xdot0, bias, s.cov_x_xdot))
        table = self._std_table
        if table is None:  # carried by the run itself
            if self._variance is None:
                return None
            row = self._unit_rows()
            if self._single:
                row = row[0]
        else:
            k = self._std_index
            if k >= table.values.shape[0]:
                table.ensure(k)
            row = table.values[k]
        if self._single:
            sg = self._sigma_float
            r = row.tolist()
            bias = r[5] * sg if self._i_bias is not None else float("nan")
            return r[0] * sg, r[1] * sg, r[2] * sg, r[3] * sg, r[4] * sg, bias, r[6] * sg * sg
        sigma = self._sigma  # from_row's products, without its EstimateStd
        s = row[:6, None] * sigma if row.ndim == 1 else row[:, :6].T * sigma
        cov = row[..., 6] * sigma * sigma
        return s[0], s[1], s[2], s[3], s[4], s[5], cov  # (the rows' bias NaN without one)

    def _tabled_std(self) -> StdTable:
        """The shared table of standard deviations for this grid (the fast path)."""
        cfg, h = self.config, self._tables.h
        key = (cfg.equations.name, self.a, self.b, self._quad.name, h, cfg.eps, cfg.t_max, cfg.windows)
        return StdTable.shared(key, self._std_reference, h)

    def _std_reference(self) -> AlgebraicEstimator:
        """A fresh estimator of the same plant and settings that carries its covariance itself (unit sigma)."""
        ref = AlgebraicEstimator.normalised(self.a, self.b, self._plain_config(), noise_std=1.0)
        ref._std_tabled = False
        return ref

    def _plain_config(self) -> EstimatorConfig:
        """The settings without eps="auto" (its eps the guard): the windows' own estimates, all of them."""
        return replace(self.config, max_std=None) if self.config.auto else self.config

    def auto_warning(self) -> str | None:
        """With eps="auto": one line for the runs whose estimate never reached max_std so far (the best
        predicted position std each reached, and when), or None (all did, or eps is fixed)."""
        return None if self._gate is None else self._gate.warning()

    def _untabled_std(self) -> NoiseCovariance:
        """Leave the tables: the covariance as the run had it at the previous sample, carried from now on."""
        table, self._std_table = self._std_table, None
        self._left_table = table  # the samples before this one had their values there
        var = table.state_at(self._std_index - 1)._variance
        var.n_runs, var.lost = self.n_runs, np.zeros(self.n_runs, dtype=bool)
        self._variance = var
        return var

    READ_BLOCK = 64  # samples whose rows one read computes ahead while Q holds (V11)

    def _leave_table(self) -> NoiseCovariance:
        """A drop leaves the table: the runs keep to it through a difference Q from the reference's
        covariance (V11), zero so far, while its covariances reach; else carried from now on."""
        table, k = self._std_table, self._std_index - 1
        table.ensure(k)
        if k >= table.cov_max:
            return self._untabled_std()
        self._std_table = None
        return self._keep_to(table, k)

    def _keep_to(self, table: StdTable, k: int) -> NoiseCovariance:
        """Keep to ``table`` through Q, zero at sample k (V11)."""
        self._left_table = self._home = table
        self._pend_clear = 0
        var = self._variance
        var.P = np.zeros((1, var.d, var.d))
        var.set_layout(*table.layout_at(k))
        self._carried, self._n_carried, self._block = np.zeros(1, dtype=bool), 0, None
        self._differs = np.zeros(1, dtype=bool)
        return var

    def _carry(self, dropped: np.ndarray) -> None:
        """The runs dropping this sample carry their own covariance, P_f + Q at the previous sample (V11)."""
        if not dropped.all():  # the runs part ways
            self._carry_per_run()
        carried = self._carried
        if carried.size > 1:  # one per run: those not carried yet
            runs = np.flatnonzero(dropped & ~carried)
            if runs.size:
                self._variance.P[runs] += self._reference_P(self._std_index - 1)
                carried[runs] = True
                self._differs[runs] = True
                self._n_carried += runs.size
            return
        new = dropped.any(keepdims=True) & ~carried
        if new.any():
            self._add_reference(new)
            carried |= new
            self._differs |= new
            self._n_carried = int(np.count_nonzero(carried))

    def _add_reference(self, runs: np.ndarray) -> None:
        """P_r = P_f + Q at the previous sample for the runs ``runs`` (bool; one entry while they share Q)."""
        P_f = self._reference_P(self._std_index - 1)
        if runs.size == 1:
            self._variance.P += P_f
        else:
            self._variance.P[runs] += P_f

    def _reference_P(self, k: int) -> np.ndarray:
        """The reference run's covariance after sample k (< the table's cov_max)."""
        home = self._home
        home.ensure(k)
        return home.P[k]

    def _carry_all(self) -> None:
        """Leave the table for good (an irregular interval, or past its covariances): every run
        carries its own covariance from the previous sample on."""
        lazy = ~self._carried
        if lazy.any():
            self._add_reference(lazy)
        self._home = self._carried = self._differs = self._block = None
        self._n_carried = 0

    def _step_carried(self, K: np.ndarray, new, mask) -> None:
        """Step the covariances the runs carry (V2); the differences Q do not move (V11). Nor do
        the lost runs' (dropped before their first estimate): :meth:`_cover_early` sets them.
        The carried runs that read this sample return to the table in the same step (V11), unless
        windows restart at it or the early drops are still to be covered (:meth:`_release` then)."""
        var, carried = self._variance, self._carried
        lost = bool(var.lost.any())
        if self._n_carried == carried.size and not lost:
            var.step(K, self._schedule.active, new, mask)
            return
        if not lost:
            runs = np.flatnonzero(carried)
        else:
            runs = np.flatnonzero(carried & ~var.lost if carried.size > 1 else carried & ~lost)
        if not runs.size:
            var.hold()
            return
        k = self._std_index
        release = self._early is None and not self._schedule.due
        dropped = None if mask is None else mask[runs]
        out = var.step_some(K, runs, new, dropped, self._reference_P(k) if release else None)
        if not release:
            return
        self._released_at = k
        if dropped is None:
            self._back(runs, out)
            return
        if not dropped.all():
            self._back(runs[~dropped], out[~dropped])
        if carried.size > 1 and not lost:  # the runs in the drop: their rows now, in the block (V5)
            self._read_carried(runs[dropped], out[dropped])

    def _release(self, mask) -> None:
        """The carried runs that read this sample return to the table: Q = P - P_f (V11)."""
        var, carried = self._variance, self._carried
        back = carried & ~var.lost if carried.size > 1 else carried & ~var.lost.any()
        if mask is not None:
            back &= ~mask if carried.size > 1 else ~mask.any()
        if not back.any():
            return
        pq = var.latest_span  # structurally zero in Q: the latest sample was read, the other is stale
        runs = np.flatnonzero(back)
        Q = var.P[runs] - self._reference_P(self._std_index)
        Q[:, pq, :] = 0.0
        Q[:, :, pq] = 0.0
        var.P[runs] = Q
        self._back(runs, Q)

    def _back(self, runs: np.ndarray, Q: np.ndarray) -> None:
        """The runs ``runs`` are back to the table with their differences Q: their rows from this sample on."""
        self._carried[runs] = False
        self._n_carried -= runs.size
        block = self._block
        at = self._std_index - self._block_k
        if block is not None and at < block.shape[0]:
            block[at:, :, runs] = self._home.rows_with(self._reader, Q, skip=at).transpose(2, 1, 0)

    def _read_carried(self, runs: np.ndarray, P: np.ndarray) -> None:
        """The rows of the runs ``runs`` in a drop at the latest sample, from their own covariances P
        (B, d, d) through the table's rows of the estimate there (V5), into the block."""
        home, k = self._home, self._std_index
        block = self._block
        if block is None or k - self._block_k >= block.shape[0]:
            block = self._block_from(k)
        L = home.L[k]  # zero where no estimate exists: the table's NaN there
        LPL = L @ P @ L.T
        nan = home.values[k] * 0.0  # NaN where no estimate exists (x(0) unknown, no bias)
        at = k - self._block_k
        block[at, :6, runs] = np.sqrt(np.maximum(np.diagonal(LPL, axis1=1, axis2=2), 0.0)) + nan[:6]
        block[at, 6, runs] = LPL[:, 1, 2] + nan[6]
        self._read_at = k

    def defer_std(self) -> None:
        """Keep every sample's standard deviations for :meth:`take_std` instead of reading them one by
        one: a batch loop that records them a block at a time, the runs' drops then taken a block at
        once (:mod:`.block_drops`, the same numbers to rounding). Without eps="auto" (it decides from
        them at every sample) and only with ``noise_std``; :attr:`std` still gives the latest sample's."""
        if self._variance is not None and self._gate is None and self._deferred is None:
            self._deferred, self._pending = [], []

    def take_std(self) -> tuple:
        """The standard deviations of every sample since the latest call (:meth:`defer_std`): the fields
        of :meth:`std_values` as arrays (samples, n_runs), the same numbers to rounding."""
        if self._pending:
            self._settle()
        chunks, self._deferred = self._deferred, []
        R = self.n_runs
        unit = np.concatenate([np.broadcast_to(c, (c.shape[0], R, 7)) for c in chunks] or [np.zeros((0, R, 7))])
        sigma = self._sigma
        s = unit[:, :, :6] * sigma[:, None]
        cov = unit[:, :, 6] * sigma * sigma
        return s[:, :, 0], s[:, :, 1], s[:, :, 2], s[:, :, 3], s[:, :, 4], s[:, :, 5], cov

    def _rows_of_sample(self) -> np.ndarray:
        """The latest sample's unit rows as a chunk of :meth:`take_std`'s, (1, 1 or n_runs, 7)."""
        table = self._std_table
        if table is not None:
            k = self._std_index
            if k >= table.values.shape[0]:
                table.ensure(k)
            return table.values[k][None, None]
        return np.array(self._unit_rows())[None]

    def _may_pend(self, t: float, drops: bool) -> bool:
        """Whether this sample's standard deviations may wait for the block (:mod:`.block_drops`): on the
        grid, keeping to the table through Q (V11), past the early drops, no window restarting at it
        (nor, for a drop, just before it) and the latest estimate there to predict a drop from. Else the
        samples waiting are taken now, and this one the usual way."""
        k, tables = self._std_index, self._tables
        ok = (
            tables is not None
            and abs(t - self._t_prev - tables.h) <= tables.tolerance
            and (not drops or (self._last is not None and not self._variance.opened_last))
        )
        if ok and k >= self._pend_clear:  # how far the next samples keep to the table, no window restarting
            home = self._home
            ok = home is not None and self._series is None and not self._variance.lost.any()
            if ok:
                oldest = self._schedule.index[self._schedule.order[0]]
                n = min(self.READ_BLOCK, home.cov_max - 1 - k, tables.MAX_AGES - 2 - oldest)
                if n > 0:
                    home.ensure(k + n)
                    restarts = np.flatnonzero(home.layout[k : k + n, 3])
                    n = int(restarts[0]) if restarts.size else n
                self._pend_clear = k + max(n, 0)
                ok = k < self._pend_clear
        if not ok:
            self._pend_clear = 0  # (a sample taken the usual way may change all that: looked at again)
            if self._pending:
                self._settle()
            return False
        if not self._pending:
            self._pending_k = k
        elif len(self._pending) >= self.READ_BLOCK:
            self._settle()
            self._pending_k = k
        return True

    def _settle(self) -> None:
        """Take the samples waiting (:mod:`.block_drops`): their rows into the kept ones, each run's Q
        (or, in a drop at the latest, its own covariance) as the sample-by-sample path leaves it."""
        drops, self._pending = self._pending, []
        var = self._variance
        if any(m is not None for m in drops) or self._n_carried:
            self._carry_per_run()
        h = self._tables.h
        c_phi = (self._repair.C @ self._repair.zoh(h)[0]).reshape(-1)
        sel = [1, 2] if self._i_bias is None else [1, 2, 5]
        rows, carried, moved = replay(self._home, var.P, self._carried, self._pending_k, drops, c_phi, sel)
        self._deferred.append(rows)
        self._carried, self._n_carried = carried, int(np.count_nonzero(carried))
        self._differs |= moved
        self._block, self._read_at = None, -1
        self._std_rows = None

    def _carry_per_run(self) -> None:
        """One covariance per run from now on (the runs part ways), if they still share one."""
        var = self._variance
        if var.P.shape[0] == 1 and self.n_runs > 1:
            var.P = np.repeat(var.P, self.n_runs, axis=0)
            self._carried = np.repeat(self._carried, self.n_runs)
            self._differs = np.repeat(self._differs, self.n_runs)
            self._n_carried = int(np.count_nonzero(self._carried))
            self._block = None

    @property
    def dropped(self) -> np.ndarray:
        """Non-finite samples replaced so far, per run."""
        return self._repair.dropped

    def update(self, t: float, y, u) -> Estimate | None:
        """Take the samples y (m/s^2, NaN: dropped) read at time t (s), with the force u (N) held over
        the interval that ends at t, the one acting when y was read (see :mod:`.api`).

        y and u: one value per run (a scalar serves every run). Returns the estimate, or None.
        """
        R = self.n_runs
        if R == 1 and isinstance(y, float) and isinstance(u, (float, int)):  # a single run's numbers: no arrays
            e = self.update_values(float(t), float(y), float(u) / self.mass)
        else:
            e = self.update_values(float(t), values(per_run(y, R)), values(per_run(u, R) / self.mass))
        return None if e is None else self.as_estimate(e)

    def as_estimate(self, e: tuple) -> Estimate:
        """The per-run values of :meth:`update_values` as an :class:`Estimate` of new arrays."""
        R = self.n_runs
        x_int, x, xdot, x0, xdot0, wx0, wv0, start, bias = e
        if self._single:  # one array of the floats, its rows the fields (one numpy call, not eight)
            rows = np.array((x_int, x, xdot, x0, xdot0, wx0, wv0, bias))[:, None]
            return Estimate(*rows[:7], window_start=start, bias=None if self._i_bias is None else rows[7])
        return Estimate(
            x_int=array(x_int, R),
            x=array(x, R),
            xdot=array(xdot, R),
            x0=array(x0, R),
            xdot0=array(xdot0, R),
            window_x0=array(wx0, R),
            window_xdot0=array(wv0, R),
            window_start=start,
            bias=None if self._i_bias is None else array(bias, R),
        )

    def update_values(self, t: float, y, v) -> tuple | None:
        """:meth:`update` on per-run values (:mod:`.runs`) and the normalised force v = u/m (m/s^2):
        floats for a single run, arrays of shape (n_runs,) for a batch. Returns the estimate as
        per-run values in the order of :data:`ESTIMATE_FIELDS` (bias NaN for sets without one), or
        None; arrays in it may be views, valid until the next call.

        The closed loop calls this: a single run then never builds an array per sample.
        """
        t_prev = self._t_prev
        if t_prev is not None and not t > t_prev:
            check_time(t, t_prev)  # raises
        repair = self._repair
        z = y - v
        var, dropped, pending = self._variance, None, False
        if var is not None:
            self._std_index += 1
            early = self._early
        if not self._finite(z):  # a dropped sample, or a bad force
            if self._std_table is not None:
                var = self._leave_table()
            if var is not None:
                dropped = ~np.isfinite(array(z, self.n_runs))
                pending = self._deferred is not None and self._may_pend(t, True)
                if pending:
                    self._pending.append(dropped)
                elif self._home is not None:
                    self._carry(dropped)
                if early is not None:
                    early.append((t, dropped))
            z = self._continuous_part(t, y, v)
            if var is not None and not pending:
                dropped = self._dropped_noise(t, dropped)
        elif var is not None:
            if early is not None:
                early.append((t, None))
            elif self._deferred is not None:
                pending = self._may_pend(t, False)
                if pending:
                    self._pending.append(None)
        series = self._series
        if series is not None:
            series = series.step()

        if t_prev is None:  # the first sample starts window 0
            self._schedule.first(t)
            self._bank.open(0, self._zero)
            repair.record(t, None, self._column(z), array(v, self.n_runs))
            self._t_prev, self._z_prev = t, z
            if var is not None:
                var.first()
                self._std, self._std_rows = None, var.unit_rows(None, self._G_of)
                if self._deferred is not None:
                    self._deferred.append(self._std_rows[None])
            return None

        h = t - t_prev
        z_prev = self._z_prev
        tables = self._tables
        if series is None and tables is not None and abs(h - tables.h) <= tables.tolerance:  # on the grid
            S = self._on_grid(t, h, tables)
        else:
            S = self._step_matrices(t, h, series)
        self._bank.step(z_prev, z, v, S, None if self._single else self._read())
        if var is not None:
            table = self._std_table
            if table is None and self._std_index == 1 and self._std_tabled and self._tables is not None:
                table = self._tabled_std()
                if dropped is None:
                    self._std_table = table
                else:  # the second sample dropped: no estimate yet, so nothing of P used (V11)
                    table.ensure(0)
                    self._keep_to(table, 0)
                    self._carry(dropped[1])
                    table = None
            if table is not None and (self._tables is None or self._std_index >= table.MAX):
                table, var = None, self._untabled_std()
            home = self._home
            if home is not None and (self._tables is None or self._std_index >= home.cov_max):
                self._carry_all()
                home = None
            if pending:
                var.hold()  # the block's drops are taken at once (:meth:`_settle`)
            elif table is None:
                new, mask = dropped if dropped is not None else (None, None)
                if home is None:
                    var.step(self._interval_matrices(series), self._schedule.active, new, mask)
                else:
                    if self._n_carried:
                        self._step_carried(self._interval_matrices(series), new, mask)
                    else:
                        var.hold()  # Q does not move (V11)
            else:
                var = None  # the tabled standard deviations (:attr:`std`)

        estimate = self._handover.estimate(self._schedule.supplied)  # _estimate(), a call less
        if estimate is None or repair.pending:  # what predictions may need (:mod:`.dropout`)
            if estimate is None and self._last is not None:  # a blind spell starts: predict from its last estimate
                self._anchor = (t_prev, tuple(kept(v) for v in self._last))  # its arrays may be views
            mends = repair.record(t, h, self._column(z), array(v, self.n_runs))
            if mends:
                self._mend(mends, z)
                estimate = self._estimate()  # from the mended moments
        elif repair.kept:
            repair.clear()
        self._last = estimate
        due = self._schedule.due
        covered = False
        if self._early is not None and estimate is not None and not repair.pending and self._variance is not None:
            if self._early_fit.any():  # (never from the table alone: a drop keeps to it through Q)
                self._cover_early(bool(due))
                covered = True
                if self._home is not None and self._carried.size != var.P.shape[0]:  # now one per run
                    self._carried, self._block = np.repeat(self._carried, self.n_runs), None
                    self._differs = np.repeat(self._differs, self.n_runs)
                    self._n_carried = int(np.count_nonzero(self._carried))
            self._early = None
        if var is not None:
            supplied = None if estimate is None else self._schedule.supplied
            if due:  # computed now, before the windows restart
                self._std, self._std_rows = None, self._rows_now(supplied)
                var.start(due, supplied, self._G_of)  # on Q too: the same assignments (V11)
                self._block = None
            else:  # when read (:attr:`std`)
                self._std, self._std_rows, self._std_supplied = None, None, supplied
                # (not at a cover: this sample's noise is in the fit of the early drops, not only fresh)
                carried = self._n_carried and self._home is not None and not pending
                if carried and not covered and self._released_at != self._std_index:
                    self._release(None if dropped is None else dropped[1])
        if self._deferred is not None and not pending:
            self._deferred.append(self._rows_of_sample())
        gate = self._gate
        if gate is not None and estimate is not None:  # the supplier, before a restart changes its start
            old = self._schedule.supplied[0]
            supplier = (old, self._schedule.start[old])
        if due:  # restarts (the paper's time reset) and the staggered starts, after this sample's estimate
            self._handover.start(due, t, estimate, self._zero, self._open)
        self._t_prev, self._z_prev = t, z
        if gate is not None:
            return self._gated(t, estimate, supplier if estimate is not None else None)
        return estimate

    def _gated(self, t: float, estimate: tuple | None, supplier: tuple | None) -> tuple | None:
        """eps="auto": the estimate of the runs whose supplying window (``supplier``: its slot and
        start time) is good enough, NaN elsewhere (None when no run's is); the windows themselves,
        and everything carried, are unchanged."""
        gate = self._gate
        if estimate is None:
            gate.blind()
            return None
        used = gate.update(t, supplier, self._schedule.supplied[2], self._raw_std_x())
        if gate.all_used:
            return estimate
        if not gate.any_used:
            return None
        nan = self._nan
        return tuple(f if i == 7 else np.where(used, f, nan) for i, f in enumerate(estimate))

    def _continuous_part(self, t: float, y, v):
        """z of a sample with dropped reads, predicted through the model (:mod:`.dropout`)."""
        check_force(v)
        R = self.n_runs
        t_last, last = (self._t_prev, self._last) if self._last is not None else (self._anchor or (None, None))
        anchor = None
        if last is not None:  # the latest estimate of the state [x, xdot(, bias)]
            state = [last[1], last[2]] + ([last[8]] if self._i_bias is not None else [])
            anchor = (t_last, np.stack([array(s, R) for s in state]))
        h = None if self._t_prev is None else t - self._t_prev
        z = self._repair.fill(t, h, self._column(array(y, R) - array(v, R)), array(v, R), anchor)
        return values(z[:, 0])

    def _dropped_noise(self, t: float, dropped: np.ndarray) -> tuple:
        """The noise of a sample with dropped reads as a row of the noise state (:mod:`.uncertainty`),
        as :meth:`_continuous_part` predicted it: (row, dropped runs).

        From the latest estimate over the latest interval, or in a blind spell from the estimate
        that began it over every interval since; before the first estimate the read samples were
        fitted (:meth:`_cover_early` finds those runs' covariance at the first estimate).
        """
        var, repair = self._variance, self._repair
        h = t - self._t_prev
        Phi = repair.zoh(h)[0]
        if self._last is not None:
            if not var.opened_last:  # from the state the latest estimate left (a restart left it as the anchor)
                home, k = self._home, self._std_index - 1
                L = home.L[k] if home is not None and k < home.L.shape[0] else None  # its rows there (V11)
                return var.predicted_now(self._schedule.supplied, self._G_of, Phi, repair.C, L), dropped
        elif self._anchor is not None:
            Phi = repair.transition_since(self._anchor[0], h)
        else:  # the least-squares fit: covered once the run has its first estimate (_cover_early)
            var.lost |= dropped
            self._early_fit |= dropped
            return np.zeros(var.d), dropped
        return var.predicted(Phi, repair.C), dropped

    def _cover_early(self, due: bool) -> None:
        """The covariance of the runs whose samples were dropped before their first estimate, exactly.

        The repair fitted those samples to the read ones by least squares: linear in their noise,
        whose individual terms the noise state does not hold. So, once (at the first estimate), a
        shadow estimator takes unit impulses as its runs, one per sample so far: its moments,
        offsets and latest z are the sensitivities M of the noise state to each sample's value.
        The estimator is linear in its samples, so a run's sensitivities to every sample's noise
        are S = M W^T, with W each sample's value as weights on the samples' noise (a read one
        its own, a dropped one as the repair made it), and the run's covariance is S S^T (unit
        sigma). (One shadow of K runs for all the runs, not one of K runs per run.)
        """
        var = self._variance
        runs = np.flatnonzero(self._early_fit)
        predictions, self._repair.predictions = self._repair.predictions, []
        if due:  # windows restart at this very sample (not met in practice): not covered
            return
        times = [t for t, _ in self._early]
        K = len(times)
        # W: each sample's noise as weights on the read samples' (K,): a read one its own; a dropped one
        # as the repair made it (its noise weights, in the order it predicted, held and found them)
        W = noise_weights(predictions, times, runs)
        moments, offsets, z_last = self._shadow(times)
        M = np.zeros((var.d, K))
        for j in range(self.config.windows):
            M[var.Y(j)] = moments[j]
            M[var.offset[j]] = offsets[j]
        M[var.p] = z_last
        var._per_run()
        St = W @ M.T  # each run's (M W^T)^T, (runs, K, d)
        var.P[runs] = np.swapaxes(St, 1, 2) @ St
        var.lost[runs] = False

    _shadows: dict[tuple, tuple] = {}  # _shadow's, shared per process (a few grids' at most)

    def _shadow(self, times: list) -> tuple:
        """The shadow of :meth:`_cover_early`: an estimator fed a unit impulse per sample at ``times``
        as its runs (K = len(times)); each window's moments of y (n, K), its offset of the integral
        of x (K,) and the latest z (K,). The same for every batch of the same settings and times,
        so computed once per process."""
        key = (self.a, self.b, self._plain_config(), tuple(times))
        got = AlgebraicEstimator._shadows.get(key)
        if got is None:
            K = len(times)
            shadow = AlgebraicEstimator.normalised(self.a, self.b, self._plain_config(), n_runs=K)
            impulses, zero = np.eye(K), np.zeros(K)
            for k in range(K):
                shadow.update_values(times[k], impulses[:, k].copy(), zero)
            bank, n = shadow._bank, self._mats.n
            moments = [np.array(bank.moments(j)[:n]) for j in range(self.config.windows)]
            offsets = [np.array(np.broadcast_to(bank.x_int_offset[j], (K,))) for j in range(self.config.windows)]
            if len(AlgebraicEstimator._shadows) >= 8:
                AlgebraicEstimator._shadows.clear()
            got = AlgebraicEstimator._shadows[key] = (moments, offsets, np.array(shadow._z_prev, dtype=float))
        return got

    def _interval_matrices(self, series) -> np.ndarray:
        """K of every slot for the interval just closed, (n_windows, 3, 2n), from where the step took it."""
        if series is not None:
            return self._series.K()
        if self._tables is not None:
            K, ages = self._tables.K, self._schedule.index
            if len(ages) == 2 and ages[0] != ages[1]:  # two slots: a slice with a step, no copy
                i, j = ages
                return K[i : j + 1 : j - i] if j > i else K[i : (j - 1 if j > 0 else None) : j - i]
            return K[ages]
        return self._K

    def _column(self, z) -> np.ndarray:
        """Per-run values of z as the repair takes them, (n_runs, 1)."""
        return array(z, self.n_runs)[:, None]

    def _open(self, j: int, t: float, x_int_offset) -> None:
        """Start a window in slot j at t, int x up to t given (:meth:`.handover.Handover.start`)."""
        self._bank.open(j, x_int_offset)
        self._schedule.open(j, t)
        self._U[j] = 0.0
        self._K[j] = 0.0
        self._G[j] = np.nan

    def _on_grid(self, t: float, h: float, tables: AgeTables) -> np.ndarray:
        """:meth:`_step_matrices` for an interval h of the tables' grid (the usual step, tabled).

        It repeats the tabled branch of :meth:`_step_matrices` on purpose: a call layer less on the
        single run's step, the commonest path.
        """
        sch = self._schedule
        ages = sch.index
        oldest = sch.order[0]
        if ages[oldest] + 1 >= tables.MAX_AGES:  # the oldest window outgrows the tables
            return self._step_matrices(t, h, None)
        sch.advance(t, tables.h)
        if ages[oldest] > tables.top:
            tables.ensure(ages[oldest])
        return tables.step_matrices(ages, self._S)

    def _step_matrices(self, t: float, h: float, series) -> np.ndarray:
        """Age the windows to t; the step matrix of every slot for this interval, in the bank's layout."""
        sch, tables = self._schedule, self._tables
        if series is not None:  # estimate_series off a uniform grid
            sch.advance(t, None)
            return series
        oldest_next = sch.index[sch.order[0]] + 1
        if tables is None or not abs(h - tables.h) <= tables.tolerance or oldest_next >= tables.MAX_AGES:
            tables = self._grid(h, oldest_next)  # the first interval, or off the grid
        active = sch.advance(t, None if tables is None else tables.h)
        if tables is not None:  # a slot with no window has index 0: the zero K
            ages = sch.index
            oldest = ages[sch.order[0]]
            if oldest > tables.top:
                tables.ensure(oldest)
            return tables.step_matrices(ages, self._S)
        mats = self._mats
        s0 = [sch.prev_age[j] for j in active]
        s1 = [sch.age[j] for j in active]
        K, dU = mats.interval(s0, s1, self._quad.weights(h, mats.n))
        self._K[active] = K
        self._U[active] += dU
        self._G[active] = mats.solver(np.array(s1), self._U[active])
        single = self._bank.single
        return stored(mats.fused(self._K, self._G), single)[..., COLUMNS[single]]

    def _read(self) -> list[int]:
        """The slots whose solution this sample reads: the supplying ones, and those that restart."""
        sch = self._schedule
        slots = [j for j, restart in sch.due if restart]
        if sch.supplied is not None:
            old, new, weight = sch.supplied
            slots += [old] if weight == 1.0 else [old, new]
        return slots

    def _G_of(self, j: int) -> np.ndarray:
        """G of slot j at the latest sample."""
        if self._tables is not None:
            return self._tables.G[self._schedule.index[j]]
        if self._series is not None:
            return self._series.G(j)
        return self._G[j]

    def _mend(self, mends: list, z) -> None:
        """Held samples found exactly (:mod:`.dropout`): their corrections added to the moments, the
        windows solved again.

        z_i enters a window's moments through the quadrature of the interval it closes (its beta
        weights) and of the one it opens (alpha), each shifted to the window's time: linear in z_i,
        so the correction delta adds share * delta once.
        """
        sch, bank, n = self._schedule, self._bank, self._mats.n
        for t_before, t_i, t_after, delta in mends:
            _, beta, _ = self._quad.weights(t_i - t_before, n)
            alpha, _, _ = self._quad.weights(t_after - t_i, n)
            for j, t_start in enumerate(sch.start):
                if t_start is None or t_start > t_i:  # started after the sample
                    continue
                if t_start < t_i:  # z_i closed an interval of this window and opened the next
                    share = shift(t_before - t_start, n) @ beta + shift(t_i - t_start, n) @ alpha
                else:  # the window started at the sample: z_i opened its first interval
                    share = shift(0.0, n) @ alpha
                bank.add_to_y(j, delta[:, 0], share)
        for j, start in enumerate(sch.start):
            if start is not None:
                bank.solve(j, self._G_of(j), z)

    def _grid(self, h: float, oldest: int) -> AgeTables | None:
        """The tables while the grid is uniform (and the oldest window within them), else None."""
        if not self._tabled or self._series is not None:
            return None
        tables = self._tables
        if tables is None:
            self._tables = AgeTables.shared(self._mats, self._quad, h, self._bank.single)
            return self._tables
        if abs(h - tables.h) <= tables.tolerance and tables.fits(oldest):
            return tables
        # an irregular interval, or a window older than the tables: compute directly from now on
        sch = self._schedule
        for j, s in enumerate(sch.start):
            if s is not None:
                tables.ensure(sch.index[j])
                self._U[j] = tables.U[sch.index[j]]
        self._tabled, self._tables = False, None
        return None

    def _estimate(self) -> tuple | None:
        """The estimate at the latest sample: the supplying window's, cross-faded in a hand-over (:mod:`.handover`)."""
        return self._handover.estimate(self._schedule.supplied)

    def _solution(self, j: int) -> tuple:
        """The estimate of the window in slot j alone, as per-run values (:data:`ESTIMATE_FIELDS`)."""
        bank = self._bank
        g = bank.gamma(j)
        x_int, x, xdot, wx0, wv0 = self._pick(g)
        x0, v0 = self._x0_of(j, (wx0, wv0))
        bias = self._nan if self._i_bias is None else g[self._i_bias]
        return bank.x_int_offset[j] + x_int, x, xdot, x0, v0, wx0, wv0, self._schedule.start[j], bias


def astuple_std(s: EstimateStd) -> tuple:
    """The fields of an :class:`EstimateStd`, in order (its arrays, not copies)."""
    return tuple(getattr(s, name) for name in ("x_int", "x", "xdot", "x0", "xdot0", "bias", "cov_x_xdot"))


def slider_repair(a: float, b: float, bias: bool, n_runs: int, track: bool = False) -> DropoutRepair:
    """The dropout repair of the slider x'' = a x' + b x + v, z = y - v = b x + a x' (+ beta).

    The state is [x, xdot], with the bias beta (beta' = 0) when the equation set estimates it.
    """
    C = [b, a, 1.0] if bias else [b, a]

    def step(h: float) -> tuple[np.ndarray, np.ndarray]:
        Phi, Gamma = zoh_step(a, b, h)
        if not bias:
            return Phi, Gamma
        Phi3 = np.eye(3)
        Phi3[:2, :2] = Phi
        return Phi3, np.append(Gamma, 0.0)

    return DropoutRepair(step, [C], n_runs, track)


def _physical(plant, damping, stiffness) -> tuple[float, float, float]:
    """(m, c, k) from a mass with its damping and stiffness, or from a one-cart LinearSystem; checked."""
    if hasattr(plant, "A"):  # a LinearSystem
        if damping is not None or stiffness is not None:
            raise ValueError("give either a LinearSystem or (mass, damping, stiffness), not both")
        A, B, C, Dy = (np.asarray(getattr(plant, f), dtype=float) for f in ("A", "B", "C", "Dy"))
        one_cart = A.shape == (2, 2) and C.shape == (1, 2) and B[0] == 0 and B[1] > 0
        if not (one_cart and np.allclose(C[0], A[1], rtol=1e-12, atol=0) and np.isclose(Dy[0], B[1], rtol=1e-12)):
            raise ValueError(
                "AlgebraicEstimator takes the one-cart plant m x'' + c x' + k x = u read by an accelerometer "
                "on the cart (from_mechanical(m, c, k, [1], [1])); use GeneralEstimator for other systems"
            )
        m = 1.0 / B[1]
        return m, -A[1, 1] * m, -A[1, 0] * m
    if damping is None or stiffness is None:
        raise ValueError("give the mass (kg) with the damping (N*s/m) and the stiffness (N/m), or a LinearSystem")
    m, c, k = float(plant), float(damping), float(stiffness)
    if not (np.isfinite(m) and m > 0):
        raise ValueError(f"mass must be a finite mass > 0 kg, got {plant}")
    if not np.isfinite(c):
        raise ValueError(f"damping must be a finite value in N*s/m, got {damping}")
    if not (np.isfinite(k) and k != 0):
        raise ValueError(
            f"stiffness must be finite and nonzero in N/m, got {stiffness}: "
            "without a spring, position is unobservable from acceleration"
        )
    return m, c, k
