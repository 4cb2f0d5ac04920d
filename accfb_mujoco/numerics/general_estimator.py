r"""The algebraic estimator for any linear plant measured by accelerometers (order n, p outputs).

For x' = A x + B u, y = C x + D_y u (:mod:`accfb_mujoco.numerics.statespace`), sampled every h
with the force held in between. On a window that starts at t0, sample i (age s_i = i h) splits
into a forced and a free response. The forced response (zero initial state, the known held
force u_i over [s_i, s_(i+1)]) follows the exact zero-order-hold recursion, and what is left of
the sample is the free response, exactly:

.. math::
    x_{f,0} = 0, \quad x_{f,i+1} = \Phi x_{f,i} + \Gamma u_i, \qquad
    z_i = y_i - C x_{f,i} - D_y u_{i-1} = C \Phi^i x(t_0).

(u_(i-1) is the force that acted while sample i was read.) With weights W_i (m rows per output)
and one quadrature rule, the rectangle omega_i = h, applied to both sides,

.. math::
    P_k = \sum_{i \le k} h\,W_i C \Phi^i, \qquad q_k = \sum_{i \le k} h\,W_i z_i, \qquad
    P_k \hat x(t_0) = q_k \ \text{(least squares when } m p > n),

    \hat x(t_0 + s_k) = \Phi^k \hat x(t_0) + x_{f,k}.

Because z_i = C Phi^i x(t0) holds exactly at the samples, the noise-free estimate is exact to
rounding at any sample rate. The integral of the positions since t0 comes the same way, by
augmenting the state with it (its rows of Phi_a^k and of the augmented forced response).

Weights: ``polynomial``, w_j(s) = (s / t_max)^(j-1), j = 1 ... m (the algebraic family, m = n by
default), or ``gramian``, W_i = (C Phi^i)^T (least squares over the window: the deadbeat observer
of Reger and Jouffroy, CDC 2009).

Cost: P_k, its pseudo-inverse and Phi_a^k depend on the age only, so they are tabled once per age
(uniform grid); per sample and window, a run costs the forced-response update and two small
matrix products: O(1). Everything is vectorised over runs: y has shape (n_runs, p), u (n_runs,).

Windows: the slider estimator's schedule itself (:class:`accfb_mujoco.numerics.schedule.Schedule`):
``windows`` staggered windows restarted at age t_max, the oldest window past eps supplies the
estimate, cross-faded into the next oldest over the last FADE_FRACTION t_max / windows of its life;
x(0) is the first window's, frozen when it ends (both in :mod:`.handover`). A young window is poorly
conditioned (its P_k nearly singular): eps and t_max are chosen from :func:`noise_gain` (see
:class:`GeneralEstimatorConfig`).

Error bars: with ``noise_std``, :attr:`GeneralEstimator.std` gives the exact standard deviation of
every field of the latest estimate under white accelerometer noise (:mod:`.general_uncertainty`).

Dropped samples (non-finite y) are predicted through the model, bias state included, by the
repair every estimator shares (:mod:`accfb_mujoco.numerics.dropout`): from the latest estimate
propagated over the interval; before the first estimate, exactly from the read samples (a sample
dropped before they determine the state is held, then corrected in the windows' moments).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .autogate import AutoGate
from .config import AUTO_MIN_AGE, check_auto, check_flag, check_windows, window_fade
from .dropout import DropoutRepair
from .general_difference import KeptToTable
from .general_uncertainty import (
    GeneralEstimateStd,
    NoiseCovariance,
    Rep,
    StdTable,
    WeightLog,
    Weights,
    _fields,
    noise_levels,
    std_of,
)
from .handover import Handover
from .products import einsum
from .samples import check_force, check_time
from .schedule import Schedule
from .statespace import LinearSystem, observability_matrix, with_bias, zoh

WEIGHTS = ("polynomial", "gramian")


@dataclass(frozen=True)
class GeneralEstimatorConfig:
    """Tunables of the general estimator.

    The defaults are chosen for a chain of carts read at 1 kHz (see :func:`noise_gain`): a window
    younger than about 1 s amplifies accelerometer noise 100 to 10^4 times more than a 2-3 s old
    one, so every window supplies only from eps = 1 s of age, and the windows live long enough
    (t_max = 4 s, two of them) that the supplying one is at least 1.5 s old after the first.

    Parameters
    ----------
    eps : float
        Age in s from which a window supplies estimates (> 0). Before the first window reaches it,
        there is no estimate.
    t_max : float
        Age in s at which a window restarts.
    windows : int
        Staggered windows (>= 1). With N >= 2, 0.75 t_max / N must be at least eps.
    weights : {"polynomial", "gramian"}
    n_weights : int or None
        m, the number of polynomial weights per output; None for m = n.
    bias : bool
        Also estimate a constant bias per accelerometer (in m/s^2), as extra states with
        beta' = 0 and y = C x + beta + D_y u.
    max_std : float or None
        With ``eps="auto"``: the largest predicted standard deviation in m of a used position
        estimate, the largest over the carts (every cart's position is then within it: the
        flat-output law feeds back every cart's state). A window's estimate is used per run from the
        first sample at which that std is at most max_std until the first sample after that at which
        it is above, as on the slider (:mod:`.autogate`); the estimator then needs ``noise_std``.
        ``eps`` becomes the guard :data:`~.config.AUTO_MIN_AGE`, raised to the first age whose
        cond P is at most COND_MAX (:attr:`GeneralEstimator.guard`: a noise-free run starts there).
        None (the default): the fixed eps.

    Examples
    --------
    >>> from accfb_mujoco import GeneralEstimatorConfig
    >>> cfg = GeneralEstimatorConfig(eps=0.5, t_max=2.0, windows=2)
    >>> cfg.fade  # s of cross-fade at the end of a window's life
    0.25
    >>> try:
    ...     GeneralEstimatorConfig(weights="cubic")
    ... except ValueError as exc:
    ...     print(exc)
    weights must be one of ('polynomial', 'gramian'), got 'cubic'

    The configuration chosen by conditioning for a plant at a sample period:

    >>> from accfb_mujoco import from_mechanical
    >>> from accfb_mujoco.numerics.general_estimator import recommended_config
    >>> sys = from_mechanical([[1.0, 0.0], [0.0, 0.5]], [[2.3, -0.3], [-0.3, 0.3]], [[6.0, -2.0], [-2.0, 2.0]],
    ...                       [1.0, 0.0], [[0.0, 1.0]])
    >>> cfg = recommended_config(sys, 1e-3)
    >>> cfg.eps, cfg.t_max, cfg.windows, cfg.weights, cfg.bias
    (1.05, 4.2, 2, 'polynomial', False)
    """

    eps: float = 1.0
    t_max: float = 4.0
    windows: int = 2
    weights: str = "polynomial"
    n_weights: int | None = None
    bias: bool = False
    max_std: float | None = None

    def __post_init__(self) -> None:
        check_auto(self.eps, self.max_std)
        if self.eps == "auto":  # the variance decides; the schedule keeps the guard as its eps
            object.__setattr__(self, "eps", AUTO_MIN_AGE)
        check_windows(self.eps, self.t_max, self.windows)
        check_flag("bias", self.bias)
        if self.weights not in WEIGHTS:
            raise ValueError(f"weights must be one of {WEIGHTS}, got {self.weights!r}")
        if self.n_weights is not None and not (isinstance(self.n_weights, int) and self.n_weights >= 1):
            raise ValueError(f"n_weights must be a whole number >= 1 or None, got {self.n_weights}")

    @property
    def fade(self) -> float:
        """Duration in s of the cross-fade at the end of a window's life (0 with one window)."""
        return window_fade(self.t_max, self.windows)

    @property
    def auto(self) -> bool:
        """Whether eps is chosen by the variance (``max_std`` given)."""
        return self.max_std is not None


@dataclass(frozen=True)
class GeneralEstimate:
    """The estimate at one sample time, for n_runs runs of a plant of c carts and p accelerometers.

    Its per-cart fields have the slider's names (:class:`~accfb_mujoco.numerics.estimator.Estimate`),
    each (n_runs, c): ``x``, ``xdot``, ``x_int``, ``x0``, ``xdot0``, ``window_x0``,
    ``window_xdot0``; and ``bias``, (n_runs, p). The whole state [q; qdot] (the state-space
    convention, as :class:`LinearSystem` names it) is ``state``, and ``state0``,
    ``window_state0`` at the run's and the window's start.

    Attributes
    ----------
    state : (n_runs, n) state [q; qdot] in m and m/s.
    x_int : (n_runs, c) integral of each position since t = 0 of the run, in m*s.
    state0 : (n_runs, n) the run's initial state, as estimated by the first window (frozen once it ends).
    window_state0 : (n_runs, n) the supplying window's own initial state, at ``window_start``.
    window_start : time in s at which the supplying window began.
    bias : (n_runs, p) accelerometer bias in m/s^2 when estimated, else None.

    Examples
    --------
    One cart (m = 1 kg, c = 0, k = 4 N/m) at rest 0.1 m from its spring's rest, read at 1 kHz:

    >>> import numpy as np
    >>> from accfb_mujoco import GeneralEstimator, GeneralEstimatorConfig, from_mechanical
    >>> sys = from_mechanical([[1.0]], [[0.0]], [[4.0]], [1.0], [[1.0]])
    >>> est = GeneralEstimator(sys, 1e-3, GeneralEstimatorConfig(eps=0.2, t_max=1.0, windows=1), n_runs=1)
    >>> for k in range(301):
    ...     e = est.update(k * 1e-3, [[-0.4 * np.cos(2e-3 * k)]], 0.0)  # x = 0.1 cos(2t)
    >>> e.state.shape, e.x.shape, e.xdot.shape, e.x_int.shape
    ((1, 2), (1, 1), (1, 1), (1, 1))
    >>> print(f"x = {e.x[0, 0]:.6f} m, x(0) = {e.x0[0, 0]:.6f} m")
    x = 0.082534 m, x(0) = 0.100000 m
    """

    state: np.ndarray
    x_int: np.ndarray
    state0: np.ndarray
    window_state0: np.ndarray
    window_start: float
    bias: np.ndarray | None = None
    full: np.ndarray | None = None  # the whole estimated state (with bias), for predictions

    @property
    def _c(self) -> int:
        return self.x_int.shape[1]

    @property
    def x(self) -> np.ndarray:
        """(n_runs, c) each cart's position q in m."""
        return self.state[:, : self._c]

    @property
    def xdot(self) -> np.ndarray:
        """(n_runs, c) each cart's velocity in m/s."""
        return self.state[:, self._c :]

    @property
    def x0(self) -> np.ndarray:
        """(n_runs, c) each cart's initial position in m."""
        return self.state0[:, : self._c]

    @property
    def xdot0(self) -> np.ndarray:
        """(n_runs, c) each cart's initial velocity in m/s."""
        return self.state0[:, self._c :]

    @property
    def window_x0(self) -> np.ndarray:
        """(n_runs, c) each cart's position at the supplying window's start, in m."""
        return self.window_state0[:, : self._c]

    @property
    def window_xdot0(self) -> np.ndarray:
        """(n_runs, c) each cart's velocity at the supplying window's start, in m/s."""
        return self.window_state0[:, self._c :]


def augmented(sys: LinearSystem) -> tuple[np.ndarray, np.ndarray]:
    """(A_a, B_a) of the state [x; int q], with d/dt int q = q (the first n/2 states)."""
    n, c = sys.n, sys.c
    Aa = np.zeros((n + c, n + c))
    Aa[:n, :n] = sys.A
    Aa[n:, :c] = np.eye(c)
    return Aa, np.concatenate([sys.B, np.zeros(c)])


class Tables:
    """Everything that depends on a window's age only, for ages 0, h, ..., L h (L = t_max / h).

    Attributes
    ----------
    W : (L+1, mq, p) weights; H : (L+1, n + c, mq) maps q_k to the augmented state's free part at
    age k (Phi_a^k[:, :n] pinv(P_k)); G : (L+1, n, mq) maps q_k to x̂(t0); cond : (L+1,) cond P_k;
    Pa : (L+1, n + c, n) Phi_a^k[:, :n]; P : (L+1, mq, n) P_k.
    """

    def __init__(self, sys: LinearSystem, config: GeneralEstimatorConfig, h: float) -> None:
        n, p = sys.n, sys.p
        self.h = h
        L = int(round(config.t_max / h))
        Aa, Ba = augmented(sys)
        self.Phi_a, self.Gamma_a = zoh(Aa, Ba, h)
        self.Phi, self.Gamma = self.Phi_a[:n, :n], self.Gamma_a[:n]
        self.Ca = np.hstack([sys.C, np.zeros((p, sys.c))])
        m = config.n_weights or n
        mq = m * p if config.weights == "polynomial" else n
        na = n + sys.c
        # Phi_a^i restricted to the columns of x, for every age: (L+1, na, n)
        Pa = np.empty((L + 1, na, n))
        Pa[0] = np.eye(na)[:, :n]
        for i in range(L):
            Pa[i + 1] = self.Phi_a @ Pa[i]
        CPhi = np.einsum("pj,ijn->ipn", sys.C, Pa[:, :n])  # C Phi^i, (L+1, p, n)
        if config.weights == "polynomial":
            w = (np.arange(L + 1)[:, None] * h / config.t_max) ** np.arange(m)  # (L+1, m)
            self.W = np.einsum("im,pr->impr", w, np.eye(p)).reshape(L + 1, m * p, p)  # row j p + r: w_j, output r
        else:
            self.W = np.transpose(CPhi, (0, 2, 1)).copy()
        # P_k = sum_(i <= k) h W_i C Phi^i;  N_k = sum h^2 W_i W_i^T (the covariance of q per unit noise variance)
        P = np.cumsum(h * np.einsum("imp,ipn->imn", self.W, CPhi), axis=0)
        N = np.cumsum(h * h * np.einsum("imp,ikp->imk", self.W, self.W), axis=0)
        self.Pa, self.P = Pa, P  # a window that leaves the grid continues from its age's (off_grid)
        sv = np.linalg.svd(P, compute_uv=False)
        with np.errstate(divide="ignore", invalid="ignore"):
            self.cond = np.where(sv[:, -1] > 0, sv[:, 0] / sv[:, -1], np.inf)
        self.G = np.zeros((L + 1, n, mq))
        self.G[1:] = np.linalg.pinv(P[1:], rcond=1e-15)
        self.H = np.einsum("ian,inm->iam", Pa, self.G)  # x̂_a(t0 + s_k) free part = Phi_a^k [x̂(t0); 0]
        var = np.einsum("iam,imk,iak->ia", self.H, N, self.H)
        self.noise = np.sqrt(np.maximum(var, 0.0))  # std of each estimate per unit noise std
        self.noise[0] = np.inf
        self.L = L


def noise_gain(sys: LinearSystem, config: GeneralEstimatorConfig, h: float, ages) -> tuple[np.ndarray, np.ndarray]:
    """(cond P(s), std of each estimated state per unit std of white accelerometer noise) at ``ages`` in s.

    The estimate's noise at age s is exactly H_k N_k H_k^T sigma^2 for white noise of std sigma on
    every output (N_k = sum h^2 W_i W_i^T): the second array, (len(ages), n + c), gives its square
    root. Columns: the n states, then the c position integrals.
    """
    tab = Tables(sys, config, h)
    k = np.clip(np.round(np.asarray(ages, dtype=float) / h).astype(int), 0, tab.L)
    return tab.cond[k], tab.noise[k]


def condition_number(sys: LinearSystem, config: GeneralEstimatorConfig, h: float, age: float) -> float:
    """cond P at window ``age`` in s (rounded to a sample, at most t_max): how hard the window's solve is."""
    tab = _shared_tables(sys, config, h)
    return float(tab.cond[int(np.clip(round(age / h), 0, tab.L))])


class _Window:
    def __init__(
        self, t_start: float, n_runs: int, na: int, mq: int, q_int_offset: np.ndarray, log: bool, p: int, track: bool
    ) -> None:
        self.t_start = t_start
        self.i = 0  # age in samples of the latest sample taken
        self.xf = np.zeros((n_runs, na))  # augmented forced response
        self.q = np.zeros((n_runs, mq))
        self.offset = q_int_offset.copy()
        # off the grid, the window's own (Phi_a(s)[:, :n], P, G, H) at its latest sample (None: the tables')
        self.own: tuple | None = None
        # (omega_i, W_i) of each sample taken, by time, while a held sample may still be mended (else None)
        self.log: dict[float, tuple] | None = None if not log else WeightLog(mq, p) if track else {}


class GeneralEstimator:
    r"""Estimates the state [q; qdot] and int q of x' = A x + B u from accelerometer samples.

    Parameters
    ----------
    system : LinearSystem
    h : float
        Sample period in s of the tables' grid (per-age tables: the fast path). Samples off it are
        taken too, at any strictly increasing times.
    config : GeneralEstimatorConfig
    n_runs : int
    noise_std : float, (p,) or (n_runs, p) array, optional
        sigma of each accelerometer's white noise in m/s^2. Given, the estimator carries the exact
        covariance of every estimate (:mod:`.general_uncertainty`), read as :attr:`std` after each
        :meth:`update`. None (the default): off, with no cost, and the estimates the same bit for bit
        either way.

    Notes
    -----
    Call :meth:`update` once per sample: y (n_runs, p) read at t, with the force u (n_runs,) in N
    held over the interval that ends at t (for the first sample, the force acting before it: the
    pairing of :mod:`accfb_mujoco.numerics.api`). Returns None while no window is eps old. Over
    whole arrays, ``estimate(t, acceleration, force, system=system)``
    (:func:`accfb_mujoco.numerics.api.estimate_system`) runs it.

    Irregular times: while the samples come every h (within 1e-6 h of a grid that restarts at the
    latest sample off it), a window reads its age's tables. A window that sees an interval dt off
    the grid continues from its age's Phi_a^k and P_k with its own, computed directly: the exact
    step Phi_a(dt), Gamma_a(dt), the weight W(s) at its age s, the rectangle omega = dt on both
    sides of P x(t0) = q, and pinv(P) (a few small matrix products and one exponential per sample,
    so that the estimate stays exact to rounding). A window that restarts on the grid reads the
    tables again.

    Examples
    --------
    Two carts, the force on the first, one accelerometer on the second; three runs at once from
    different initial states, no force, 1 kHz:

    >>> import numpy as np
    >>> from accfb_mujoco import GeneralEstimator, GeneralEstimatorConfig, from_mechanical
    >>> sys = from_mechanical([[1.0, 0.0], [0.0, 0.5]], [[2.3, -0.3], [-0.3, 0.3]], [[6.0, -2.0], [-2.0, 2.0]],
    ...                       [1.0, 0.0], [[0.0, 1.0]])
    >>> h = 1e-3
    >>> est = GeneralEstimator(sys, h, GeneralEstimatorConfig(eps=0.5, t_max=2.0, windows=1), n_runs=3)
    >>> Phi, _ = sys.zoh(h)
    >>> x0 = np.array([[0.1, -0.05, 0.0, 0.0], [0.0, 0.1, 0.0, 0.0], [0.0, 0.0, 0.2, 0.0]])  # (3, n)
    >>> x = x0
    >>> for k in range(601):
    ...     x = x @ Phi.T if k else x  # the free motion to k h
    ...     e = est.update(k * h, x @ sys.C.T, np.zeros(3))  # y (3, p) read at k h
    >>> e.state.shape, e.x.shape, e.xdot.shape, e.x_int.shape  # the state [q; qdot], per cart: q, qdot, int q
    ((3, 4), (3, 2), (3, 2), (3, 2))
    >>> bool(np.abs(e.state0 - x0).max() < 1e-9), bool(np.abs(e.state - x).max() < 1e-9)  # noise-free
    (True, True)
    """

    def __init__(
        self,
        system: LinearSystem,
        h: float,
        config: GeneralEstimatorConfig | None = None,
        n_runs: int = 1,
        noise_std=None,
    ) -> None:
        if not (np.isfinite(h) and h > 0):
            raise ValueError(f"the sample period must be a finite time > 0 s, got {h}")
        if n_runs < 1:
            raise ValueError(f"n_runs must be >= 1, got {n_runs}")
        self.h, self.n_runs = float(h), n_runs
        self.config = cfg = config or GeneralEstimatorConfig()
        self.n_plant = system.n  # the plant's own states; with bias, p bias states follow
        self._plant = system  # as given (the shared std table's reference is built from it)
        if cfg.bias:
            system = with_bias(system)
            obs = observability_matrix(system.A, system.C)
            if np.linalg.matrix_rank(obs) < system.n:
                raise ValueError("the accelerometer bias is not observable: A has an eigenvalue at 0 (no wall spring)")
        self.sys = system
        self._n = system.n  # the estimated state's size (bias included)
        self.tables = _shared_tables(system, replace(cfg, max_std=None) if cfg.auto else cfg, self.h)
        self._gate: AutoGate | None = None  # eps="auto": which runs' estimates are used (:mod:`.autogate`)
        self.guard = cfg.eps  # s: the youngest age at which a window supplies
        if cfg.auto:
            if noise_std is None:
                raise ValueError("eps='auto' needs the noise's standard deviation: give noise_std in m/s^2")
            self.guard = guard_age(self.tables.cond, cfg.eps, self.h)
            self._gate = AutoGate(cfg.max_std, n_runs)
        self._schedule = Schedule(self._plain_config())  # the windows' starts, restarts and cross-fade
        self._windows: list[_Window | None] = [None] * cfg.windows
        self._k = 0
        self._t0: float | None = None
        self._t_now = 0.0
        self._logging = True  # the windows log their weights until no held sample can be mended any more
        self._t_prev: float | None = None
        self._grid = (0.0, 0)  # (t, k): the tables' grid runs t + k h from the latest sample off it
        self._Aa, self._Ba = augmented(system)
        self._steps: dict[float, tuple[np.ndarray, np.ndarray]] = {}  # Phi_a(dt), Gamma_a(dt) off the grid
        self._m = cfg.n_weights or system.n  # polynomial weights per output
        self._last: GeneralEstimate | None = None  # the latest estimate, at time _t_last
        self._t_last: float | None = None
        # the hand-over (fields: those of GeneralEstimate) blends x, int q, the bias and the full state; a
        # window's own x(0) and start are the dominant's; x(0) of the run is frozen when window 0 first ends
        mixed = (0, 1, 5, 6) if cfg.bias else (0, 1, 6)
        self._handover = Handover(self._solution, mixed, (3, 4), (2,), 1, (np.full((n_runs, self.n_plant), np.nan),))
        self._x0 = self._handover.initial
        self._repair = DropoutRepair(system.zoh, system.C, n_runs, track=noise_std is not None)
        # the estimates' covariance under white noise (:mod:`.general_uncertainty`), only when noise_std is given
        # (:class:`.general_uncertainty.StdTable`): while the grid is uniform and nothing dropped, a lookup per
        # sample in the process's shared table instead (then _var is None); from a drop, the table through each
        # run's difference from it (_kept, :mod:`.general_difference`); from an interval off the grid, the
        # run's own covariance
        self._var: NoiseCovariance | None = None
        self._table: StdTable | None = None
        self._std_at: tuple | None = None  # (sample index, its std): _raw_std's, once per sample
        self._tabled = True  # may use the shared table while nothing is dropped (False: carry it from the start)
        self._pure = False  # True: never keep to the table (its reference run, and the tests' carried path)
        # after a drop on the grid: the runs' differences from the table's reference (:mod:`.general_difference`)
        self._kept: KeptToTable | None = None
        self._own = True  # whether a covariance carried from the start is still the reference's (no drop, grid)
        if noise_std is not None:
            self._sigma = noise_levels(noise_std, n_runs, system.p)
            self._sigma2 = self._sigma**2
            self._weights2, self._exact = Weights(self._sigma), np.ones(n_runs, dtype=bool)  # (the tabled std)
            self._exact.setflags(write=False)  # shared by every sample's std
            tab = self.tables
            self._var = NoiseCovariance(cfg.windows, tab.W.shape[1], system.c, system.n, self.n_plant, system.p, n_runs)

    @property
    def std(self) -> GeneralEstimateStd | None:
        """The standard deviation of every field of the latest estimate (:mod:`.general_uncertainty`),
        NaN where it has none (with eps="auto", where the run's estimate is not used); None without
        ``noise_std``."""
        s, gate = self._raw_std(), self._gate
        if gate is None or s is None or gate.all_used:
            return s
        used = gate.used
        fields = {
            name: None if v is None else np.where(used.reshape((-1,) + (1,) * (v.ndim - 1)), v, np.nan)
            for name, v in vars(s).items()
            if name not in ("noise_std", "exact")
        }
        return replace(s, **fields)

    def auto_warning(self) -> str | None:
        """With eps="auto": one line for the runs whose estimate never reached max_std so far, or was
        given up (:meth:`.autogate.AutoGate.warning`); None otherwise."""
        return None if self._gate is None else self._gate.warning()

    def _plain_config(self) -> GeneralEstimatorConfig:
        """The settings without eps="auto", its eps the guard: the windows' own estimates, all of them."""
        cfg = self.config
        return replace(cfg, eps=self.guard, max_std=None) if cfg.auto else cfg

    def _raw_std(self) -> GeneralEstimateStd | None:
        """:attr:`std` of the supplying windows, whether used or not (eps="auto" decides from it);
        computed once per sample (eps="auto" reads it, and so does the caller of :attr:`std`)."""
        k = self._k - 1
        if self._std_at is not None and self._std_at[0] == k:
            return self._std_at[1]
        if not self._carries_std:
            return None
        s = self._std_with(k, self._sigma, self._weights2)
        self._std_at = (k, s)
        return s

    def std_for(self, noise_std) -> GeneralEstimateStd | None:
        """The standard deviations of the latest estimate for another white-noise sigma of each
        accelerometer (a float, (p,) or (n_runs, p) in m/s^2), the estimator unchanged: sigma enters
        only where the covariance is read (Cov = sum over the accelerometers of sigma_r^2 E Q^(r) E^T,
        :mod:`.general_uncertainty`), so these are :attr:`std`'s for an estimator made with that
        noise_std, bit for bit. For a live run whose sensors' sigma is estimated from the samples as
        they come. None without ``noise_std`` (nothing carried); not with eps="auto", whose gate
        decided by the estimator's own sigma."""
        if self._gate is not None:
            raise ValueError("std_for is for a fixed eps: with eps='auto' the estimator's own noise_std decided")
        if not self._carries_std:
            return None
        sigma = noise_levels(noise_std, self.n_runs, self.sys.p)
        return self._std_with(self._k - 1, sigma, Weights(sigma))

    @property
    def _carries_std(self) -> bool:
        """Whether a covariance is carried (made with ``noise_std``): the shared table, kept to it, or its own."""
        return self._table is not None or self._kept is not None or self._var is not None

    def _std_with(self, k: int, sigma: np.ndarray, weights2: Weights) -> GeneralEstimateStd:
        """The standard deviations at sample index k (the latest) for the noise levels ``sigma`` (n_runs, p)."""
        table, var, npl = self._table, self._var, self.n_plant
        if table is not None:
            return std_of(table.at(k), weights2, self._n > npl, self.sys.c, npl, self._n, self._exact)
        if self._kept is not None:
            return self._kept_std(k, sigma, weights2)
        return var.std(sigma, self._n > npl, weights2)

    def _kept_std(self, k: int, sigma: np.ndarray, weights2: Weights) -> GeneralEstimateStd:
        """:attr:`std` of runs kept to the table through their differences (:mod:`.general_difference`)."""
        kept, npl, c, n = self._kept, self.n_plant, self.sys.c, self._n
        exact = ~kept.inexact
        copies = kept.rows(k)
        if copies is None:
            return std_of(None, weights2, n > npl, c, npl, n, exact)
        m = kept.m
        v = np.einsum("rs,rsl->rl", self._sigma2 if sigma is self._sigma else sigma**2, copies)
        std = np.sqrt(np.maximum(v[:, :m], 0.0))  # NaN stays NaN (x(0) from a younger window)
        state = v[:, m + c :].reshape(-1, npl, npl)
        return _fields(std, v[:, m : m + c], state, sigma, n > npl, c, npl, n, kept.na, exact)

    def _dims(self) -> tuple:
        """The noise state's sizes (:class:`NoiseCovariance`'s arguments but the runs)."""
        sys = self.sys
        return self.config.windows, self.tables.W.shape[1], sys.c, sys.n, self.n_plant, sys.p

    def _std_table(self) -> StdTable:
        """The process's shared table of this system, configuration and grid."""
        sys, cfg, var = self._plant, self._plain_config(), NoiseCovariance(*self._dims(), 1)
        key = (sys.A.tobytes(), sys.B.tobytes(), sys.C.tobytes(), sys.Dy.tobytes(), cfg, self.h)
        row = sys.p * (var.na + 2 * var.npl + var.c + var.npl**2)
        state = sys.p * var.D**2 + (var.na + 2 * var.npl) * var.D  # a Row's Q and E
        return StdTable.shared(key, self._std_reference, self.h, row, state)

    def _std_reference(self) -> GeneralEstimator:
        """A fresh estimator of the same system and settings that carries its covariance itself (one run)."""
        ref = GeneralEstimator(self._plant, self.h, self._plain_config(), n_runs=1, noise_std=1.0)
        ref._tabled, ref._pure = False, True
        return ref

    def _keep_to(self, table: StdTable) -> None:
        """A drop on the grid: keep to ``table`` through each run's difference from it, zero so far (GV6)."""
        self._kept = KeptToTable(table, self._dims(), self.n_runs)
        self._table = self._var = None

    def _carry_all(self) -> None:
        """Leave the table for good (an interval off the grid, or past its noise states): every run carries
        its own covariance from the previous sample on, Q_f + Delta there."""
        kept = self._kept
        var = kept.make(np.arange(self.n_runs), kept.home.state(self._k - 1))
        var.inexact = kept.inexact.copy()
        self._kept, self._var, self._own = None, var, False

    def _untabled(self) -> None:
        """Leave the table: the covariance as the run had it at the previous sample, carried from now on."""
        var = self._table.state_at(self._k - 1)._var
        var.n_runs, var.inexact = self.n_runs, np.zeros(self.n_runs, dtype=bool)
        var.reps = [{} for _ in range(self.n_runs)]
        self._table, self._var, self._own = None, var, False

    @property
    def dropped(self) -> np.ndarray:
        """Samples with a non-finite entry so far, per run."""
        return self._repair.dropped

    def update(self, t: float, y: np.ndarray, u: np.ndarray) -> GeneralEstimate | None:
        """Take the samples y in m/s^2, (n_runs, p) or (p,) for one run, read at t in s, with the force u
        in N held over the interval that ends at t."""
        sys, tab, sch = self.sys, self.tables, self._schedule
        y = np.array(y, dtype=float).reshape(self.n_runs, sys.p)
        u = np.array(u, dtype=float).reshape(-1)
        if u.size != self.n_runs:
            if u.size != 1:
                raise ValueError(f"expected {self.n_runs} forces, one per run, got {u.size}")
            u = np.full(self.n_runs, u[0])
        check_force(float(u[0]) if self.n_runs == 1 else u)  # a single run's value as a float: a cheaper check
        t = self._t_now = float(t)
        on_grid = True
        if self._t0 is None:
            self._t0 = self._t_prev = t
            self._grid = (t, 0)
            step = None
        else:
            check_time(t, self._t_prev)
            t_grid, k_grid = self._grid
            on_grid = abs(t - (t_grid + (k_grid + 1) * self.h)) <= 1e-6 * self.h
            self._grid = (t_grid, k_grid + 1) if on_grid else (t, 0)
            step = self.h if on_grid else t - self._t_prev  # s: the interval that ends at t
        bad = ~np.isfinite(y)
        dropped = bool(bad.any())
        Du = u[:, None] * sys.Dy  # the force's direct part of each sample
        k = self._k
        if self._table is not None and (not on_grid or k >= self._table.rows or dropped):
            if on_grid and k < self._table.cov_max:  # a drop: keep to the table through a difference (GV6)
                self._keep_to(self._table)
            else:
                self._untabled()
        elif self._kept is not None and (not on_grid or k >= self._kept.home.cov_max):
            self._carry_all()
        elif self._var is not None and self._kept is None and not self._pure:
            if not on_grid:
                self._own = False
            elif k == 0 and self._tabled and not dropped:
                self._table, self._var = self._std_table(), None
                self._table.use()  # a live run keeps it ahead from this first sample on
            elif dropped and k > 0 and self._own:  # carried from the start as the reference: keep to the table
                table = self._std_table()
                if k < table.cov_max:
                    self._keep_to(table)
                else:
                    self._own = False
            elif dropped:
                self._own = False
        kept = self._kept
        read = ~bad
        if kept is not None and dropped:  # the runs dropping this sample carry their own noise state over it
            runs = np.flatnonzero(bad.any(axis=1))
            self._var = kept.open(runs, k)
            read = read[runs]
        repair, var = self._repair, self._var
        if var is not None:  # this sample's noise, fresh or (dropped) the latest estimate's carried to t
            predict = None
            if dropped and self._last is not None:
                predict = self.sys.C @ zoh(self.sys.A, self.sys.B, t - self._t_last)[0]
            var.sample(read, predict)
        if dropped:
            last = self._last
            anchor = None if last is None else (self._t_last, last.full.T)
            y = np.where(bad, repair.fill(t, step, y - Du, u, anchor) + Du, y)
            if var is not None and repair.predictions:
                self._early_noise()
        if self._k > 0:
            sch.advance(t, self.h if on_grid else None)  # every started window one sample older
        Gu = u[:, None] * tab.Gamma_a
        for j, w in enumerate(self._windows):
            if w is None:
                continue
            if sch.index[j] > 0:  # on the grid: the tables of its age
                # the forced response over the interval ending now, with the held u: x_f,i+1 = Phi x_f,i + Gamma u_i
                w.xf = einsum("ij,rj->ri", tab.Phi_a, w.xf) + Gu
                w.i += 1
                self._take(j, w, y, Du, self.h, tab.W[w.i])
            else:
                self._take(j, w, y, Du, step, self._off_grid(j, w, step, u))  # step: h on the grid
        if self._k == 0:
            sch.first(t)
            self._windows[0] = self._start(0, t, np.zeros((self.n_runs, sys.c)), y, Du)
        h = step
        if repair.pending or sch.supplied is None:
            # no estimate at this sample: what predictions may need (:mod:`.dropout`)
            for _, t_i, _, delta in repair.record(t, h, y - Du, u):
                self._mend(t_i, delta)
            if (var is not None or kept is not None) and repair.predictions:
                self._early_noise()
        elif repair.kept:
            repair.clear()
        fields = self._handover.estimate(sch.supplied)  # the supplying windows' (:mod:`.handover`)
        est = None if fields is None else GeneralEstimate(*fields)
        if var is not None:
            self._estimate_covariance(fields is not None)
        if est is not None:
            if self._logging and not repair.pending:  # no held sample is mended from now on (:mod:`.dropout`)
                self._logging = False
                for w in self._windows:
                    if w is not None:
                        w.log = None
                if var is not None:
                    var.reps = [{} for _ in range(var.n_runs)]
                if kept is not None:
                    kept.reps = [{} for _ in range(self.n_runs)]
            self._last, self._t_last = est, t
        gate = self._gate
        if gate is not None and est is not None:  # the supplier, before a restart changes its start
            old, _, weight = sch.supplied
            supplier, weight = (old, sch.start[old]), weight
        if self._k > 0 and sch.due:  # restarts (at age t_max) and the staggered first starts, after the estimate

            def open_window(j: int, t: float, offset: np.ndarray) -> None:
                sch.open(j, t)
                self._windows[j] = self._start(j, t, offset, y, Du)

            if var is not None:
                endings = {j: self._maps(self._windows[j]) for j, restart in sch.due if restart}
                var.restart(sch.due, endings, fields is None)

            self._handover.start(sch.due, t, fields, np.zeros((self.n_runs, sys.c)), open_window)
        if kept is not None:  # the restarts' map on the differences, the carried runs' folded back
            kept.step(self._k, var)
            self._var = None
        self._k += 1
        self._t_prev = t
        if gate is not None:
            if est is None:
                gate.blind()
                return None
            return self._gated(t, est, supplier, weight)
        return est

    def _gated(self, t: float, est: GeneralEstimate, supplier: tuple, weight: float) -> GeneralEstimate | None:
        """eps="auto": the estimate of the runs whose supplier is good enough (its largest position std
        over the carts), NaN elsewhere (None when no run's is); the windows, and everything carried, unchanged."""
        gate = self._gate
        used = gate.update(t, supplier, weight, np.max(self._raw_std().x, axis=1))
        if gate.all_used:
            return est
        if not gate.any_used:
            return None
        mask = used[:, None]
        fields = {
            name: None if v is None else np.where(mask, v, np.nan)
            for name, v in vars(est).items()
            if name != "window_start"
        }
        return replace(est, **fields)

    def _start(self, j: int, t: float, offset: np.ndarray, y: np.ndarray, Du: np.ndarray) -> _Window:
        """A window in slot j that starts at this sample, its age-0 sample (x_f,0 = 0, omega_0 = h)."""
        tab = self.tables
        track = self._repair.track  # with noise_std: the covariance sums over the logs (:class:`WeightLog`)
        w = _Window(t, self.n_runs, tab.H.shape[1], tab.W.shape[1], offset, self._logging, self.sys.p, track)
        w.i = 0
        self._take(j, w, y, Du, self.h, tab.W[0])
        return w

    def _take(self, j: int, w: _Window, y: np.ndarray, Du: np.ndarray, omega: float, W: np.ndarray) -> None:
        # z_i = y_i - C x_f,i - D_y u_(i-1) = C Phi^i x(t0);  q += omega_i W_i z_i  (Du: D_y u_(i-1) per run)
        tab = self.tables
        z = y - einsum("pj,rj->rp", tab.Ca, w.xf) - Du
        w.q += omega * einsum("mp,rp->rm", W, z)
        if w.log is not None:
            w.log[self._t_now] = (omega, W)
        if self._var is not None:
            self._var.take(j, omega, W)

    def _early_noise(self) -> None:
        """The noise of samples the repair predicted from the read ones, or held and found (:mod:`.dropout`),
        into the covariance: exact before the first estimate; a run mended after it is marked not exact."""
        repair, kept = self._repair, self._kept
        logs = [(j, w.log) for j, w in enumerate(self._windows) if w is not None and w.log is not None]
        for kind, t, run, mask, rows, weights in repair.predictions:
            var, r = self._var, run  # run r's noise state: carried, or its difference (GV6)
            view = kept is not None and kept.local(run) is None  # a read sample's mend, on Delta itself
            if kept is not None:
                var, r = (kept.mend_view(run), 0) if view else (var, kept.local(run))
            outputs = np.flatnonzero(mask)
            if kind == "held":  # the held value is the previous sample's
                reps = [var.rep_of(r, weights, int(o)) for o in outputs]
            else:
                reps = [  # (a Rep keeps its arrays for every later sum over it)
                    Rep({row: float(w) for row, w in zip(rows, weights[k], strict=True) if w != 0.0})
                    for k in range(len(outputs))
                ]
            if kind != "found":
                var.predicted(r, t, outputs, reps, logs)
            elif self._last is None and self._logging:
                for k, o in enumerate(outputs):
                    var.mend(r, t, int(o), reps[k], logs)
                if view:
                    kept.mended(run)
            elif kept is not None:
                kept.inexact[run] = True
            else:
                var.inexact[r] = True
        repair.predictions.clear()

    def _estimate_covariance(self, exists: bool) -> None:
        """The covariance of this sample's estimate, from the supplying windows' maps (:mod:`.general_uncertainty`)."""
        var = self._var
        if not exists:
            var.cov = None
            return
        old, new, weight = self._schedule.supplied
        E_old = var.window_map(old, *self._maps(self._windows[old]))
        E_new = None if new is None or weight == 1.0 else var.window_map(new, *self._maps(self._windows[new]))
        x0 = "frozen" if self._x0.frozen is not None else ("own" if old == 0 else "missing")
        var.estimate(E_old, E_new, weight, x0)

    def _off_grid(self, j: int, w: _Window, dt: float, u: np.ndarray) -> np.ndarray:
        """Window j's step over an interval dt off the grid: its forced response and its own P, pinv(P),
        Phi_a(s) and H at its new age s; returns its weight W(s), (mq, p)."""
        tab = self.tables
        if w.own is None:  # it leaves the grid at age index w.i: continue from the tables there
            w.own = (tab.Pa[w.i], tab.P[w.i], None, None)
        Phi_a, Gamma_a = self._step(dt)
        w.xf = einsum("ij,rj->ri", Phi_a, w.xf) + u[:, None] * Gamma_a
        w.i += 1
        Pa = Phi_a @ w.own[0]  # Phi_a(s)[:, :n]
        CPhi = tab.Ca @ Pa  # C Phi(s)
        W = self._weights(self._schedule.age[j], CPhi)
        P = w.own[1] + dt * (W @ CPhi)
        G = np.linalg.pinv(P, rcond=1e-15)
        w.own = (Pa, P, G, Pa @ G)
        return W

    def _weights(self, s: float, CPhi: np.ndarray) -> np.ndarray:
        """W at age s in s, (mq, p): the polynomial weights (s / t_max)^j per output, or (C Phi(s))^T."""
        if self.config.weights == "polynomial":
            w = (s / self.config.t_max) ** np.arange(self._m)
            p = self.sys.p  # row j p + r: w_j, output r (as Tables.W): np.kron(w[:, None], I_p)'s products
            return (w[:, None, None] * np.eye(p)).reshape(self._m * p, p)
        return CPhi.T.copy()

    def _step(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """(Phi_a, Gamma_a) of the augmented system over dt s, computed once per interval length."""
        got = self._steps.get(dt)
        if got is None:
            if len(self._steps) >= 256:  # irregular times: keep the memory bounded
                self._steps.clear()
            got = self._steps[dt] = zoh(self._Aa, self._Ba, dt)
        return got

    def _mend(self, t_i: float, delta: np.ndarray) -> None:
        """A held sample at t_i found exactly (:mod:`.dropout`): its correction delta (n_runs, p) of
        z is added to the moments q of every window that took it (q is linear in z: q += omega_i W_i z_i)."""
        for w in self._windows:
            if w is None or w.log is None or t_i not in w.log:
                continue
            omega, W = w.log[t_i]
            w.q += omega * einsum("mp,rp->rm", W, delta)

    def _maps(self, w: _Window) -> tuple[np.ndarray, np.ndarray]:
        """(H, G) of window w at its latest sample: its age's tables, or its own off the grid."""
        if w.own is None:
            return self.tables.H[w.i], self.tables.G[w.i]
        return w.own[3], w.own[2]

    def _solution(self, j: int) -> tuple:
        """The fields of GeneralEstimate of the window in slot j alone."""
        w = self._windows[j]
        n, npl = self._n, self.n_plant
        H, G = self._maps(w)
        xa = einsum("am,rm->ra", H, w.q) + w.xf
        wx0 = einsum("nm,rm->rn", G, w.q)[:, :npl]
        (x0,) = self._x0.of(j, (wx0,))
        bias = xa[:, npl:n] if n > npl else None
        return xa[:, :npl], w.offset + xa[:, n:], x0, wx0, w.t_start, bias, xa[:, :n]


def guard_age(cond: np.ndarray, eps: float, h: float) -> float:
    """eps="auto": the youngest age in s at which a window may supply, the first sample at least ``eps``
    old (the guard AUTO_MIN_AGE) whose cond P (``cond``, per age index) is at most COND_MAX. A noise-free
    run's std is 0 from the first sample, but a nearly singular P_k gives a biased solve (chain2: cond
    P = 9e15 at 20 ms; 1e12 from 93 ms on, 0.48 s with a bias per accelerometer)."""
    k0 = int(np.ceil(eps / h - 1e-9))
    ok = np.flatnonzero(cond[k0:] <= COND_MAX)
    if ok.size == 0:
        raise ValueError(
            f"eps 'auto': no window age up to t_max = {(cond.size - 1) * h:g} s has cond P <= {COND_MAX:.0e}"
        )
    return round((k0 + int(ok[0])) * h, 12)


_cache: dict[tuple, Tables] = {}
TABLES_CACHE = 8  # the latest used Tables kept (a few MB each at t_max = 4 s and 1 kHz)


def _shared_tables(sys: LinearSystem, cfg: GeneralEstimatorConfig, h: float) -> Tables:
    """Tables built once per (system, config, h) in a process: every run of a batch reuses them."""
    key = (sys.A.tobytes(), sys.B.tobytes(), sys.C.tobytes(), cfg, h)
    tab = _cache.pop(key, None)
    if tab is None:
        if len(_cache) >= TABLES_CACHE:
            del _cache[next(iter(_cache))]  # the least recently used
        tab = Tables(sys, cfg, h)
    _cache[key] = tab
    return tab


# The conditioning rule for eps: a window supplies once the noise gain of every position (its std
# per unit std of the accelerometer noise, in m per m/s^2, see noise_gain) is at most this. At 25 dB
# on chain2 (sigma about 0.05 m/s^2) that is 5e-3 m at the youngest supplying age, falling fast after.
GAIN_MAX = 0.1
SPAN = 4.0  # t_max = SPAN eps: with two windows, a supplying window after the first is >= 2 eps old
# ... and at least this long (s): an older window has seen more samples, and on the slider at 25 dB
# t_max = 1 s gave 2.2e-3 m RMS over 0.5-2 s against 1.5e-3 m at 2 s (seeds 1-20)
T_MAX_MIN = 2.0
EPS_STEP = 0.05  # s: eps is rounded up to a multiple of this
SEARCH_HORIZON = 8.0  # s: the longest eps searched
# A window whose P_k is worse conditioned than this is never chosen to supply: its pseudo-inverse
# cuts directions it cannot resolve, so its noise gain reads low while its estimate is biased (on
# chain2 the gain dips to 7e2 m per m/s^2 at 20 ms, where cond P = 9e15, before rising to 1e4 at 50 ms).
COND_MAX = 1e12
# For a nearly unobservable plant (no age meets GAIN_MAX): eps is the first age whose gain is within
# this factor of the best one up to the horizon, and the choice comes with a warning.
FALLBACK_FACTOR = 1.5


_probes: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}


def _probe(sys: LinearSystem, h: float, weights: str, bias: bool) -> tuple[np.ndarray, np.ndarray]:
    """(worst position noise gain, with inf where cond P > COND_MAX; cond P) at every age 0 ... SEARCH_HORIZON,
    of the system as estimated (with its bias states when ``bias``). Computed once per (system, h, weights,
    bias) in a process (read-only arrays): a single window of SEARCH_HORIZON s costs about 30 ms to table."""
    key = (sys.A.shape, sys.c, sys.A.tobytes(), sys.B.tobytes(), sys.C.tobytes(), h, weights, bias)
    got = _probes.get(key)
    if got is None:
        probe = GeneralEstimatorConfig(eps=h, t_max=SEARCH_HORIZON, windows=1, weights=weights)
        est = with_bias(sys) if bias else sys
        tab = Tables(est, probe, h)
        worst = tab.noise[:, : est.c].max(axis=1)
        got = (np.where(tab.cond <= COND_MAX, worst, np.inf), tab.cond)
        for a in got:
            a.setflags(write=False)
        if len(_probes) >= 16:
            _probes.clear()
        _probes[key] = got
    return got


def _config(age: float, span: float, windows: int, weights: str, bias: bool) -> GeneralEstimatorConfig:
    eps = round(float(np.ceil(age / EPS_STEP - 1e-9) * EPS_STEP), 12)
    return GeneralEstimatorConfig(
        eps=eps, t_max=max(span * eps, T_MAX_MIN), windows=windows, weights=weights, bias=bias
    )


def recommended_config(
    sys: LinearSystem,
    h: float,
    gain_max: float = GAIN_MAX,
    span: float = SPAN,
    windows: int = 2,
    weights: str = "polynomial",
    bias: bool = False,
) -> GeneralEstimatorConfig:
    """eps and t_max chosen by conditioning: eps = the first age at which every position's noise gain
    is at most ``gain_max`` and cond P at most COND_MAX (rounded up to EPS_STEP), t_max = max(``span``
    eps, T_MAX_MIN). With ``bias`` the rule applies to the system with a bias state per accelerometer,
    which the returned config then estimates (the bias is harder to tell from the positions: chain2
    needs 2.3 s instead of 1.05 s).

    The noise gain of a square P (m = n, one output) does not depend on t_max (the weights' scale
    cancels), so it is searched once on a single window of SEARCH_HORIZON s. Raises ValueError when
    no age up to that horizon is well enough conditioned: the plant is then too nearly unobservable
    (:func:`choose_config` falls back, with a warning).
    """
    worst, _ = _probe(sys, h, weights, bias)
    ok = np.nonzero(worst <= gain_max)[0]
    if ok.size == 0:
        best = np.min(worst)
        raise ValueError(
            f"no window up to {SEARCH_HORIZON:g} s old estimates the positions with a noise gain <= {gain_max:g}"
            + (f" (best {best:.3g} m per m/s^2)" if np.isfinite(best) else "")
            + ": the plant is too nearly unobservable"
        )
    return _config(ok[0] * h, span, windows, weights, bias)


def choose_config(
    sys: LinearSystem,
    h: float,
    gain_max: float = GAIN_MAX,
    span: float = SPAN,
    windows: int = 2,
    weights: str = "polynomial",
    bias: bool = False,
) -> tuple[GeneralEstimatorConfig, str | None]:
    """:func:`recommended_config` and None; for a nearly unobservable plant, a fallback and its warning.

    When no age up to SEARCH_HORIZON meets ``gain_max``, eps is the first age whose noise gain is
    within FALLBACK_FACTOR of the best one (noise-free, the estimate is exact all the same; with
    noise, that much noisier than the rule allows). Raises ValueError only when no age up to the
    horizon has cond P <= COND_MAX: no window can be solved reliably.
    """
    try:
        return recommended_config(sys, h, gain_max, span, windows, weights, bias), None
    except ValueError:
        pass
    worst, cond = _probe(sys, h, weights, bias)
    best = float(np.min(worst))
    if not np.isfinite(best):
        raise ValueError(
            f"no window up to {SEARCH_HORIZON:g} s old has cond P <= {COND_MAX:.0e} (best {np.min(cond[1:]):.1e}): "
            "the plant is too nearly unobservable to estimate"
        )
    first = int(np.nonzero(worst <= FALLBACK_FACTOR * best)[0][0])
    cfg = _config(first * h, span, windows, weights, bias)
    warning = (
        f"the plant is nearly unobservable: no window up to {SEARCH_HORIZON:g} s old estimates the positions with a "
        f"noise gain <= {gain_max:g} m per m/s^2 (best {best:.3g}); eps = {cfg.eps:g} s, where it is within "
        f"{FALLBACK_FACTOR:g} times the best: noisy samples give estimates {best / gain_max:.3g} times noisier or more"
    )
    return cfg, warning
