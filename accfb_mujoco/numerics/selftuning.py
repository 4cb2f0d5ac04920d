r"""The self-tuning estimator: the algebraic state estimate with m, c, k identified from the same samples.

:class:`SelfTuningEstimator` has the interface of
:class:`~accfb_mujoco.numerics.estimator.AlgebraicEstimator` (``update(t, y, u) -> Estimate | None``)
but takes the **force u in N**, not the normalised v = u/m: with m unknown, v cannot be formed.
(The closed loop of :mod:`accfb_mujoco.simulation.loop` passes v = u/m with the model's m;
:class:`NormalisedInput` multiplies it back, for that loop.)

**The model in use.** It starts from a prior (m, c, k). Every sample also feeds an
:class:`~accfb_mujoco.numerics.identification.Identifier`. Every ``update_period`` seconds the
identifier is solved. Where its identification is ``excited`` (trusted: finite, m > 0, k > 0,
condition number and relative standard error below their bounds, see
:mod:`accfb_mujoco.numerics.identification`), the prior is tested against it: with d the
difference of the identified and the prior (m, c, k) and Sigma the identification's covariance
from the noise (ID-5), the run uses

.. math::
    \text{the identified model if } d^T \Sigma^{-1} d > \chi^2, \text{ else the prior}  (ST-1)

at ``SelfTuningConfig.prior_rejections`` (2) refreshes in a row (``prior_chi2``: the default
16.27 is the 0.1 % point of the chi-square law of 3 degrees of freedom). The identified model is
only as good as the data's information, and every error in it goes straight into the state
estimate (x is off by about x dk/k); a prior the data cannot tell from the identified model is at
least as good, so it is kept. ``identified`` says
which is in use. A run that is not excited keeps the model it has: the prior until the first
trusted identification, then the last one it chose. A plant at rest under a constant force is
never excited, so it keeps the prior.

**Re-solving, not rebuilding.** The state estimate solves the same equation sets as the
algebraic estimator (:mod:`accfb_mujoco.numerics.equations`, P(t) gamma = q(t)) over the same
staggered, restarting windows with the same cross-fade, but its moments do not depend on the
model. With m unknown, y is split as in the identifier: on each interval y = z + u/m with z
continuous, the linear interpolant of z integrates the sample part, and the force part is kept
apart, so that

.. math::
    Y_n = Y^{\rm samples}_n + J_n / m, \qquad V_n = \frac{1}{m} \int_0^t \tau^n u\,d\tau,

and P(t) and q(t) are affine in a = -c/m and b = -k/m. Every sample solves the window that
supplies the estimate (two in the cross-fade) with each run's current model: a model change takes
effect at once, on the whole window's data, with O(1) work per sample and no history kept. The
model changes only at a refresh, so gamma = P(s)^-1 Q(s) mu is computed as G(s) mu with
G = P^-1 Q made in one solve for the window's ages until the next refresh. The quadrature is the linear interpolant of z
(model-free, O(h^2); the algebraic estimator's ``quadrature`` setting is not used).

**Dropped samples.** A non-finite y is a dropped read. The identifier joins the read samples
around it (model-free, see :mod:`accfb_mujoco.numerics.identification`). The state estimate
predicts it with the repair every estimator shares (:mod:`accfb_mujoco.numerics.dropout`), one per
run with its model in use (rebuilt when the model changes): from the latest estimate, or before
the first from a fit to the read samples (a held sample is corrected in the moments once found).
The samples a run predicts from an estimate while it uses its prior are kept with what they were
made from; when the run changes model they are predicted anew with the new one, and every live
window's moments change by their weights times the change (:meth:`SelfTuningEstimator._repredict`,
docs/equations.md (V12)): a wrong prior's predictions do not stay in the windows after it is left.

**Error bars.** Made with ``noise_std``, the estimator carries the standard deviation of every
estimate conditional on the model in use (:mod:`.selftuning_uncertainty`), read as :attr:`std
<SelfTuningEstimator.std>`; the model's own uncertainty is the identification's standard errors.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from .autogate import AutoGate
from .config import check_flag, is_number
from .dropout import noise_weights
from .equations import EquationSet, Moments, exact_constant_moments
from .estimator import Estimate, EstimatorConfig, per_run, slider_repair
from .handover import Handover
from .identification import Identification, Identifier, IdentifierConfig
from .quadrature import shift
from .samples import FIRST_SAMPLE, check_force, check_time
from .schedule import Schedule
from .selftuning_uncertainty import ModelForm, SelfTuningCovariance
from .uncertainty import EstimateStd

GATED = ("x_int", "x", "xdot", "x0", "xdot0", "window_x0", "window_xdot0")  # NaN where eps="auto" does not use them
MAX_PRIOR = 1e10  # a prior beyond this (in SI units) is refused as absurd
PLAN_AGES = 16  # ages per plan of SelfTuningEstimator._plan: a constant, so that no table depends on the runs
PLAN_RUNS = 64  # runs per solve of a plan: bounds its temporaries whatever the batch
Q_COND = 1e3  # the largest condition number of Q(s) through which the error bars take P^-1 = G Q^-1
CERTAIN = 1e4  # a rejection of the prior beyond this many times SelfTuningConfig.prior_chi2 acts at once


def check_prior(mass: float, damping: float, stiffness: float) -> tuple[float, float, float]:
    """The prior (m in kg, c in N*s/m, k in N/m) as floats; ValueError naming the bad one.

    m and k must be finite and > 0, c finite and >= 0, all at most 1e10.
    """
    values = []
    for name, unit, value, strict in (
        ("mass", "kg", mass, True),
        ("damping", "N*s/m", damping, False),
        ("stiffness", "N/m", stiffness, True),
    ):
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"prior {name} must be a number in {unit}, got {value!r}") from None
        bound = "> 0" if strict else ">= 0"
        if not np.isfinite(v) or (v <= 0 if strict else v < 0) or v > MAX_PRIOR:
            raise ValueError(f"prior {name} must be finite, {bound} and at most {MAX_PRIOR:g} {unit}, got {value}")
        values.append(v)
    return values[0], values[1], values[2]


@dataclass(frozen=True)
class SelfTuningEstimate(Estimate):
    """An :class:`~accfb_mujoco.numerics.estimator.Estimate` with the model that produced it (arrays (n_runs,)).

    mass, damping, stiffness : the model in use, kg, N*s/m, N/m.
    identified : bool, the model in use is an identified one (False: still the prior).

    Examples
    --------
    >>> import numpy as np
    >>> from accfb_mujoco import SelfTuningEstimator
    >>> est = SelfTuningEstimator(1.0, 2.0, 4.0, n_runs=2)
    >>> for k in range(101):  # at rest: no force, no acceleration
    ...     e = est.update(k * 1e-3, np.zeros(2), 0.0)
    >>> e.x.shape, e.mass, e.identified
    ((2,), array([1., 1.]), array([False, False]))
    """

    mass: np.ndarray | None = field(default=None, repr=False)
    damping: np.ndarray | None = field(default=None, repr=False)
    stiffness: np.ndarray | None = field(default=None, repr=False)
    identified: np.ndarray | None = field(default=None, repr=False)


@dataclass(frozen=True)
class SelfTuningConfig:
    """Tunables of :class:`SelfTuningEstimator`.

    estimator : EstimatorConfig
        eps, t_max, windows and the equation set of the state estimate (``quadrature`` unused). With
        ``eps="auto", max_std=M`` a run's estimate is used from the first sample at which its
        predicted position std is at most M (m), as the algebraic estimator's (:mod:`.autogate`):
        the estimator then needs ``noise_std``.
    identifier : IdentifierConfig or None
        The identifier's settings; None: the defaults, with ``bias`` set when the equation set
        estimates a bias.
    update_period : float
        How often, in s, the identifier is solved and the model in use refreshed.
    adopt : bool
        Switch to the identified model when it is trusted (default). False keeps the prior for
        good while the identifier still runs: the same estimator with a fixed model, for comparisons.
    prior_chi2 : float
        (ST-1): the prior is kept while the squared Mahalanobis distance of the identified model
        from it is at most this. 16.27: the 0.1 % point of chi-square with 3 degrees of freedom; 0
        adopts every trusted identification.
    prior_rejections : int
        The prior gives way once (ST-1) has rejected it at this many refreshes in a row (and
        returns when a refresh accepts it again); at once when the distance exceeds
        ``CERTAIN * prior_chi2`` (noise-free data). In the closed loop at 25 dB a single refresh
        rejected a prior equal to the plant in 1 % of 200 runs, for one refresh.

    Examples
    --------
    >>> from accfb_mujoco import EstimatorConfig, SelfTuningConfig
    >>> cfg = SelfTuningConfig(estimator=EstimatorConfig.recommended(), update_period=0.1)
    >>> cfg.update_period, cfg.adopt, cfg.estimator.equations.name
    (0.1, True, 'integral')
    """

    estimator: EstimatorConfig = field(default_factory=EstimatorConfig.recommended)
    identifier: IdentifierConfig | None = None
    update_period: float = 0.05
    adopt: bool = True
    prior_chi2: float = 16.27
    prior_rejections: int = 2

    def __post_init__(self) -> None:
        if not isinstance(self.estimator, EstimatorConfig):
            raise ValueError(f"estimator must be an EstimatorConfig, got {self.estimator!r}")
        if self.identifier is not None and not isinstance(self.identifier, IdentifierConfig):
            raise ValueError(f"identifier must be an IdentifierConfig or None, got {self.identifier!r}")
        check_flag("adopt", self.adopt)
        if not (is_number(self.update_period) and self.update_period > 0):
            raise ValueError(f"update_period must be a finite time > 0 s, got {self.update_period!r}")
        if not (is_number(self.prior_chi2) and self.prior_chi2 >= 0):
            raise ValueError(f"prior_chi2 must be a finite number >= 0, got {self.prior_chi2!r}")
        rejections = self.prior_rejections
        if not (isinstance(rejections, int) and not isinstance(rejections, bool) and rejections >= 1):
            raise ValueError(f"prior_rejections must be a whole number >= 1, got {self.prior_rejections}")

    def identifier_config(self) -> IdentifierConfig:
        if self.identifier is not None:
            return self.identifier
        return IdentifierConfig(bias="beta" in self.estimator.equations.unknowns)


class _Tables:
    r"""Model-free tables per window age s, cached: every window sees the same ages on a uniform grid.

    **The step.** Over [s0, s0 + h] the linear interpolant of z between the interval's samples and
    the held force add to the moments weights that depend on s0 and h alone: with T the binomial
    shift of :func:`~accfb_mujoco.numerics.quadrature.shift` and wa, wb, held the interval's own
    weights of its start and end values and of a constant,

    .. math::
        \int_{s_0}^{s_0+h} \tau^j y = y_{\rm prev} A_j + y B_j + \text{(force part)},
        \qquad A = T w_a, \quad B = T w_b, \quad H = T\,\text{held},

    kept as the rows [A, B, H], shape (3, n), per (s0, h).

    **The solve.** q(s) is linear in mu = [Y_0..Y_(ny-1), V_0..V_(nv-1), z (if used)]: probed on the unit
    moments, q = Q(s) mu. P and Q are affine in (a, b), so the augmented [P | Q] is the sum of
    three matrices per age (a piece that is zero for the set is left out).

    **In blocks.** A run of t_max or less never meets an age twice, so each table is made for
    ``BLOCK`` ages ahead at once (s, s + h, ..., vectorised) while the grid is uniform (the same h
    as the interval before), one age at a time otherwise. The values of an age depend only on the
    sequence of sample times, never on the number of runs.
    """

    MAX_CACHED = 20_000  # ages, up to about 4.5 kB each with the bias set (simulation/budget.py counts them)
    BLOCK = 128

    def __init__(self, eq: EquationSet) -> None:
        self.eq = eq
        self.n = max(eq.n_y_moments, eq.n_v_moments)
        self.n_eq = len(eq.unknowns)
        # mu holds the moments the right-hand side uses: Y_0..Y_(ny-1), V_0..V_(nv-1), and z if it is used
        self.ny, self.nv = eq.n_y_moments, eq.n_v_moments
        probe = Moments(Y=np.zeros((1, self.ny)), V=np.zeros((1, self.nv)), z=np.ones(1))
        self.uses_z = bool(np.any(eq.rhs(1.3, 0.5, 0.5, probe)))
        self.n_mu = self.ny + self.nv + int(self.uses_z)
        self._unit = np.eye(self.n_mu)
        self._steps: dict[tuple[float, float], np.ndarray] = {}
        self._augmented: dict[float, np.ndarray] = {}  # [P | Q]'s three pieces per age (augmented())
        self._h_key: float | None = None  # the latest interval, rounded: the key of the step tables
        self._h, self._block = float("nan"), 1
        self._uses: tuple[bool, bool] | None = None  # whether [P | Q] depends on a, on b at all

    def interval(self, h: float) -> None:
        """Tell the tables the latest interval h (s): blocks ahead only while it repeats."""
        key = round(h, 15)
        self._block = self.BLOCK if key == self._h_key else 1
        self._h, self._h_key = h, key

    @property
    def h(self) -> float:
        """The latest interval in s."""
        return self._h

    @property
    def block(self) -> int:
        """How many ages ahead the tables are made: ``BLOCK`` on a uniform grid, else 1."""
        return self._block

    def _ages(self, s: float) -> np.ndarray:
        return s + self._h * np.arange(self._block)

    def step(self, s0: float, key: float | None = None) -> np.ndarray:
        """[A, B, H] (3, n) of the latest interval h from age s0 (``key``: s0 rounded as the tables key it)."""
        h = self._h
        rows = self._steps.get((round(s0, 12) if key is None else key, self._h_key))
        if rows is None:
            if len(self._steps) >= self.MAX_CACHED:
                self._steps.clear()
            n, s = self.n, self._ages(s0)
            T = shift(s, n)  # (block, n, n)
            block = np.einsum("kij,pj->kpi", T, _local_weights(h, n))
            for sk, rows_k in zip(s.tolist(), block, strict=True):
                self._steps[(round(sk, 12), self._h_key)] = rows_k
            rows = block[0]
        return rows

    def augmented(self, s: float) -> np.ndarray:
        """[P | Q] at age s as its three pieces (3, n_eq, n_eq + n_mu): at (a, b) = (0, 0), per unit a and
        per unit b (:attr:`uses` says which of the last two are not zero)."""
        pieces = self._augmented.get(round(s, 12))
        if pieces is None:
            if len(self._augmented) >= self.MAX_CACHED:
                self._augmented.clear()
            eq, n, unit = self.eq, self.n, self._unit
            t = self._ages(s)
            U = exact_constant_moments(t[:, None], n)  # the linear interpolant integrates constants exactly
            unit = np.broadcast_to(unit, (t.size, *unit.shape))  # the unit moments at every age
            ny, nv = self.ny, self.nv
            z = unit[..., ny + nv] if self.uses_z else np.zeros(unit.shape[:-1])
            mom = Moments(Y=unit[..., :ny], V=unit[..., ny : ny + nv], z=z)
            A0, Aa, Ab = (
                np.concatenate(
                    [
                        np.broadcast_to(eq.matrix(t, a, b, U), (t.size, self.n_eq, self.n_eq)),
                        np.swapaxes(eq.rhs(t[:, None], a, b, mom), 1, 2),
                    ],
                    axis=2,
                )
                for a, b in ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0))
            )
            Aa, Ab = Aa - A0, Ab - A0
            if self._uses is None:
                self._uses = (bool(Aa.any()), bool(Ab.any()))
            stacked = np.stack([A0, Aa, Ab], axis=1)  # (ages, 3, n_eq, n_eq + n_mu)
            for k, tk in enumerate(t.tolist()):
                self._augmented[round(tk, 12)] = stacked[k]
            pieces = stacked[0]
        return pieces

    def stacked(self, ages: list[float], keys: list[float]) -> np.ndarray:
        """:meth:`augmented` at every age, in order, as one array (ages, 3, n_eq, n_eq + n_mu); ``keys`` the
        ages rounded as the cache keys them. A missing age makes a block that may replace later ages'
        entries, so each is read after the ones before it are made."""
        get, out = self._augmented.get, []
        for age, key in zip(ages, keys, strict=True):
            p = get(key)
            out.append(self.augmented(age) if p is None else p)
        return np.array(out)

    @property
    def uses(self) -> tuple[bool, bool]:
        """Whether [P | Q] depends on a, and on b (after the first :meth:`augmented`)."""
        return self._uses


class SelfTuningEstimator:
    """The algebraic state estimate with an identified model; see the module docstring.

    Parameters
    ----------
    prior_mass, prior_damping, prior_stiffness : float
        The prior model: m in kg (> 0), c in N*s/m (>= 0), k in N/m (> 0).
    config : SelfTuningConfig, optional
    n_runs : int
        Number of independent runs estimated at once; each identifies its own model.
    noise_std : float, array of shape (n_runs,) or "estimated", optional
        The accelerometer noise's sigma in m/s^2 (>= 0): the estimates then carry their standard
        deviations (:attr:`std`, :mod:`.selftuning_uncertainty`). "estimated": the sigma the
        identifier estimates from the same samples (``Identification.noise_std`` at the latest
        refresh; NaN standard deviations until it has one). None (the default): none, at no cost.

    Notes
    -----
    Call :meth:`update` once per sample with the force u in N held over the interval that ends at
    t (the force under which y was read; the pairing of :mod:`accfb_mujoco.numerics.api`); the
    first sample's force is the one acting before it.

    The windows are stacked: their model-free moments are one array, advanced by one product per
    sample. Per sample only the window that supplies the estimate is evaluated (two in the
    cross-fade), one product with its plan G = P^-1 Q for the model in use (:meth:`_plan`).

    Examples
    --------
    A forced slider (m = 1 kg, c = 2 N*s/m, k = 4 N/m) from a prior 20 % heavy and 12 % soft,
    noise-free at 1 kHz for 1.5 s (simulated exactly with :class:`~accfb_mujoco.LinearSystem`):

    >>> import numpy as np
    >>> from accfb_mujoco import SelfTuningEstimator, from_mechanical
    >>> sys = from_mechanical([[1.0]], [[2.0]], [[4.0]], [1.0], [[1.0]])
    >>> Phi, Gamma = sys.zoh(1e-3)
    >>> est, x, u_held = SelfTuningEstimator(1.2, 2.0, 3.5), np.zeros(2), 0.0
    >>> for k in range(1501):
    ...     t = k * 1e-3
    ...     e = est.update(t, sys.C[0] @ x + sys.Dy[0] * u_held, u_held)  # y read at t, u (N) held until t
    ...     true_x = x[0]
    ...     u_held = np.sin(3.0 * t) + 0.5 * np.sin(7.0 * t)  # the force from t on
    ...     x = Phi @ x + Gamma * u_held
    >>> print(f"model in use: m = {e.mass[0]:.4f} kg, c = {e.damping[0]:.4f} N*s/m, k = {e.stiffness[0]:.4f} N/m")
    model in use: m = 1.0000 kg, c = 2.0000 N*s/m, k = 4.0000 N/m
    >>> bool(e.identified[0]), bool(abs(e.x[0] - true_x) < 1e-6)
    (True, True)
    """

    def __init__(
        self,
        prior_mass: float,
        prior_damping: float,
        prior_stiffness: float,
        config: SelfTuningConfig | None = None,
        n_runs: int = 1,
        noise_std=None,
    ) -> None:
        m, c, k = check_prior(prior_mass, prior_damping, prior_stiffness)
        if not (isinstance(n_runs, (int, np.integer)) and n_runs >= 1):
            raise ValueError(f"n_runs must be a whole number >= 1, got {n_runs}")
        self.config = config or SelfTuningConfig()
        self.n_runs = n_runs = int(n_runs)
        self.prior = (m, c, k)
        # the model in use; replaced at a refresh, never changed in place (the estimates share them)
        self.mass, self.damping, self.stiffness = (np.full(n_runs, v) for v in (m, c, k))
        self.identified = np.zeros(n_runs, dtype=bool)
        self.prior_distance = np.full(n_runs, np.nan)  # d^T Sigma^-1 d of (ST-1) at the latest refresh
        self._rejections = np.zeros(n_runs, dtype=np.int64)  # refreshes in a row at which (ST-1) rejected the prior
        self.identifier = Identifier(self.config.identifier_config(), n_runs)
        self.identification: Identification | None = None
        eq = self.config.estimator.equations
        self._tables = _Tables(eq)
        self._i = {name: eq.index(name) for name in ("x_int", "x", "xdot", "x0", "xdot0")}
        self._columns = tuple(self._i.values())  # gamma's columns of those unknowns, in that order
        self._i_bias = eq.index("beta") if "beta" in eq.unknowns else None
        n, n_windows = self._tables.n, self.config.estimator.windows
        # per window: its age (None before it starts), start time, x_int offset, and model-free moments
        # [sample part of int s^j y, force part of int s^j y times m, int s^j u] (exact under the hold)
        self._schedule = Schedule(self.config.estimator)  # the windows' starts, restarts and cross-fade
        self._tol = 1e-9 * max(self.config.estimator.t_max, 1.0)  # s: times closer than this are equal
        self._age: list[float | None] = [None] * n_windows  # each window's age for its tables (None: not started)
        self._start = [0.0] * n_windows
        self._age_keys: list[float | None] = [None] * n_windows  # round(age, 12): the tables' and plans' key
        self._offset = np.zeros((n_windows, n_runs))
        self._moments = np.zeros((n_windows, n_runs, 3, n))
        self._weights = np.zeros((n_windows, 3, n))  # the step's [A, B, H] per window (zero: not started)
        self._values = np.zeros((n_runs, 3, 3))  # what multiplies A, B, H in each of the three moments
        self._mu = np.empty((n_runs, self._tables.n_mu))  # a window's mu = [Y, V, z] with the model's m
        self._plans: list[tuple[dict[float, int], np.ndarray] | None] = [None] * n_windows
        self._jplans: list[tuple | None] = [None] * n_windows  # P^-1 [Aa | Ab] per plan, for the error bars (V10)
        self._lplans: list[tuple | None] = [None] * n_windows  # a plan's rows of the fields on the noise state (V8)
        tab = self._tables
        # mu's force parts times m, [Ju, Uu], in a window's moments (n_runs, 3 n) flat (z's place: its own)
        at = [tab.n + a for a in range(tab.ny)] + [2 * tab.n + b for b in range(tab.nv)]
        self._force_at = np.array(at + [0] * tab.uses_z)
        self._fplans: list[tuple | None] = [None] * n_windows  # the model's rows of the fields, for the std's records
        self._solved: list[tuple | None] = [None] * n_windows  # each window's latest (age key, gamma) (_solve)
        self._form_model: tuple | None = None  # ((mass, damping, stiffness), ModelForm.factors) of the model in use
        nan = np.full(n_runs, np.nan)
        # fields of a window's solution as the algebraic estimator's (ESTIMATE_FIELDS): int x, x, xdot (and the
        # bias) blended in a hand-over; a window's own x(0) and start the dominant's; x(0) of the run frozen
        # when window 0 first ends; int x carried into new windows
        mixed = (0, 1, 2) + (() if self._i_bias is None else (8,))
        self._handover = Handover(self._solution, mixed, (5, 6, 7), (3, 4), 0, (nan, nan))
        self._x0 = self._handover.initial
        self._t_prev: float | None = None
        self._y_prev = self._u_prev = None
        self._next_refresh = -np.inf
        self._last: SelfTuningEstimate | None = None  # the estimate at the latest sample
        self._anchor: tuple | None = None  # (t, estimate) the latest estimate before a blind spell
        self._repairs: list = [None] * n_runs  # each run's dropout repair, with its model in use (_set_model)
        self._repaired: list = [None] * n_runs  # the (a, b) of each run's repair
        self._pending = False  # a repair holds a sample to find later (any run)
        # the samples each run dropped and predicted from an estimate while it used its prior, still in
        # a live window: made anew with the model it adopts (:meth:`_repredict`, (V12))
        self._held: list[list[_Held]] = [[] for _ in range(n_runs)]
        self._held_model: list = [None] * n_runs  # the (a, b, m) they were predicted with, per run
        self._awaiting: list[_Held] = []  # the held samples of the latest sample (their next sample unknown)
        self._settled = False  # an estimate existed with nothing pending (the early drops behind)
        self._opened = False  # windows (re)started after the latest sample
        self._remade = False  # held samples were made anew during this update
        self._kept = False  # a repair keeps samples (any run)
        # the standard deviations conditional on the model in use (:mod:`.selftuning_uncertainty`), with noise_std
        self._variance: SelfTuningCovariance | None = None
        self._std_supplied = None  # what supplied the latest estimate (its std computed when read)
        # before the first estimate, with noise_std: each sample's time and step rows, the sample each
        # window last started at, the runs with a dropped sample fitted, and the repairs' record of
        # how they predicted them (:meth:`_cover_early`); None once covered
        self._early: list | None = [] if noise_std is not None else None
        self._early_weights: list = []
        self._early_begins: list = [None] * n_windows
        self._early_fit = np.zeros(n_runs, dtype=bool)
        self._early_unfit = np.zeros(n_runs, dtype=bool)  # of those, a window started before covered: not covered
        self._early_predictions: list = []
        self._std: EstimateStd | None = None
        self._model_cov: np.ndarray | None = None  # Cov of the identified model in use, (R, 3, 3); 0 for the prior
        self._sigma_estimated = isinstance(noise_std, str)
        if self._sigma_estimated and noise_std != "estimated":
            raise ValueError(f'noise_std must be a sigma in m/s^2 or "estimated", got {noise_std!r}')
        if noise_std is not None:
            sigma = np.full(n_runs, np.nan) if self._sigma_estimated else per_run(noise_std, n_runs)
            if not (self._sigma_estimated or np.all(np.isfinite(sigma) & (sigma >= 0))):
                raise ValueError(f"noise_std must be a finite sigma >= 0 m/s^2, got {noise_std}")
            self._sigma = sigma
            tab = self._tables
            z = tab.ny + tab.nv if tab.uses_z else None
            rows = (*self._columns, self._i_bias)
            self._variance = SelfTuningCovariance(n_windows, n, rows, tab.ny, tab.n_mu, z, n_runs)
        self._gate: AutoGate | None = None  # eps="auto": which runs' estimates are used (:class:`~.autogate.AutoGate`)
        if self.config.estimator.auto:
            if noise_std is None:
                raise ValueError(
                    "eps='auto' needs the noise's standard deviation: give noise_std in m/s^2 (or \"estimated\")"
                )
            self._gate = AutoGate(self.config.estimator.max_std, n_runs)
        self._set_model()

    @property
    def carries_std(self) -> bool:
        """Whether the estimates carry their standard deviations (made with ``noise_std``)."""
        return self._variance is not None

    @property
    def std(self) -> EstimateStd | None:
        """The standard deviations of the latest sample's estimate, per run: the noise's share with
        the model in use plus the identified model's own (:mod:`.selftuning_uncertainty`); NaN where
        no estimate exists (with eps="auto", where the run's estimate is not used yet, and for a run
        whose sample dropped before its first estimate, while the repair still holds one to find);
        None without ``noise_std``."""
        s = self._raw_std()
        gate = self._gate
        if gate is None or s is None or gate.all_used:
            return s
        used = gate.used
        return EstimateStd(
            *(np.where(used, getattr(s, f), np.nan) for f in ("x_int", "x", "xdot", "x0", "xdot0")),
            bias=None if s.bias is None else np.where(used, s.bias, np.nan),
            cov_x_xdot=np.where(used, s.cov_x_xdot, np.nan),
        )

    def _raw_std(self) -> EstimateStd | None:
        """The standard deviations of the latest sample's estimate, per run: the noise's share with
        the model in use plus the identified model's own, of the supplying windows whether used or not
        (eps="auto" decides from it)."""
        if self._variance is None:
            return None
        if self._std is None:
            self._std = self._variance.std_of(self._std_record(), self._i_bias is not None)
        return self._std

    @property
    def defers_std(self) -> bool:
        """Whether :meth:`std_parts` may stand for :attr:`std` (``noise_std`` given, eps fixed)."""
        return self._variance is not None and self._gate is None

    def std_parts(self) -> tuple | None:
        """What :attr:`std` is made from at the latest sample, for :func:`~.selftuning_uncertainty.std_rows`
        to make it with other samples' at once (a loop that records the standard deviations a block at a
        time); None without an estimate or without ``noise_std``. Not with eps="auto" (its gate reads
        them at every sample)."""
        if self._variance is None or self._gate is not None:
            return None
        if self._std is not None:  # (read already: its numbers as they are)
            return ("made", self._std)
        return self._std_record()

    def _std_record(self) -> tuple | None:
        """:meth:`~.selftuning_uncertainty.SelfTuningCovariance.record` of the latest sample."""
        supplied = self._std_supplied
        if supplied is None:
            return None
        model = self._model_cov is not None
        sources = [self._std_source(supplied[0], model)]
        if supplied[2] != 1.0:
            sources.append(self._std_source(supplied[1], model))
        return self._variance.record(supplied, sources, self._sigma, self._i_bias is not None, self._model_cov)

    def _std_source(self, j: int, model: bool) -> tuple:
        """Window j's part of :meth:`_std_record`: (j, L, z, i, form, now, rows), its plan's rows of
        the fields on the noise state (V8), made once per plan, at its latest age's index i; with the
        model's share (``model``) what makes its d gamma / d(m, c, k) of the fields: the plan's
        :class:`~.selftuning_uncertainty.ModelForm` and (f, gamma) now (f the force parts of mu times
        m, -u_prev on z), or where that form does not hold the plan's W of the fields
        (:meth:`_jacobian_plan`, (runs, ages, 6 * 3, 3 n + 2)) and the v it multiplies now
        (:meth:`_model_jacobian`); and the plan's dict of its rows on a support
        (:func:`~.selftuning_uncertainty._plan_rows`, filled by a std read at its sample)."""
        key = self._age_keys[j]
        plan = self._plans[j]
        if plan is None or key not in plan[0]:
            self._G_noise(j)  # makes the window's plan
            plan = self._plans[j]
        made = self._lplans[j]
        if made is None or made[0] is not plan[0]:
            var = self._variance
            made = self._lplans[j] = (plan[0], var.fields(j, plan[1]), var.z_fields(plan[1]), {})
        i = plan[0][key]
        if not model:
            return j, made[1], made[2], i, None, None, made[3]
        jm = self._fplans[j]
        if jm is None or jm[0] is not plan[0]:
            jm = self._fplans[j] = (plan[0], self._model_form(plan))
        R = self.n_runs
        if isinstance(jm[1], np.ndarray):
            v = np.concatenate([self._moments[j].reshape(R, -1), self._y_prev[:, None], self._u_prev[:, None]], axis=1)
            return j, made[1], made[2], i, jm[1], v, made[3]
        solved = self._solved[j]  # gamma of the window now (:meth:`_solve`, at this sample)
        gamma = solved[1] if solved is not None and solved[0] == key else self._solve(j)
        f = self._moments[j].reshape(R, -1)[:, self._force_at]  # mu's force parts times m, -u_prev on z
        if self._tables.uses_z:
            f[:, -1] = -self._u_prev
        return j, made[1], made[2], i, jm[1], (f, gamma), made[3]

    def _model_form(self, plan: tuple):
        """What makes d gamma / d(m, c, k) of the fields at the plan's ages: where Q is square, free of
        the model and well conditioned (the integral sets; :meth:`_p_inverse`), J = G sigma with
        sigma from gamma and v now (:class:`~.selftuning_uncertainty.ModelForm`): no product per run
        and age here. Otherwise the plan's W of the fields (:meth:`_jacobian_plan`)."""
        ne = self._tables.n_eq
        G, pieces = plan[1], plan[2]
        Q = pieces[:, 0, :, ne:]
        if Q.shape[-1] == ne and not pieces[:, 1:3, :, ne:].any():
            Q_inv = np.linalg.inv(Q)
            cond = np.abs(Q).sum(axis=-2).max(axis=-1) * np.abs(Q_inv).sum(axis=-2).max(axis=-1)  # in the 1-norm
            if cond.max() <= Q_COND:
                moved = pieces[:, 1:3]  # per unit a and b: on P's columns alone
                rows = np.flatnonzero(np.abs(moved).sum(axis=(0, 1, 3)))
                ages = moved.shape[0]
                model, now = self._form_model, (self.mass, self.damping, self.stiffness)
                if model is None or any(a is not b for a, b in zip(model[0], now, strict=True)):  # once per model
                    model = self._form_model = (now, ModelForm.factors(*now))
                tables = self._tables
                return ModelForm(
                    np.ascontiguousarray(Q_inv[..., rows]),
                    np.ascontiguousarray(moved[:, :, rows, :ne]).reshape(ages, 2 * rows.size, ne),
                    np.ascontiguousarray(G[:, :, self._variance.field_rows]),
                    *model[1],
                    (tables.ny, tables.nv, tables.uses_z),
                )
        return self._jacobian_plan(plan, self._variance.field_rows)

    def _mu_of(self, j: int) -> np.ndarray:
        """mu = [Y, V, z] of window j with each run's model, (n_runs, n_mu) (:meth:`_solve`'s, as arrays)."""
        tables, M, m = self._tables, self._moments[j], self.mass[:, None]
        ny, nv = tables.ny, tables.nv
        parts = [M[:, 0, :ny] + M[:, 1, :ny] / m, M[:, 2, :nv] / m]
        if tables.uses_z:
            parts.append((self._y_prev - self._u_prev / self.mass)[:, None])
        return np.concatenate(parts, axis=1)

    def _model_fields(self, j: int) -> np.ndarray:
        """:meth:`_model_jacobian`'s rows of the fields (those of
        :meth:`~.selftuning_uncertainty.SelfTuningCovariance.fields`), (n_runs, 6, 3)."""
        return self._model_jacobian(j)[:, self._variance.field_rows]

    def _model_jacobian(self, j: int) -> np.ndarray:
        r"""d gamma / d(m, c, k) of window j at its latest age, per run, (n_runs, n_eq, 3) (V10).

        [P | Q] = A0 + a Aa + b Ab with a = -c/m, b = -k/m and P gamma = Q mu, gamma = G mu, so
        d gamma/da = P^-1 (Aa_Q - Aa_P G) mu = T_a mu (and b alike), and mu depends on m through its
        force parts: d mu/dm = -[J/m, V, u_prev/m... ] / m (the force parts' 1/m). With the chain
        rule (da/dm = c/m^2, da/dc = -1/m; b alike) and mu, d mu/dm linear in the window's moments and
        the latest sample v = [Ys, Ju, Uu, y_prev, u_prev] for the model in use, J = W v: one product
        per sample, W made once per plan (:meth:`_jacobian_plan`)."""
        self._G_noise(j)  # makes the window's plan if needed
        plan = self._plans[j]
        made = self._jplans[j]
        if made is None or made[0] is not plan[0]:
            made = self._jplans[j] = (plan[0], self._jacobian_plan(plan))
        R = self.n_runs
        v = np.concatenate([self._moments[j].reshape(R, -1), self._y_prev[:, None], self._u_prev[:, None]], axis=1)
        return np.einsum("rkiv,rv->rik", made[1][:, plan[0][self._age_keys[j]]], v)

    def _p_inverse(self, pieces: np.ndarray, G: np.ndarray, columns: np.ndarray) -> np.ndarray:
        """P^-1's ``columns`` (n_runs, ages, n_eq, len(columns)) with each run's model at the ages of
        ``pieces`` (their [P | Q] as :meth:`_Tables.stacked`), G = P^-1 Q the plan's.

        Where Q is square, free of the model and well conditioned (the integral sets), P^-1 = G Q^-1:
        one inverse per age for every run and products, not one inverse per run and age (as many
        small LAPACK calls as the plan's own solves). Otherwise (and when an age's Q has a
        condition number above ``Q_COND`` in the 1-norm) P^-1 itself."""
        ne = self._tables.n_eq
        Q = pieces[:, 0, :, ne:]
        if Q.shape[-1] == ne and not pieces[:, 1:3, :, ne:].any():
            Q_inv = np.linalg.inv(Q)
            cond = np.abs(Q).sum(axis=-2).max(axis=-1) * np.abs(Q_inv).sum(axis=-2).max(axis=-1)  # in the 1-norm
            if cond.max() <= Q_COND:
                return G @ Q_inv[..., columns]
        P = pieces[None, :, 0, :, :ne] + self._a4 * pieces[None, :, 1, :, :ne] + self._b4 * pieces[None, :, 2, :, :ne]
        return np.linalg.inv(P)[..., columns]

    def _mu_maps(self) -> tuple[np.ndarray, np.ndarray]:
        """mu = A v and d mu/dm = B v with each run's m, (n_runs, n_mu, 3 n + 2) each, v = [Ys, Ju, Uu,
        y_prev, u_prev] (the moments' rows of n each, the latest sample and its force): A and B
        pick and scale v's entries. Made once per model."""
        if self._maps is None:
            tables = self._tables
            n, ny, nv = tables.n, tables.ny, tables.nv
            inv = 1.0 / self.mass
            A, B = (np.zeros((self.n_runs, tables.n_mu, 3 * n + 2)) for _ in range(2))
            i_y, i_v = np.arange(ny), np.arange(nv)
            A[:, i_y, i_y] = 1.0
            A[:, i_y, n + i_y] = inv[:, None]
            A[:, ny + i_v, 2 * n + i_v] = inv[:, None]
            B[:, i_y, n + i_y] = B[:, ny + i_v, 2 * n + i_v] = -(inv * inv)[:, None]
            if tables.uses_z:
                A[:, ny + nv, 3 * n], A[:, ny + nv, 3 * n + 1] = 1.0, -inv
                B[:, ny + nv, 3 * n + 1] = inv * inv
            self._maps = (A, B)
        return self._maps

    def _jacobian_plan(self, plan: tuple, fields=None) -> np.ndarray:
        """W (n_runs, ages, 3, n_eq, 3 n + 2) of :meth:`_model_jacobian` at the plan's ages (a view);
        with ``fields`` (gamma's rows) those rows alone, as (n_runs, ages, 3 len(fields), 3 n + 2),
        (field, parameter) by (field, parameter): J = W v in one product.

        T_a = P^-1 (Aa_Q - Aa_P G) and T_b likewise, combined by the chain rule into the rows on m,
        c and k, on mu = A v, plus G d mu/dm = G B v on m's. [P | Q] moves with (a, b) on a few of
        its rows only (two of the integral set's six), so the brackets have those rows alone and
        need P^-1's columns of them: with the chain rule and A applied to those rows first, W is one
        product per run and age of P^-1's columns (n_eq, r) and the rows (r, 3 (3 n + 2))."""
        tables, ne = self._tables, self._tables.n_eq
        n_mu, R, width = tables.n_mu, self.n_runs, 3 * tables.n + 2
        keys = list(plan[0])
        pieces = plan[2]  # (ages, 3, n_eq, n_eq + n_mu)
        G = plan[1]  # (runs, ages, n_eq, n_mu)
        moved = pieces[:, 1:3]  # per unit a and b
        rows = np.flatnonzero(np.abs(moved).sum(axis=(0, 1, 3)))
        moved = moved[:, :, rows]  # (ages, 2, r, n_eq + n_mu)
        ages, r = len(keys), rows.size
        # (runs, ages, 2, r, n_mu): rows of Aa_Q - Aa_P G, b's (a's and b's rows in one product per run and age)
        X = moved[..., ne:] - (moved[..., :ne].reshape(ages, 2 * r, ne) @ G).reshape(R, ages, 2, r, -1)
        m, c, k = (v[:, None, None, None] for v in (self.mass, self.damping, self.stiffness))
        X_a, X_b = X[:, :, 0], X[:, :, 1]
        # the chain rule (da/dm = c/m^2, da/dc = -1/m; b alike): (runs, ages, r, 3, n_mu) on m, c, k
        X = np.stack([X_a * (c / m**2) + X_b * (k / m**2), -X_a / m, -X_b / m], axis=3)
        A, B = self._mu_maps()
        # A and B are per run: one product per run over all of its ages
        X = (X.reshape(R, -1, n_mu) @ A).reshape(R, ages, rows.size, 3 * width)
        P_inv = self._p_inverse(pieces, G, rows)
        if fields is not None:  # those rows of P^-1 and G alone
            f = len(fields)
            W = (P_inv[:, :, fields] @ X).reshape(R, ages, f, 3, width)
            W[:, :, :, 0] += (G[:, :, fields].reshape(R, -1, n_mu) @ B).reshape(R, ages, f, width)
            return W.reshape(R, ages, 3 * f, width)
        W = (P_inv @ X).reshape(R, ages, ne, 3, width).swapaxes(2, 3)
        W[:, :, 0] += (G.reshape(R, -1, n_mu) @ B).reshape(R, ages, ne, width)
        return W

    def _G_noise(self, j: int) -> np.ndarray:
        """G(s) = P^-1 Q of window j at its latest age with each run's model, (n_runs, n_eq, n_mu)."""
        key = self._age_keys[j]
        plan = self._plans[j]
        if plan is None or key not in plan[0]:
            plan = self._plans[j] = self._plan(self._age[j])
        return plan[1][:, plan[0][key]]

    def _shared_model(self) -> bool:
        """Whether every run has the same model in use."""
        return self.n_runs == 1 or all(bool((a == a[0]).all()) for a in (self.mass, self.damping, self.stiffness))

    def _set_model(self) -> None:
        """The arrays derived from the model in use, for the solves until the next change."""
        m = self.mass
        self._m2 = m[:, None]
        self._a4 = (-self.damping / m)[:, None, None, None]
        self._b4 = (-self.stiffness / m)[:, None, None, None]
        self._plans = [None] * len(self._plans)
        self._maps = None  # :meth:`_mu_maps`, made anew for this model
        bias = self._i_bias is not None
        for r, (a, b) in enumerate(zip((-self.damping / m).tolist(), (-self.stiffness / m).tolist(), strict=True)):
            if self._repaired[r] != (a, b):  # the model changed: a repair of the new one
                self._keep_predictions(r)
                track = self._variance is not None and self._early is not None
                self._repairs[r], self._repaired[r] = slider_repair(a, b, bias, 1, track), (a, b)
            if self._held[r] and self._held_model[r] != (a, b, float(m[r])):
                self._repredict(r, a, b, float(m[r]))

    def _keep_predictions(self, r: int) -> None:
        """Run r's repair's record of its predictions from read samples, kept as run r's (:meth:`_cover_early`)."""
        repair = self._repairs[r]
        if repair is not None and repair.predictions:
            self._early_predictions += [(kind, t, r, *rest) for kind, t, _, *rest in repair.predictions]
            repair.predictions = []

    def update(self, t: float, y, u) -> SelfTuningEstimate | None:
        """Take the sample y (m/s^2, NaN if dropped) read at t (s) under the force u (N); the estimate or None."""
        t = float(t)
        y, u = per_run(y, self.n_runs), per_run(u, self.n_runs)
        single = self.n_runs == 1
        check_force(float(u[0]) if single else u)  # a run alone: a float, no numpy reduction
        read = np.isfinite(y)
        all_read = bool(read[0] if single else read.all())
        if self._t_prev is None and not all_read:
            raise ValueError(FIRST_SAMPLE)
        check_time(t, self._t_prev)
        refresh = t >= self._next_refresh - self._tol
        ident = self.identifier.take(t, y, u, read, all_read, refresh)  # the samples checked above
        var = self._variance
        t_prev = self._t_prev
        if refresh:
            self._next_refresh = t + self.config.update_period
            if var is not None and not all_read:  # the anchor from the previous estimate, with its model
                self._anchor_noise()
            self._forget_held()
            self._adopt(ident)
        h = None if t_prev is None else t - t_prev
        new = None
        held = ()
        if not all_read:
            if var is not None:  # the predicted sample's noise, before the windows move on
                new = self._dropped_noise(t, h, ~read)
            y = self._predict(t, h, y, u, ~read)
            held = self._hold(t, h, y, u, ~read, new)
        if t_prev is None:
            if var is not None:
                self._early.append(t)
                self._early_weights.append(np.zeros_like(self._weights))
            self._schedule.first(t)
            self._begin(0, t, np.zeros(self.n_runs))
            self._t_prev, self._y_prev, self._u_prev = t, y, u
            self._record(t, h, y, u)
            if var is not None:
                var.first()
                self._std, self._std_supplied = None, None
            return None
        self._advance(h, y, u)
        if self._awaiting or held:
            for sample in self._awaiting:
                sample.t_after = t
            self._awaiting = held
        if var is not None:
            var.step(self._weights, new)
            if self._early is not None:
                self._early.append(t)
                self._early_weights.append(self._weights.copy())
        self._schedule.advance(t, None)
        self._t_prev, self._y_prev, self._u_prev = t, y, u
        fields = self._handover.estimate(self._schedule.supplied)  # the supplying windows' (:mod:`.handover`)
        if fields is None or self._pending:
            if fields is None and self._last is not None:  # a blind spell starts: predict from its last estimate
                self._anchor = (t_prev, self._last)
            if self._record(t, h, y, u):
                fields = self._handover.estimate(self._schedule.supplied)  # from the mended moments
        elif self._kept:
            for repair in self._repairs:
                repair.clear()
            self._kept = False
        self._last = estimate = None if fields is None else self._as_estimate(fields)
        due = self._schedule.due
        if var is not None:
            supplied = None if fields is None else self._schedule.supplied
            if self._early is not None and fields is not None and not self._pending:
                self._cover_early()
            self._std, self._std_supplied = None, supplied
            if due:  # computed now, before the windows restart
                self._raw_std()
                var.start(due, supplied, self._G_noise, self._shared_model(), self._model_fields, t)
        if self._gate is not None and fields is not None:  # the supplier, before a restart changes its start
            old = self._schedule.supplied[0]
            supplier = (old, self._schedule.start[old])
        if not self._settled:
            self._settled = fields is not None and not self._pending
        self._opened = self._remade = False
        if due:  # restarts at t_max and the staggered first starts
            self._opened = True
            self._handover.start(due, t, fields, np.zeros(self.n_runs), self._open)
        if self._gate is not None:
            return self._gated(t, estimate, supplier if fields is not None else None)
        return estimate

    def _gated(self, t: float, estimate: SelfTuningEstimate | None, supplier) -> SelfTuningEstimate | None:
        """eps="auto" (:class:`~.autogate.AutoGate`): the estimate of the runs whose supplying window
        (``supplier``: its slot and start time) is good enough by its position std, NaN elsewhere
        (None when no run's is); the windows, and everything carried, are unchanged."""
        gate = self._gate
        if estimate is None:
            gate.blind()
            return None
        x_std = self._raw_std().x
        used = gate.update(t, supplier, self._schedule.supplied[2], float(x_std[0]) if self.n_runs == 1 else x_std)
        if gate.all_used:
            return estimate
        if not gate.any_used:
            return None
        used = np.asarray(used)
        gated = {name: np.where(used, getattr(estimate, name), np.nan) for name in GATED}
        if estimate.bias is not None:
            gated["bias"] = np.where(used, estimate.bias, np.nan)
        return replace(estimate, **gated)

    def auto_warning(self) -> str | None:
        """With eps="auto": one line for the runs whose estimate never reached max_std so far, or was
        given up (:meth:`.autogate.AutoGate.warning`); None otherwise."""
        return None if self._gate is None else self._gate.warning()

    def _anchor_noise(self) -> None:
        """The anchor's components := the state the previous sample's estimate left (V6), with the
        model that made it (at a refresh, before the model may change; at most once per estimate)."""
        var = self._variance
        if self._last is not None and self._std_supplied is not None and var.anchored_at != self._t_prev:
            var.anchor(self._std_supplied, self._G_noise, self._shared_model(), self._t_prev)

    def _dropped_noise(self, t: float, h: float, dropped: np.ndarray):
        """The noise of this sample's dropped reads as rows of the noise state (V7), as :meth:`_predict`
        predicts them, per run with its model: (rows (R, d), the runs covered), or None.

        From the previous sample's estimate, C Phi(h) times the state it left (the anchor, assigned
        once per estimate: at a restart or a model change before they act); in a blind spell from
        the estimate that began it, over every interval since; before the first estimate the read
        samples were fitted (:meth:`_cover_early` finds those runs' covariance at the first estimate).
        """
        var = self._variance
        if self._last is None and self._anchor is None:  # before the first estimate: covered then
            var.lose(dropped)
            self._early_fit |= dropped
            return None
        if self._last is not None:
            self._anchor_noise()
            t_a = self._t_prev
        else:  # a blind spell: the anchor the restart assigned, from the estimate that began it
            t_a = self._anchor[0]
        if var.anchored_at != t_a:  # (not met: a blind spell begins at a restart) not covered
            var.lose(dropped)
            return None
        rows = var.anchor_components
        new = np.zeros((self.n_runs, var.cov.d))
        for r in np.flatnonzero(dropped):
            repair = self._repairs[r]
            new[r, rows] = (repair.C @ repair.transition_since(t_a, h)).reshape(-1)
        if self._early is not None and (dropped & self._early_fit).any():  # a held sample still pending
            self._record_predicted(t, new, dropped & self._early_fit)
        return new, dropped

    def _record_predicted(self, t: float, new: np.ndarray, runs: np.ndarray) -> None:
        """Runs not covered yet (a held sample pending after their first estimate) predicted a dropped
        sample from an estimate: its noise, as weights on every sample's noise so far (the anchor's
        rows times the noise state's sensitivities now), joins the repairs' record (:meth:`_cover_early`)."""
        var = self._variance
        times = list(self._early)
        weights = np.array(self._early_weights)
        for r in np.flatnonzero(runs):
            self._keep_predictions(r)
            E = noise_weights(self._early_predictions, times, [r])
            S = var.sensitivities(E, weights, self._early_begins)[0]  # (d, K)
            L = var.anchor_rows[r if var.anchor_rows.shape[0] > 1 else 0]  # (m, d): the state it left
            row = new[r, var.anchor_components] @ L @ S
            self._early_predictions.append(("exact", t, r, None, [(t_l, 0) for t_l in times], row[None]))

    def _cover_early(self) -> None:
        """The covariance of the runs whose samples were dropped before their first estimate, exactly.

        The repair fitted those samples to the read ones (:mod:`.dropout`): linear in their noise,
        whose terms the noise state does not hold one by one. The moments are model-free, so at the
        first estimate the sensitivities of the noise state to every sample's noise so far follow
        from the steps' rows kept and the repairs' record of their predictions
        (:func:`~.dropout.noise_weights`); each run's covariance is S S^T (unit sigma).
        """
        var, runs = self._variance, np.flatnonzero(self._early_fit & ~self._early_unfit)
        for r in range(self.n_runs):
            self._keep_predictions(r)
            self._repairs[r].track = False
        predictions, times = self._early_predictions, self._early
        self._early = None
        self._early_weights, weights = [], np.array(self._early_weights)
        self._early_predictions = []
        if not runs.size:
            return
        E = noise_weights(predictions, times, runs)
        var.cover(runs, var.sensitivities(E, weights, self._early_begins))

    def _open(self, j: int, t: float, offset: np.ndarray) -> None:
        """Start window j at t, its x_int offset given, in the schedule too (:meth:`.handover.Handover.start`)."""
        self._begin(j, t, offset)
        self._schedule.open(j, t)

    def _begin(self, j: int, t: float, offset: np.ndarray) -> None:
        """Start window j at t (empty moments), its x_int offset given."""
        self._age[j], self._start[j] = 0.0, t
        if self._early is not None:
            self._early_begins[j] = len(self._early) - 1  # at the latest sample
            if self._last is not None:  # an offset from an estimate (a pending spell this long is not met)
                self._early_unfit |= self._early_fit  # not in the record: not covered
        self._age_keys[j] = 0.0  # round(0.0, 12)
        self._offset[j] = offset
        self._moments[j] = 0.0
        self._plans[j] = None

    def _adopt(self, ident: Identification) -> None:
        """(ST-1): the excited runs use their identified model where it rejects the prior, else the prior."""
        self.identification = ident
        if self._variance is not None and self._sigma_estimated:  # sigma from the same samples
            self._sigma = ident.noise_std
        ok = ident.excited if self.config.adopt else np.zeros(self.n_runs, dtype=bool)
        if not ok.any():
            return
        identified = np.stack([ident.mass, ident.damping, ident.stiffness], axis=1)
        self.prior_distance = distance = _mahalanobis2(identified - np.array(self.prior), ident.covariance)
        rejected = distance > self.config.prior_chi2
        self._rejections = np.where(ok, np.where(rejected, self._rejections + 1, 0), self._rejections)
        certain = distance > CERTAIN * self.config.prior_chi2  # noise-free data: the covariance all but vanishes
        use = ok & ((self._rejections >= self.config.prior_rejections) | certain)
        keep = ok & ~rejected
        for name, j in (("mass", 0), ("damping", 1), ("stiffness", 2)):
            value = identified[:, j] if name != "damping" else np.clip(identified[:, j], 0.0, None)
            current = np.where(keep, self.prior[j], getattr(self, name))
            setattr(self, name, np.where(use, value, current))
        self.identified = np.where(ok, use, self.identified)
        if self._variance is not None:  # the covariance of the model in use: the identification's where adopted
            old = np.zeros((self.n_runs, 3, 3)) if self._model_cov is None else self._model_cov
            kept = np.where(keep[:, None, None], 0.0, old)  # the prior: 0; a model kept as it was: its own
            cov = np.where(use[:, None, None], np.nan_to_num(ident.covariance), kept)
            self._model_cov = cov if self.identified.any() else None
        self._set_model()

    def _hold(self, t: float, h: float, y: np.ndarray, u: np.ndarray, dropped: np.ndarray, noise) -> list:
        """Keep what made each dropped sample that a run using its prior predicted from the previous
        sample's estimate (:meth:`_repredict`): the supplying windows' moments then, and with the
        error bars a ghost of the noise it was made from (V12). The new ones, a list."""
        if self._last is None or not self._settled or self._opened or self._remade:
            return []  # before the first estimate, in a blind spell, after a restart: not held
        old, new, w = self._schedule.supplied
        windows = (old,) if w == 1.0 else (old, new)
        var, tab, out = self._variance, self._tables, []
        for r in np.flatnonzero(dropped & ~self.identified).tolist():
            snapshot = tuple((self._start[j], self._age[j], self._moments[j, r].copy()) for j in windows)
            sample = _Held(self._t_prev, t, h, float(u[r]), float(y[r]), w, snapshot,
                           float(self._y_prev[r]), float(self._u_prev[r]), len(windows) * tab.ny + 1)  # fmt: skip
            if var is not None:
                components = [j * tab.n + i for j in windows for i in range(tab.ny)] + [var.cov.p]
                L = var.anchor_rows[r if var.anchor_rows.shape[0] > 1 else 0]  # (m, d), on those components
                row = np.zeros(var.cov.d) if noise is None else noise[0][r]
                sample.noise = row[var.anchor_components] @ L[:, components]
                sample.ghost = var.add_ghost(r, components)
            self._held[r].append(sample)
            self._held_model[r] = (-float(self.damping[r] / self.mass[r]), -float(self.stiffness[r] / self.mass[r]),
                                   float(self.mass[r]))  # fmt: skip
            out.append(sample)
        return out

    def _forget_held(self) -> None:
        """Drop the held samples that no live window holds any more (nor the latest sample)."""
        starts = [s for j, s in enumerate(self._start) if self._age[j] is not None]
        for r, held in enumerate(self._held):
            if not held:
                continue
            kept = [x for x in held if x.t == self._t_prev or any(s <= x.t for s in starts)]
            if len(kept) < len(held):
                self._held[r] = kept
                if self._variance is not None:
                    columns = [c for x in kept for c in range(x.ghost, x.ghost + x.width)]
                    self._variance.keep_ghosts(r, columns)
                    at = 0
                    for x in kept:
                        x.ghost, at = at, at + x.width

    def _repredict(self, r: int, a: float, b: float, m: float) -> None:
        r"""(V12): run r's held samples, predicted with its prior, predicted anew with the model (a, b, m)
        it now uses, in time order, each from the estimate it was made from re-solved with that model
        (its moments then, corrected by the earlier ones' changes); every live window's moments (and
        the latest sample) change by each one's weights times its change. With the error bars the
        noise state follows: X' = X + D g, g the ghosts of the components they were made from."""
        self._forget_held()
        held, self._held[r] = self._held[r], []
        self._remade = True
        if not held:
            return
        tab, var = self._tables, self._variance
        n, ny, nv, ne = tab.n, tab.ny, tab.nv, tab.n_eq
        repair = self._repairs[r]
        state_rows = [self._i["x"], self._i["xdot"]] + ([] if self._i_bias is None else [self._i_bias])
        n_g = 0 if var is None else int(var.n_ghosts[r])
        deltas, E = [], np.zeros((len(held), n_g))
        for i, x in enumerate(held):
            rows, gamma = np.zeros((len(state_rows), x.width)), np.zeros(len(state_rows))
            sn = np.zeros((x.width, n_g))  # the noise of the components it was made from, on the ghosts
            if var is not None:
                sn[:, x.ghost : x.ghost + x.width] = np.eye(x.width)
            yp = x.y_prev
            for l_, earlier in enumerate(held[:i]):
                if earlier.t == x.t_before:
                    yp += deltas[l_]
                    sn[-1] += E[l_]
            for k, (start, age, M) in enumerate(x.windows):
                M = M.copy()
                for l_, earlier in enumerate(held[:i]):
                    share = earlier.share(start, n, x.t_before)
                    M[0] += deltas[l_] * share
                    sn[k * ny : (k + 1) * ny] += np.outer(share[:ny], E[l_])
                pieces = tab._augmented.get(round(age, 12))
                if pieces is None:
                    pieces = tab.augmented(age)
                A = pieces[0] + a * pieces[1] + b * pieces[2]
                G = np.linalg.solve(A[:, :ne], A[:, ne:])
                mu = [*(M[0, :ny] + M[1, :ny] / m), *(M[2, :nv] / m)]
                if tab.uses_z:
                    mu.append(yp - x.u_prev / m)
                weight = x.weight if k == 0 else 1.0 - x.weight
                gamma += weight * (G[state_rows] @ np.array(mu))
                rows[:, k * ny : (k + 1) * ny] = weight * G[state_rows][:, :ny]
                if tab.uses_z:
                    rows[:, -1] += weight * G[state_rows][:, ny + nv]
            Phi, Gamma = repair.zoh(x.h)
            v = x.u / m
            y = float(repair.C[0] @ (Phi @ gamma + Gamma * v)) + v
            deltas.append(y - x.y)
            if var is not None:
                E[i] = (repair.C[0] @ Phi @ rows) @ sn
                E[i, x.ghost : x.ghost + x.width] -= x.noise
        D = None if var is None else np.zeros((var.cov.d, n_g))
        latest = self._t_prev
        for x, delta, e in zip(held, deltas, E, strict=True):
            for j, start in enumerate(self._start):
                if self._age[j] is None:
                    continue
                share = x.share(start, n, latest)
                self._moments[j, r, 0] += delta * share
                if D is not None:
                    D[j * n : (j + 1) * n] += np.outer(share, e)
            if x.t == latest:
                self._y_prev = self._y_prev.copy()
                self._y_prev[r] += delta
                if D is not None:
                    D[var.cov.p] += e
        if var is not None:
            var.repredict(r, D)

    def _predict(self, t: float, h: float | None, y: np.ndarray, u: np.ndarray, dropped: np.ndarray) -> np.ndarray:
        """y with its dropped samples predicted through each run's model in use (:mod:`.dropout`): from
        the latest estimate, or before the first from its read samples."""
        t_last, last = (self._t_prev, self._last) if self._last is not None else (self._anchor or (None, None))
        v = u / self.mass
        y = y.copy()
        for r in np.flatnonzero(dropped):
            anchor = None
            if last is not None:  # the state [x, xdot(, bias)] of run r
                state = [last.x[r], last.xdot[r]] + ([] if last.bias is None else [last.bias[r]])
                anchor = (t_last, np.array(state)[:, None])
            z = self._repairs[r].fill(t, h, np.array([[y[r] - v[r]]]), v[r : r + 1], anchor)
            y[r] = z[0, 0] + v[r]
            self._pending |= self._repairs[r].pending
        return y

    def _record(self, t: float, h: float | None, y: np.ndarray, u: np.ndarray) -> bool:
        """Keep the sample for each run's repair; add the corrections of held samples it resolves to the
        moments. Whether any was corrected."""
        v = u / self.mass
        mended = False
        for r, repair in enumerate(self._repairs):
            for t_before, t_i, t_after, delta in repair.record(t, h, np.array([[y[r] - v[r]]]), v[r : r + 1]):
                self._mend(r, t_before, t_i, t_after, float(delta[0, 0]))
                mended = True
        self._pending = any(repair.pending for repair in self._repairs)
        self._kept = True
        return mended

    def _mend(self, r: int, t_before: float, t_i: float, t_after: float, delta: float) -> None:
        """Run r's sample at t_i was held, and is delta (m/s^2) off: its share in every window's moments.

        y_i enters the sample part of int s^j y through the B row of the interval it closes and the A
        row of the one it opens (:class:`_Tables`), linearly.
        """
        n = self._tables.n
        for j, s in enumerate(self._age):
            start = self._start[j]
            if s is None or start > t_i:  # not started, or started after the sample
                continue
            share = _rows(t_i - start, t_after - t_i, n)[0]  # A: the interval the sample opens
            if start < t_i:
                share = share + _rows(t_before - start, t_i - t_before, n)[1]  # B: the one it closes
            self._moments[j, r, 0] += delta * share

    def _advance(self, h: float, y: np.ndarray, u: np.ndarray) -> None:
        """Every started window's moments over the interval of h s that ends at this sample: one product."""
        self._tables.interval(h)
        keys = self._age_keys
        for j, s in enumerate(self._age):
            if s is not None:
                self._weights[j] = self._tables.step(s, keys[j])
                self._age[j] = s = s + h
                keys[j] = round(s, 12)  # the key of the tables at the new age, made once
        # rows: Ys, Ju, Uu; columns: the factors of A, B, H
        if self.n_runs == 1:  # one array of its numbers
            yp, up, yv, uv = float(self._y_prev[0]), float(self._u_prev[0]), float(y[0]), float(u[0])
            V = np.array([[[yp, yv, 0.0], [-up, -uv, uv], [0.0, 0.0, uv]]])
        else:
            V = self._values
            V[:, 0, 0], V[:, 0, 1] = self._y_prev, y
            V[:, 1, 0], V[:, 1, 1], V[:, 1, 2] = -self._u_prev, -u, u
            V[:, 2, 2] = u
        # einsum, not matmul: the same bits for any batch size
        self._moments += np.einsum("rkp,wpj->wrkj", V, self._weights)

    def _solve(self, j: int) -> np.ndarray:
        """gamma (n_runs, n_eq) of window j with each run's model in use: one product with its plan."""
        key = self._age_keys[j]
        plan = self._plans[j]
        if plan is None or key not in plan[0]:
            plan = self._plans[j] = self._plan(self._age[j])
        tables, m2, M = self._tables, self._m2, self._moments[j]
        ny, nv, mu = tables.ny, tables.nv, self._mu
        if self.n_runs == 1:  # mu of one run from its numbers: the same operations on floats (:mod:`.runs`)
            m = float(self.mass[0])
            Ys, Ju, Uu = M[0].tolist()
            mu = [a + b / m for a, b in zip(Ys[:ny], Ju[:ny], strict=True)] + [v / m for v in Uu[:nv]]
            if tables.uses_z:
                mu.append(float(self._y_prev[0]) - float(self._u_prev[0]) / m)
            mu = np.array([mu])
        else:
            np.add(M[:, 0, :ny], M[:, 1, :ny] / m2, out=mu[:, :ny])
            np.divide(M[:, 2, :nv], m2, out=mu[:, ny : ny + nv])
            if tables.uses_z:
                mu[:, ny + nv] = self._y_prev - self._u_prev / self.mass
        gamma = np.einsum("rij,rj->ri", plan[1][:, plan[0][key]], mu)
        self._solved[j] = (key, gamma)
        return gamma

    def _plan(self, s: float) -> tuple[dict[float, int], np.ndarray, np.ndarray]:
        r"""G(s) = P(s)^-1 Q(s) (gamma = G mu) with the model in use, at a window's ages from s on.

        Made for the ages of the samples until the next refresh, when the model can change, at most
        ``PLAN_AGES`` of them (and ``_Tables.BLOCK``). Their number must not depend on the number
        of runs: the tables' blocks start at the ages asked for first, and their values at an age
        carry the rounding of that start, so a plan of another length would give a run other bits
        alone than in a batch (tested against a batch of 40). The runs are solved ``PLAN_RUNS`` at
        a time, each matrix on its own, so the numbers do not depend on how they share a solve.
        """
        tables = self._tables
        h = tables.h
        steps = int(np.ceil((self._next_refresh - self._t_prev) / h - 1e-6)) if np.isfinite(self._next_refresh) else 1
        count = max(1, min(steps, tables.block, PLAN_AGES))
        ages = (s + h * np.arange(count)).tolist()
        keys = [round(a, 12) for a in ages]
        pieces = tables.stacked(ages, keys)  # (ages, 3, n_eq, n_eq + n_mu)
        base = pieces[:, 0]
        by_a = pieces[:, 1] if tables.uses[0] else None
        by_b = pieces[:, 2] if tables.uses[1] else None
        ne = tables.n_eq
        G = np.empty((self.n_runs, count, ne, base.shape[-1] - ne))  # (runs, ages, n_eq, n_mu)
        for lo in range(0, self.n_runs, PLAN_RUNS):
            runs = slice(lo, min(lo + PLAN_RUNS, self.n_runs))
            A = base
            if by_a is not None:
                A = A + self._a4[runs] * by_a
            if by_b is not None:
                A = A + self._b4[runs] * by_b
            A = np.broadcast_to(A, (runs.stop - runs.start, *A.shape[-3:]))
            G[runs] = np.linalg.solve(A[..., :ne], A[..., ne:])
        return dict(zip(keys, range(count), strict=True)), G, pieces

    def _as_estimate(self, fields: tuple) -> SelfTuningEstimate:
        """The estimate of the fields of :meth:`_solution` (blended), with the model in use."""
        x_int, x, xdot, x0, v0, wx0, wv0, start, bias = fields
        return SelfTuningEstimate(
            x_int=x_int,
            x=x,
            xdot=xdot,
            x0=x0,
            xdot0=v0,
            window_x0=wx0,
            window_xdot0=wv0,
            window_start=start,
            bias=bias,
            mass=self.mass,
            damping=self.damping,
            stiffness=self.stiffness,
            identified=self.identified,
        )

    def _solution(self, j: int) -> tuple:
        """The fields of window j's estimate alone, in the order of ESTIMATE_FIELDS (bias None without one)."""
        gamma = self._solve(j)
        c_int, c_x, c_v, c_x0, c_v0 = self._columns
        wx0, wv0 = gamma[:, c_x0], gamma[:, c_v0]
        x0, v0 = self._x0.of(j, (wx0, wv0))
        bias = None if self._i_bias is None else gamma[:, self._i_bias]
        return self._offset[j] + gamma[:, c_int], gamma[:, c_x], gamma[:, c_v], x0, v0, wx0, wv0, self._start[j], bias


@dataclass(eq=False)
class _Held:
    """A dropped sample a run predicted with its prior from the previous sample's estimate (V12).

    t_before, t, t_after : the previous sample's time, its own, the next one's (None until it comes), s.
    h, u : the interval before it (s) and the force held over it (N); y : the sample as predicted.
    weight, windows : the supplying windows' weights then, and per window its (start, age, moments).
    y_prev, u_prev : the previous sample and its force. width : the components it was made from (the
    supplying windows' sample moments, the previous sample). noise, ghost : with the error bars, its
    noise on the ghost of those components, and that ghost's first column.
    """

    t_before: float
    t: float
    h: float
    u: float
    y: float
    weight: float
    windows: tuple
    y_prev: float
    u_prev: float
    width: int
    t_after: float | None = None
    noise: np.ndarray | None = None
    ghost: int = 0

    def share(self, start: float, n: int, until: float) -> np.ndarray:
        """Its weight (n,) in the sample moments of a window started at ``start``, at the sample at
        ``until`` (:meth:`SelfTuningEstimator._mend`): the B row of the interval it closes, and the A
        row of the one it opens once that is closed."""
        out = np.zeros(n)
        if start > self.t:
            return out
        if self.t_after is not None and self.t_after <= until:
            out += _rows(self.t - start, self.t_after - self.t, n)[0]
        if start < self.t:
            out += _rows(self.t_before - start, self.t - self.t_before, n)[1]
        return out


def _local_weights(h: float, n: int) -> np.ndarray:
    """The weights (3, n) of the interval's start value, end value and held force in int_0^h sigma^j
    (the linear interpolant of z; the force exactly), j = 0 .. n-1."""
    j1 = np.arange(1, n + 1)
    held = h**j1 / j1  # int_0^h sigma^j
    wb = h**j1 / (j1 + 1)  # linear interpolant: weight of the interval's end value
    return np.stack([held - wb, wb, held])


def _rows(s0: float, h: float, n: int) -> np.ndarray:
    """[A, B, H] (3, n) of the interval of h s from window age s0 (:meth:`_Tables.step`, one age)."""
    return np.einsum("ij,pj->pi", shift(s0, n), _local_weights(h, n))


def _mahalanobis2(d: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """d^T cov^-1 d per run (d (n_runs, 3), cov (n_runs, 3, 3)); infinite where cov says d is impossible."""
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.sqrt(np.clip(np.einsum("rii->ri", cov), 0.0, None))
        scaled = d / s  # on the scale of each standard error: inf where it is 0 and d is not
        corr = cov / (s[:, :, None] * s[:, None, :])
        corr = np.where(np.isfinite(corr), corr, 0.0) + np.where(s > 0, 0.0, 1.0)[:, :, None] * np.eye(3)
        lam, V = np.linalg.eigh(corr)
        proj = np.einsum("rji,rj->ri", V, np.where(np.isfinite(scaled), scaled, 0.0))
        out = np.einsum("ri,ri->r", proj * proj, np.where(lam > 1e-12, 1.0 / lam, np.inf))
        out = np.where(np.isnan(out), np.inf, out)
    return np.where(np.isinf(scaled).any(axis=1), np.inf, out)


class NormalisedInput:
    """Feeds a force-taking estimator from a loop that passes v = u/m with a known model mass.

    ``update(t, y, v)`` calls ``estimator.update(t, y, v * mass)``; the loop of
    :mod:`accfb_mujoco.simulation.loop` divides the held force by the model's own m, and this
    multiplies it back exactly.
    """

    def __init__(self, estimator, mass: float) -> None:
        self.estimator, self.mass = estimator, float(mass)

    def update(self, t: float, y, v):
        return self.estimator.update(t, y, np.asarray(v, dtype=float) * self.mass)

    @property
    def carries_std(self) -> bool:
        """Whether the estimator's estimates carry their standard deviations."""
        return getattr(self.estimator, "carries_std", False)

    def auto_warning(self) -> str | None:
        """The estimator's eps="auto" warning (None: none, or eps fixed)."""
        warning = getattr(self.estimator, "auto_warning", None)
        return None if warning is None else warning()

    @property
    def std(self):
        """The estimator's standard deviations of its latest estimate (None without them)."""
        return getattr(self.estimator, "std", None)

    @property
    def defers_std(self) -> bool:
        """Whether the estimator's :meth:`SelfTuningEstimator.std_parts` may stand for its std."""
        return bool(getattr(self.estimator, "defers_std", False))

    def std_parts(self):
        """The estimator's :meth:`SelfTuningEstimator.std_parts`."""
        return self.estimator.std_parts()
