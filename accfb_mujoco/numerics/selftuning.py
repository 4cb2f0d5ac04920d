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

and P(t) and q(t) are affine in a = -c/m and b = -k/m. Every sample solves each live window with
each run's current model: a model change takes effect at once, on the whole window's data, with
O(1) work per sample and no history kept. The quadrature is the linear interpolant of z
(model-free, O(h^2); the algebraic estimator's ``quadrature`` setting is not used).

**Dropped samples.** A non-finite y is a dropped read. The identifier joins the read samples
around it (model-free, see :mod:`accfb_mujoco.numerics.identification`). The state estimate
replaces it, as the algebraic estimator does (:mod:`accfb_mujoco.numerics.dropout`), by the
prediction of the model in use from the latest estimate over the interval; before the first
estimate (the first eps seconds) z is held instead.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .equations import EquationSet, Moments, exact_constant_moments
from .estimator import Estimate, EstimatorConfig, per_run
from .identification import Identification, Identifier, IdentifierConfig
from .quadrature import shift, zoh_step

MAX_PRIOR = 1e10  # a prior beyond this (in SI units) is refused as absurd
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
    """

    mass: np.ndarray | None = field(default=None, repr=False)
    damping: np.ndarray | None = field(default=None, repr=False)
    stiffness: np.ndarray | None = field(default=None, repr=False)
    identified: np.ndarray | None = field(default=None, repr=False)


@dataclass(frozen=True)
class SelfTuningConfig:
    """Tunables of :class:`SelfTuningEstimator`.

    estimator : EstimatorConfig
        eps, t_max, windows and the equation set of the state estimate (``quadrature`` unused).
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
    """

    estimator: EstimatorConfig = field(default_factory=EstimatorConfig.recommended)
    identifier: IdentifierConfig | None = None
    update_period: float = 0.05
    adopt: bool = True
    prior_chi2: float = 16.27
    prior_rejections: int = 2

    def __post_init__(self) -> None:
        if not (np.isfinite(self.update_period) and self.update_period > 0):
            raise ValueError(f"update_period must be a finite time > 0 s, got {self.update_period}")
        if not (np.isfinite(self.prior_chi2) and self.prior_chi2 >= 0):
            raise ValueError(f"prior_chi2 must be a finite number >= 0, got {self.prior_chi2}")
        if not (isinstance(self.prior_rejections, int) and self.prior_rejections >= 1):
            raise ValueError(f"prior_rejections must be a whole number >= 1, got {self.prior_rejections}")

    def identifier_config(self) -> IdentifierConfig:
        if self.identifier is not None:
            return self.identifier
        return IdentifierConfig(bias="beta" in self.estimator.equations.unknowns)


class _Window:
    """Model-free running moments over one window (time from its start)."""

    def __init__(self, t_start: float, n_runs: int, n: int, x_int_offset: np.ndarray) -> None:
        self.t_start = t_start
        self.s = 0.0
        self.Ys = np.zeros((n_runs, n))  # sample part of int s^j y
        self.Ju = np.zeros((n_runs, n))  # force part of int s^j y, times m
        self.Uu = np.zeros((n_runs, n))  # int s^j u, exact under the hold
        self.x_int_offset = x_int_offset.copy()


class _Affine:
    """P(t) and q(t) of an equation set as affine functions of (a, b), evaluated per run.

    The three matrices of P at a window age are cached (every window sees the same ages on a
    uniform grid); q's dependence on a and b is probed once, so that sets whose right-hand side
    holds moments only (the integral sets) evaluate it once per solve.
    """

    MAX_CACHED = 50_000  # ages, about 1 kB each

    def __init__(self, eq: EquationSet) -> None:
        self.eq = eq
        self.n = n = max(eq.n_y_moments, eq.n_v_moments)
        self._P: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        rng = np.random.default_rng(0)
        probe = Moments(Y=rng.standard_normal((2, n)), V=rng.standard_normal((2, n)), z=rng.standard_normal(2))
        q0 = eq.rhs(1.3, 0.0, 0.0, probe)
        self._q_uses = tuple(not np.array_equal(eq.rhs(1.3, *ab, probe), q0) for ab in ((1.0, 0.0), (0.0, 1.0)))

    def _matrices(self, s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        key = round(s, 12)
        if key not in self._P:
            if len(self._P) >= self.MAX_CACHED:
                self._P.clear()
            U = exact_constant_moments(s, self.n)  # the linear interpolant integrates constants exactly
            P0 = self.eq.matrix(s, 0.0, 0.0, U)
            self._P[key] = (P0, self.eq.matrix(s, 1.0, 0.0, U) - P0, self.eq.matrix(s, 0.0, 1.0, U) - P0)
        return self._P[key]

    def solve(self, s: float, a: np.ndarray, b: np.ndarray, mom: Moments) -> np.ndarray:
        eq = self.eq
        P0, Pa, Pb = self._matrices(s)
        P = P0 + a[:, None, None] * Pa + b[:, None, None] * Pb
        q = q0 = eq.rhs(s, 0.0, 0.0, mom)
        if self._q_uses[0]:
            q = q + a[:, None] * (eq.rhs(s, 1.0, 0.0, mom) - q0)
        if self._q_uses[1]:
            q = q + b[:, None] * (eq.rhs(s, 0.0, 1.0, mom) - q0)
        return np.linalg.solve(P, q[:, :, None])[:, :, 0]


class SelfTuningEstimator:
    """The algebraic state estimate with an identified model; see the module docstring.

    Parameters
    ----------
    prior_mass, prior_damping, prior_stiffness : float
        The prior model: m in kg (> 0), c in N*s/m (>= 0), k in N/m (> 0).
    config : SelfTuningConfig, optional
    n_runs : int
        Number of independent runs estimated at once; each identifies its own model.

    Notes
    -----
    Call :meth:`update` once per sample with the force u in N held over the interval that ends at
    t (the force under which y was read); the first sample's force is the one acting before it.
    """

    def __init__(
        self,
        prior_mass: float,
        prior_damping: float,
        prior_stiffness: float,
        config: SelfTuningConfig | None = None,
        n_runs: int = 1,
    ) -> None:
        m, c, k = check_prior(prior_mass, prior_damping, prior_stiffness)
        if not (isinstance(n_runs, (int, np.integer)) and n_runs >= 1):
            raise ValueError(f"n_runs must be a whole number >= 1, got {n_runs}")
        self.config = config or SelfTuningConfig()
        self.n_runs = n_runs = int(n_runs)
        self.prior = (m, c, k)
        self.mass, self.damping, self.stiffness = (np.full(n_runs, v) for v in (m, c, k))
        self.identified = np.zeros(n_runs, dtype=bool)
        self.prior_distance = np.full(n_runs, np.nan)  # d^T Sigma^-1 d of (ST-1) at the latest refresh
        self._rejections = np.zeros(n_runs, dtype=np.int64)  # refreshes in a row at which (ST-1) rejected the prior
        self.identifier = Identifier(self.config.identifier_config(), n_runs)
        self.identification: Identification | None = None
        eq = self.config.estimator.equations
        self._eq = _Affine(eq)
        self._i = {name: eq.index(name) for name in ("x_int", "x", "xdot", "x0", "xdot0")}
        self._i_bias = eq.index("beta") if "beta" in eq.unknowns else None
        self._windows: list[_Window | None] = [None] * self.config.estimator.windows
        self._run_x0: tuple[np.ndarray, np.ndarray] | None = None
        self._t_prev: float | None = None
        self._y_prev = self._u_prev = None
        self._next_refresh = -np.inf
        self._last: SelfTuningEstimate | None = None

    def update(self, t: float, y, u) -> SelfTuningEstimate | None:
        """Take the sample y (m/s^2, NaN if dropped) read at t (s) under the force u (N); the estimate or None."""
        t = float(t)
        y, u = per_run(y, self.n_runs), per_run(u, self.n_runs)
        if not np.all(np.isfinite(u)):
            raise ValueError("the self-tuning estimator needs finite forces")
        read = np.isfinite(y)
        if self._t_prev is None and not read.all():
            raise ValueError("the first sample of a run must be finite: nothing to predict a dropped one from")
        if self._t_prev is not None and not t > self._t_prev:
            raise ValueError(f"samples must come in increasing time: got t = {t} s after {self._t_prev} s")
        cfg = self.config.estimator
        tol = 1e-9 * max(cfg.t_max, 1.0)
        refresh = t >= self._next_refresh - tol
        ident = self.identifier.update(t, y, u, solve=refresh)
        if refresh:
            self._next_refresh = t + self.config.update_period
            self._adopt(ident)
        if not read.all():
            y = self._predict(t, y, u, ~read)
        if self._t_prev is None:
            self._windows[0] = _Window(t, self.n_runs, self._eq.n, np.zeros(self.n_runs))
            self._t0 = t
            self._t_prev, self._y_prev, self._u_prev = t, y, u
            return None
        self._advance(t - self._t_prev, y, u)
        self._t_prev, self._y_prev, self._u_prev = t, y, u
        estimate = self._last = self._estimate(tol)
        for j, w in enumerate(self._windows):
            if w is not None and w.s >= cfg.t_max - tol:
                ending = self._solution(w)
                if j == 0 and self._run_x0 is None:
                    self._run_x0 = (ending.x0.copy(), ending.xdot0.copy())
                self._windows[j] = _Window(t, self.n_runs, self._eq.n, ending.x_int)
            elif w is None and t - self._t0 >= j * cfg.t_max / cfg.windows - tol:
                offset = estimate.x_int if estimate is not None else np.zeros(self.n_runs)
                self._windows[j] = _Window(t, self.n_runs, self._eq.n, offset)
        return estimate

    def _adopt(self, ident: Identification) -> None:
        """(ST-1): the excited runs use their identified model where it rejects the prior, else the prior."""
        self.identification = ident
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

    def _predict(self, t: float, y: np.ndarray, u: np.ndarray, dropped: np.ndarray) -> np.ndarray:
        """y with its dropped samples replaced by the model in use's prediction from the latest estimate."""
        m, c, k = self.mass, self.damping, self.stiffness
        z = self._y_prev - self._u_prev / m  # held, before the first estimate
        last = self._last
        if last is not None:
            z = z.copy()
            for r in np.flatnonzero(dropped):
                a, b = -c[r] / m[r], -k[r] / m[r]
                Phi, Gamma = zoh_step(a, b, t - self._t_prev)
                x, xdot = Phi @ np.array([last.x[r], last.xdot[r]]) + Gamma * (u[r] / m[r])
                z[r] = b * x + a * xdot + (0.0 if last.bias is None else last.bias[r])
        return np.where(dropped, z + u / m, y)

    def _advance(self, h: float, y: np.ndarray, u: np.ndarray) -> None:
        n = self._eq.n
        j1 = np.arange(1, n + 1)
        held = h**j1 / j1  # int_0^h sigma^j
        wb = h**j1 / (j1 + 1)  # linear interpolant: weight of the interval's end value
        wa = held - wb  # and of its start value
        local_s = self._y_prev[:, None] * wa + y[:, None] * wb
        local_j = u[:, None] * (held - wb) - self._u_prev[:, None] * wa
        for w in self._windows:
            if w is None:
                continue
            s0, s1 = w.s, w.s + h
            T = shift(s0, n)
            w.Ys += np.einsum("rj,ij->ri", local_s, T)  # einsum, not matmul: the same bits for any batch size
            w.Ju += np.einsum("rj,ij->ri", local_j, T)
            w.Uu += u[:, None] * ((s1**j1 - s0**j1) / j1)
            w.s = s1

    def _solution(self, w: _Window) -> SelfTuningEstimate:
        m = self.mass
        a, b = -self.damping / m, -self.stiffness / m
        mom = Moments(Y=w.Ys + w.Ju / m[:, None], V=w.Uu / m[:, None], z=self._y_prev - self._u_prev / m)
        gamma = self._eq.solve(w.s, a, b, mom)
        i = self._i
        wx0, wv0 = gamma[:, i["x0"]], gamma[:, i["xdot0"]]
        if self._run_x0 is not None:
            x0, v0 = self._run_x0
        elif w is self._windows[0]:
            x0, v0 = wx0, wv0
        else:
            x0 = v0 = np.full(self.n_runs, np.nan)
        return SelfTuningEstimate(
            x_int=w.x_int_offset + gamma[:, i["x_int"]],
            x=gamma[:, i["x"]],
            xdot=gamma[:, i["xdot"]],
            x0=x0,
            xdot0=v0,
            window_x0=wx0,
            window_xdot0=wv0,
            window_start=w.t_start,
            bias=None if self._i_bias is None else gamma[:, self._i_bias],
            mass=self.mass.copy(),
            damping=self.damping.copy(),
            stiffness=self.stiffness.copy(),
            identified=self.identified.copy(),
        )

    def _estimate(self, tol: float) -> SelfTuningEstimate | None:
        cfg = self.config.estimator
        live = sorted(
            (w for w in self._windows if w is not None and w.s >= cfg.eps - tol), key=lambda w: w.s, reverse=True
        )
        if not live:
            return None
        old = self._solution(live[0])
        weight = 1.0
        if len(live) > 1 and cfg.fade > 0:
            weight = min(1.0, max(0.0, (cfg.t_max - live[0].s) / cfg.fade))
        if weight == 1.0:
            return old
        new = self._solution(live[1])
        mixed = {n: weight * getattr(old, n) + (1 - weight) * getattr(new, n) for n in ("x_int", "x", "xdot")}
        if old.bias is not None:
            mixed["bias"] = weight * old.bias + (1 - weight) * new.bias
        dominant = old if weight >= 0.5 else new
        return SelfTuningEstimate(
            x0=old.x0, xdot0=old.xdot0, window_x0=dominant.window_x0, window_xdot0=dominant.window_xdot0,
            window_start=dominant.window_start, mass=old.mass, damping=old.damping, stiffness=old.stiffness,
            identified=old.identified, **mixed,
        )  # fmt: skip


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
