r"""The algebraic state estimator: running moments of the measured acceleration, then P^-1 q.

Delpoux et al. (CDC 2013), eqs. (1)-(11), and the other equation sets of
:mod:`accfb_mujoco.numerics.equations`. The estimator is fed one accelerometer sample at a time, paired
with the normalised force v = u/m that was acting when the sample was taken (SPEC.md section 6):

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

Windows. Time in the equations counts from a window's start. With ``windows=1`` the estimator
follows the paper: one window, restarted at window time t_max, blind for eps after each restart.
With ``windows=N >= 2`` the windows are staggered by t_max/N, so that when the oldest restarts,
the next is t_max (N-1)/N old, past eps: after the first eps the estimate never has a gap. The
estimate comes from the oldest window; over the last t_max/(4N) of its life it is cross-faded
linearly into the next oldest, so that a hand-over moves the estimate no more than the noise
does (two windows disagree by their noise, and a hard switch would show it as a jump).

Bad samples. A non-finite sample (a dropped read) is never integrated: its z is predicted
through the plant model, from the latest estimate or, before the first estimate, from the two
previous samples; the second sample of a run, with one sample before it, is held and then
corrected in the moments once the third arrives (if the third is dropped too, the hold stays
uncorrected: a limitation, of probability P^2 at drop rate P). Drops are counted in
:attr:`AlgebraicEstimator.dropped`. The force v must be finite.

Everything is vectorised over independent runs: y, v and every estimate have shape (n_runs,).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .equations import INTEGRAL, PAPER, EquationSet, Moments
from .quadrature import QUADRATURES, make_quadrature, shift, zoh_step

# The cross-fade lasts this fraction of the stagger t_max / windows. Shorter fades keep the
# younger (noisier) window's share small; 1/4 keeps each hand-over's per-sample step far below the
# noise's own (measured at 25 dB, t_max = 1 s: the RMS error is 2.4e-3 m at 1/4 against 3.0e-3 m
# at 1/2, for the integral set).
FADE_FRACTION = 0.25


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
    equations : EquationSet
        Which set of equations to solve.
    quadrature : str
        How z is integrated over a sample interval: "exact-zoh" or "trapezoid".
    windows : int
        Number of staggered windows; 1 is the paper's single restarting window. With N >= 2,
        0.75 t_max / N (the next window's age when a hand-over starts) must be at least eps.
    """

    eps: float = 0.05
    t_max: float = 2.0
    equations: EquationSet = INTEGRAL
    quadrature: str = "exact-zoh"
    windows: int = 2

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
        if not (np.isfinite(self.eps) and self.eps > 0):
            raise ValueError(f"eps must be a finite time > 0 s, got {self.eps}")
        if not (np.isfinite(self.t_max) and self.t_max > self.eps):
            raise ValueError(f"t_max must be a finite time > eps = {self.eps} s, got {self.t_max}")
        if self.quadrature not in QUADRATURES:
            raise ValueError(f"quadrature must be one of {QUADRATURES}, got {self.quadrature!r}")
        if not (isinstance(self.windows, int) and self.windows >= 1):
            raise ValueError(f"windows must be a whole number >= 1, got {self.windows}")
        if self.windows > 1 and (1 - FADE_FRACTION) * self.t_max / self.windows < self.eps:
            raise ValueError(
                f"with {self.windows} windows, t_max = {self.t_max:g} s is too short for eps = {self.eps:g} s: "
                f"the next window must be past eps when a hand-over starts, "
                f"so t_max must be at least {self.eps * self.windows / (1 - FADE_FRACTION):g} s"
            )

    @property
    def fade(self) -> float:
        """Duration in s of the cross-fade at the end of a window's life (0 with one window)."""
        return FADE_FRACTION * self.t_max / self.windows if self.windows > 1 else 0.0


def per_run(value, n_runs: int) -> np.ndarray:
    """``value`` as an array of one float per run: a scalar is repeated, any other size refused."""
    a = np.asarray(value, dtype=float).reshape(-1)
    if a.size == n_runs:
        return a
    if a.size == 1:
        return np.full(n_runs, a[0])
    raise ValueError(f"expected {n_runs} values, one per run, got {a.size}")


class _Tables:
    """What depends only on a window's age, for samples on a uniform grid of step h.

    Every window of a run sees the same ages 0, h, 2h, ..., so the interval update, the moments
    of 1 and the solve are computed once per age index and reused by every window and restart:
    per sample, a window costs two small matrix products.
    """

    MAX_ENTRIES = 20_000  # ages cached at most: about 1.2 kB each (measured), 25 MB at most per set

    def __init__(self, eq: EquationSet, a: float, b: float, weights, h: float) -> None:
        self.eq, self.a, self.b, self.h = eq, a, b, h
        self.n = n = max(eq.n_y_moments, eq.n_v_moments)
        alpha, beta, gamma = weights
        self._W = np.stack([alpha, beta, gamma])  # rows for [z0, z1, v]
        self._ab = alpha + beta
        self._k1 = np.arange(1, n + 1)
        self._steps: list[tuple[np.ndarray, np.ndarray]] = []
        self._U: list[np.ndarray] = [np.zeros(n)]
        self._G: dict[int, np.ndarray] = {}
        # the right-hand side is linear in [Y, V, z]: its matrix, column by column
        F = 2 * n + 1
        basis = np.eye(F)
        mom = Moments(Y=basis[:, :n], V=basis[:, n : 2 * n], z=basis[:, 2 * n])
        self._rhs = lambda t: eq.rhs(t, a, b, mom).T  # (n_unknowns, F)

    def step(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """(K, held) for the interval from age i h to (i + 1) h: Y += [z0, z1, v] K, V += v held."""
        while len(self._steps) <= i:
            j = len(self._steps)
            s0, s1 = j * self.h, (j + 1) * self.h
            T = shift(s0, self.n)
            held = (s1**self._k1 - s0**self._k1) / self._k1  # exact on the held force
            K = self._W @ T.T
            K[2] += held
            self._steps.append((K, held))
            self._U.append(self._U[-1] + T @ self._ab)
        return self._steps[i]

    def U(self, i: int) -> np.ndarray:
        """The moments of 1 at age i h (built with the interval tables)."""
        if i > 0:
            self.step(i - 1)
        return self._U[i]

    def solver(self, i: int) -> np.ndarray:
        """G with gamma = [Y, V, z] G^T at age i h: P^-1 times the right-hand side's matrix."""
        if i not in self._G:
            t = i * self.h
            self._G[i] = np.linalg.solve(self.eq.matrix(t, self.a, self.b, self.U(i)), self._rhs(t))
        return self._G[i]

    def fits(self, i: int) -> bool:
        return i < self.MAX_ENTRIES

    _shared: dict[tuple, _Tables] = {}

    @classmethod
    def shared(cls, eq: EquationSet, a: float, b: float, quadrature, h: float) -> _Tables:
        """The tables for this set, plant, quadrature and step, built once per process.

        They are deterministic, so every estimator with the same key (every run of a Monte Carlo,
        every figure of accfb-sim) reuses them instead of rebuilding P^-1 age by age.
        """
        key = (eq.name, a, b, quadrature.name, h)
        if key not in cls._shared:
            if len(cls._shared) >= 4:
                cls._shared.clear()
            n = max(eq.n_y_moments, eq.n_v_moments)
            cls._shared[key] = cls(eq, a, b, quadrature.weights(h, n), h)
        return cls._shared[key]


class _Window:
    """Running moments over one window, with time counted from the window's start."""

    def __init__(self, t_start: float, z: np.ndarray, x_int_offset: np.ndarray, eq: EquationSet) -> None:
        self.t_start = t_start
        self.s = 0.0  # window time of the latest sample, s
        self.i = 0  # age in samples, while the grid is uniform
        self.z = z.copy()  # y - v at the latest sample
        n = max(eq.n_y_moments, eq.n_v_moments)
        self.n = n
        self.Y = np.zeros((z.size, n))  # int s^k y
        self.V = np.zeros((z.size, n))  # int s^k v
        self.U = np.zeros(n)  # int s^k 1, by the same quadrature as z
        self.x_int_offset = x_int_offset.copy()  # int x from t = 0 to the window's start, m*s
        self.eq = eq
        self._k1 = np.arange(1, n + 1)

    def advance_tabled(self, zzv: np.ndarray, v: np.ndarray, tables: _Tables) -> None:
        """Close one interval of the uniform grid; zzv = [z0, z1, v] per run."""
        K, held = tables.step(self.i)
        # einsum, not matmul: BLAS picks kernels by batch size, and a run must not depend on it
        self.Y += np.einsum("rk,kn->rn", zzv, K)
        self.V += v[:, None] * held
        self.i += 1
        self.s = self.i * tables.h
        self.U = tables.U(self.i)
        self.z = zzv[:, 1]

    def advance(self, s1: float, z1: np.ndarray, v: np.ndarray, weights) -> None:
        """Close the interval [s, s1] on which the held force v acted and z went to z1."""
        alpha, beta, gamma = weights
        s0, z0 = self.s, self.z
        T = shift(s0, self.n)
        # local moments of z: mu_j = alpha_j z0 + beta_j z1 + gamma_j v, then shifted to s0
        mu = z0[:, None] * alpha + z1[:, None] * beta + v[:, None] * gamma
        # exact on the held force: v (s1^(k+1) - s0^(k+1)) / (k+1)
        held = (s1**self._k1 - s0**self._k1) / self._k1
        self.Y += mu @ T.T + v[:, None] * held
        self.V += v[:, None] * held
        self.U = self.U + T @ (alpha + beta)
        self.s, self.z = s1, z1
        self.i = -1  # off the grid: no tables from now on

    def solve(self, a: float, b: float, tables: _Tables | None) -> np.ndarray:
        """gamma = P^-1 q for every run, shape (n_runs, n_unknowns). Eq. (11) for the paper's set."""
        if tables is not None and self.i >= 0 and tables.fits(self.i):
            feat = np.concatenate([self.Y, self.V, self.z[:, None]], axis=1)
            return np.einsum("rf,uf->ru", feat, tables.solver(self.i))
        eq = self.eq
        P = eq.matrix(self.s, a, b, self.U)
        q = eq.rhs(self.s, a, b, Moments(Y=self.Y, V=self.V, z=self.z))
        return np.linalg.solve(P, q.T).T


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

    Notes
    -----
    Call :meth:`update` once per sample, in time order. It returns ``None`` while no estimate
    exists: before eps, and with a single window for eps after each restart at t_max.
    """

    def __init__(self, a: float, b: float, config: EstimatorConfig | None = None, n_runs: int = 1):
        if not (np.isfinite(a) and np.isfinite(b)):
            raise ValueError(f"plant coefficients must be finite, got a={a}, b={b}")
        if b == 0:
            raise ValueError("b = -k/m is 0: without a spring, position is unobservable from acceleration")
        if n_runs < 1:
            raise ValueError(f"n_runs must be >= 1, got {n_runs}")
        self.a, self.b = float(a), float(b)
        self.config = config or EstimatorConfig()
        self.n_runs = n_runs
        eq = self.config.equations
        self._i = {name: eq.index(name) for name in ("x_int", "x", "xdot", "x0", "xdot0")}
        self._i_bias = eq.index("beta") if "beta" in eq.unknowns else None
        self._quad = make_quadrature(self.config.quadrature, a, b)
        self._windows: list[_Window | None] = [None] * self.config.windows
        self._run_x0: tuple[np.ndarray, np.ndarray] | None = None  # frozen when window 0 first ends
        self._last: Estimate | None = None
        self._t_prev: float | None = None
        self._z_prev: np.ndarray | None = None
        self._backfill: tuple | None = None  # a held second sample, to correct with the third
        self._history: tuple = (None, None, None)  # (z, v, h): the sample before the previous,
        # the force held from it to the previous one, and that interval's length
        self.dropped = np.zeros(n_runs, dtype=int)  # non-finite samples replaced, per run
        self._tables: _Tables | None = None
        self._uniform = True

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
        t = float(t)
        y, v = per_run(y, self.n_runs), per_run(v, self.n_runs)
        if not np.all(np.isfinite(v)):
            raise ValueError("the force v must be finite: only samples of y may be dropped")
        if self._t_prev is not None and not t > self._t_prev:
            raise ValueError(f"samples must come in increasing time: got t = {t} s after {self._t_prev} s")
        z = self._continuous_part(t, y, v)
        cfg = self.config
        tol = 1e-9 * max(cfg.t_max, 1.0)

        if self._t_prev is None:  # the first sample starts window 0
            self._windows[0] = _Window(t, z, np.zeros(self.n_runs), cfg.equations)
            self._t_prev, self._z_prev, self._t0 = t, z, t
            return None

        h = t - self._t_prev
        n = max(cfg.equations.n_y_moments, cfg.equations.n_v_moments)
        weights = self._quad.weights(h, n)
        if self._tables is None and self._uniform:
            self._tables = _Tables.shared(cfg.equations, self.a, self.b, self._quad, h)
        elif self._tables is not None and abs(h - self._tables.h) > 1e-9 * self._tables.h:
            self._uniform, self._tables = False, None  # an irregular interval: compute directly from now on
        zzv = np.stack([self._z_prev, z, v], axis=1)
        for w in self._windows:
            if w is None:
                continue
            if self._tables is not None and w.i >= 0 and self._tables.fits(w.i + 1):
                w.advance_tabled(zzv, v, self._tables)
            else:
                w.advance(t - w.t_start, z, v, weights)
        if self._backfill is not None and self._backfill[0] < t:  # the sample after the held one
            self._correct_second_sample(t, z, v)

        estimate = self._estimate(tol)
        self._last = estimate

        # restarts (the paper's time reset) and the staggered starts, after this sample's estimate
        for j, w in enumerate(self._windows):
            if w is not None and w.s >= cfg.t_max - tol:
                # The ending window, now t_max old, knows int x up to t best: carry its own value.
                ending = self._solution(w)
                if j == 0 and self._run_x0 is None:
                    self._run_x0 = (ending.x0.copy(), ending.xdot0.copy())
                self._windows[j] = self._start(t, z, ending)
            elif w is None and t - self._t0 >= j * cfg.t_max / cfg.windows - tol:
                self._windows[j] = self._start(t, z, estimate)
        self._history = (self._z_prev, v.copy(), h)  # for the next sample's prediction
        self._t_prev, self._z_prev = t, z
        return estimate

    def _start(self, t: float, z: np.ndarray, estimate: Estimate | None) -> _Window:
        offset = estimate.x_int if estimate is not None else np.zeros(self.n_runs)
        return _Window(t, z, offset, self.config.equations)

    def _estimate(self, tol: float) -> Estimate | None:
        cfg = self.config
        live = sorted(
            (w for w in self._windows if w is not None and w.s >= cfg.eps - tol), key=lambda w: w.s, reverse=True
        )
        if not live:
            return None
        old = self._solution(live[0])
        # the oldest supplies the estimate; near its end it fades into the next oldest
        weight = 1.0
        if len(live) > 1 and cfg.fade > 0:
            weight = min(1.0, max(0.0, (cfg.t_max - live[0].s) / cfg.fade))
        if weight == 1.0:
            return old
        new = self._solution(live[1])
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

    def _solution(self, w: _Window) -> Estimate:
        """The estimate of one window alone."""
        gamma = w.solve(self.a, self.b, self._tables)
        i = self._i
        wx0, wv0 = gamma[:, i["x0"]], gamma[:, i["xdot0"]]
        if self._run_x0 is not None:  # the first window has ended: its final estimate stands
            x0, v0 = self._run_x0
        elif w is self._windows[0]:  # the first window, still running
            x0, v0 = wx0, wv0
        else:  # a younger window while the first still runs: it never supplies x(0) (see _estimate)
            x0 = v0 = np.full(self.n_runs, np.nan)
        return Estimate(
            x_int=w.x_int_offset + gamma[:, i["x_int"]],
            x=gamma[:, i["x"]],
            xdot=gamma[:, i["xdot"]],
            x0=x0,
            xdot0=v0,
            window_x0=wx0,
            window_xdot0=wv0,
            window_start=w.t_start,
            bias=None if self._i_bias is None else gamma[:, self._i_bias],
        )

    def _continuous_part(self, t: float, y: np.ndarray, v: np.ndarray) -> np.ndarray:
        """z = y - v, with dropped (non-finite) samples predicted through the plant model.

        With an estimate, its state is propagated over the interval. Before the first estimate,
        the state at the previous sample is reconstructed from the two previous values of z
        (exact for the model, like the exact-zoh quadrature) and propagated; after a single
        previous sample, z is held.
        """
        z = y - v
        bad = self._bad_now = ~np.isfinite(z)
        if bad.any():
            if self._z_prev is None:
                raise ValueError("the first sample of a run must be finite: nothing to hold or predict from")
            self.dropped += bad
            z = z.copy()
            z[bad] = self._predict(t, v)[bad]
            if self._last is None and self._history[0] is None:  # the second sample: held for now
                self._backfill = (t, bad.copy(), z.copy(), v.copy(), t - self._t_prev)
        return z

    def _correct_second_sample(self, t: float, z: np.ndarray, v: np.ndarray) -> None:
        """The second sample of a run was held; with the third, find it exactly and mend the moments.

        From z at the first and third samples and the two held forces, the model gives the state
        at the first sample, hence the true z at the second. Its share in window 0's moments is
        linear (right end of the first interval, left end of the second), so the difference is
        added once.
        """
        _, bad, z1_held, v01, h1 = self._backfill
        self._backfill = None
        fix = bad & ~self._bad_now  # the third sample itself must have been read
        z0, _, _ = self._history
        if z0 is None or not fix.any():
            return
        a, b = self.a, self.b
        C = np.array([b, a])
        Phi1, Gamma1 = zoh_step(a, b, h1)
        h2 = t - self._t_prev
        Phi2, Gamma2 = zoh_step(a, b, h2)
        # z2 = C (Phi2 (Phi1 X0 + Gamma1 v01) + Gamma2 v12), with z0 = C X0
        X0 = _state_from_two(C, Phi2 @ Phi1, z0, z - (C @ Phi2 @ Gamma1) * v01 - (C @ Gamma2) * v)
        z1 = np.einsum("j,jr->r", C @ Phi1, X0) + (C @ Gamma1) * v01
        delta = np.where(fix, z1 - z1_held, 0.0)
        t1 = self._t_prev
        for w in self._windows:
            if w is None:
                continue
            n = w.n
            _, beta1, _ = self._quad.weights(h1, n)
            alpha2, _, _ = self._quad.weights(h2, n)
            if w.t_start < t1:  # z1 closed its first interval and opened its second
                share = shift(t1 - h1 - w.t_start, n) @ beta1 + shift(t1 - w.t_start, n) @ alpha2
            else:  # a window that started at the held sample: z1 opened its first interval
                share = shift(0.0, n) @ alpha2
            w.Y += delta[:, None] * share  # the weight of z1 in each moment
        self._z_prev = np.where(fix, z1, self._z_prev)  # so that later predictions start from it

    def _predict(self, t: float, v: np.ndarray) -> np.ndarray:
        a, b = self.a, self.b
        h = t - self._t_prev
        Phi, Gamma = zoh_step(a, b, h)
        last = self._last
        if last is not None:
            X = np.stack([last.x, last.xdot])  # the latest estimate, at t_prev
            offset = last.bias if last.bias is not None else 0.0
        else:
            z2, v2, h2 = self._history
            if z2 is None:
                return self._z_prev  # one sample so far: hold
            C = np.array([b, a])
            Phi2, Gamma2 = zoh_step(a, b, h2)
            # the state at t_prev - h2 from z there and at t_prev, then at t_prev
            X2 = _state_from_two(C, Phi2, z2, self._z_prev - (C @ Gamma2) * v2)
            X = np.einsum("ij,jr->ir", Phi2, X2) + Gamma2[:, None] * v2
            offset = 0.0
        X = np.einsum("ij,jr->ir", Phi, X) + Gamma[:, None] * v
        return b * X[0] + a * X[1] + offset


def _state_from_two(C: np.ndarray, Phi: np.ndarray, z_a: np.ndarray, z_b_free: np.ndarray) -> np.ndarray:
    """[x, xdot] at sample a, shape (2, n_runs), from z_a = C X and z_b_free = C Phi X.

    ``z_b_free`` is z at a later sample less the held forces' share, and Phi propagates the state
    from a to b. einsum keeps each run's arithmetic independent of the batch size (see
    _Window.advance_tabled).
    """
    return np.einsum("ij,jr->ir", np.linalg.inv(np.array([C, C @ Phi])), np.stack([z_a, z_b_free]))
