r"""Algebraic identification of m, c, k (and an accelerometer bias) from the estimator's own samples.

Fliess & Sira-Ramirez, "An algebraic framework for linear identification", ESAIM COCV 9 (2003);
for a mass-spring-damper, Becedas, Mamani, Feliu & Sira-Ramirez (WCECS 2007).

**The equation.** Integrate m xddot + c xdot + k x = u once over a window that starts at t0, with
time s counted from t0, and write xdot, x, int x through the measured y = xddot (I1 = int y,
I2 = int int y, I3 = int int int y, U1 = int u, all from the window's start):

.. math::
    m I_1 + c I_2 + k I_3 + \alpha s + \beta s^2/2 = U_1,
    \qquad \alpha = c \dot x(t_0) + k x(t_0), \quad \beta = k \dot x(t_0).                 (ID-1)

One linear equation per sample in theta = [m, c, k, alpha, beta]; y appears only inside
integrals and the known force fixes the scale. With a constant accelerometer bias b_a
(y = xddot + b_a) the same equation holds with alpha' = alpha - m b_a, beta' = beta - c b_a and
one more regressor s^3/6 with coefficient gamma' = -k b_a.                                  (ID-2)

m, c, k and gamma' are the same in every window (they are *shared*); alpha, beta belong to one
window (*nuisance* unknowns).

**Exact regressors under a zero-order hold.** The force u_(k-1) is held over [t_(k-1), t_k] and
the sample y_k read at t_k was taken under it (the pairing of docs/equations.md, section 6).
y jumps by Delta u / m at every switch, and m is unknown, so y itself cannot be interpolated
across an interval. z = y - u/m can: it equals -(c xdot + k x)/m, continuous. Its sampled values
are z_a = y_a - u_(a-1)/m and z_b = y_b - u_(b-1)/m at two consecutive read samples a, b, and
y = z + u/m in between. With the local kernels K_n(sigma) = (H - sigma)^n / n! (n = 0, 1, 2) over
the H = t_b - t_a between them and the linear interpolant of z (weights w_n0, w_n1 on z_a, z_b),
every increment of I_(n+1) splits into a part from the samples and a part from the forces
divided by m:

.. math::
    \int_0^H K_n y = w_{n0} y_a + w_{n1} y_b
        + \frac{1}{m}\Big(\int_0^H K_n u - w_{n0} u_{a-1} - w_{n1} u_{b-1}\Big).        (ID-3)

The force integral is exact for the held forces, however many intervals lie between a and b.
So I_n = S_n + J_n / m, where S_n (samples) and J_n (forces) follow the same exact recursion
I(s + H) = E(H) I(s) + increment. Substituted into (ID-1):

.. math::
    m S_1 + c S_2 + k S_3 + \alpha s + \beta s^2/2
        = (U_1 - J_1) - \rho_c J_2 - \rho_k J_3, \qquad \rho_c = c/m, \ \rho_k = k/m.    (ID-4)

With rho fixed, (ID-4) is linear in theta, and its normal equations are linear in
[1, -rho_c, -rho_k]: the code accumulates N = Sum phi phi^T and G = Sum phi R^T with
R = [U_1 - J_1, J_2, J_3], O(1) per sample. The solution is the root of

.. math::
    F(\theta) = N \theta - G\,[1, -\rho_c, -\rho_k]^T = 0, \qquad
    \rho = (\theta_c, \theta_k)/\theta_m,                                                  (ID-7)

(with the kink columns of (ID-6) when samples drop), found by one solve at the previous
solution's rho, then Newton's steps (3) with
J = dF/dtheta = N - (dG/drho)(drho/dtheta), a rank-2 change of N inverted by Woodbury's formula.
The J terms are O(h) corrections while the force is smooth, and the plain fixed point on rho
would do (each step gains a factor of order h max|Delta u| / |signal|); in the closed loop under
noise the force jumps by up to 1e3 N at every sample early on, the terms of a gap no longer
telescope, and that fixed point wandered (noise-free, 1 % drops: 7 runs of 100 off by more than
1e-3 at 0.5 s, up to 1.6e5 relative; with Newton, at most 2.5e-6). Noise-free, the only error left
is the trapezoid's on the smooth z, O(h^2). A
higher-order rule through samples on both sides of t_(k-1) does worse: z is continuous but its
slope jumps by -(c/m) Delta u/m at every sample, so a quadratic through three samples straddles a
kink (measured: errors up to 4e-4 instead of 4e-6 on the plants of the tests).

**Dropped samples.** A non-finite y is a dropped read. It adds no equation, and the next read
sample b is joined to the last read one a by (ID-3) over the whole gap H, the forces integrated
exactly. The chord of z over the gap misses the kinks of z at the dropped samples: at each
switch du_i of the force at a dropped sample t_i (r_i = t_b - t_i before the gap's end), z'
jumps by -(c/m) du_i/m, so z = (smooth) - (rho_c/m) Sum_i du_i (t - t_i)_+ + O(du (t - t_i)^2)
in the gap, and the chord's error in the increment of I_(n+1) is

.. math::
    -\frac{\rho_c}{m} K_n, \qquad K_n = \sum_i \Delta u_i\,
        \frac{r_i^{n+2} - r_i H^{n+1}}{(n+2)!},  \quad n = 0, 1, 2.                    (ID-6)

K = [K_0, K_1, K_2] is carried on like S and J (the same E(H)): I_(n+1) = S_n + (J_n - rho_c
K_n)/m, so m I_1 + c I_2 + k I_3 gains -(rho_c K_0 + rho_c^2 K_1 + rho_c rho_k K_2), and K
enters (ID-4) as three more right-hand side columns with the weights rho_c, rho_c^2,
rho_c rho_k in the same solve (ID-7) (zero where no gap crossed a switch: the same bits).
The moments Q_j = Sum_i du_i r_i^j / j! (j <= 4) of the pending gap give K at its end in O(1)
per sample. What is left is the chord's error on the
smooth part and the quadratic term of the kinks, O(H^3 z'') per gap (both model-dependent). A
force that switches at every sample (the closed loop feeds the noise back) makes the kinks the
chord's largest error: noise-free, white-noise force, 5 % drops, 2 s, the worst relative error
of m, c, k from 1 s falls from 3.1e-4 to 5.4e-7 on the slider (2.5e-7 without drops) and from
1.5e-2 to 9.0e-5 on a heavy overdamped plant (2.4e-6) (tests). A window restarts at its first
read sample from its scheduled age on, so each run has its own window start.

**Windows.** Each window restarts every ``IdentifierConfig.window`` seconds of its own time. A
window that ends is reduced to the information on the shared unknowns alone (the Schur
complement that eliminates its nuisance unknowns, the map M = [I, -B C^-1] on its normal
equations) and added to a running total, discounted by ``memory`` at each later window end (1:
keep all; < 1: forget, to track a slowly changing plant). The estimate at any sample combines
that total with the current window (from ``min_age`` on), so it never restarts from nothing:
in particular the bias, a shared unknown, keeps the information of the ended windows.

These windows keep their own clock, not the state estimators' driver (:class:`~.schedule.Schedule`):
that driver's decisions are the same for every run (a slot's start is shared), while a window here
can only start at a read sample, so a run whose sample at the restart is dropped starts its window
later, and its later windows keep that run's own time. Nothing is handed over either: an ended
window's information is summed, not cross-faded. (Driven by a one-window Schedule, measured: the
same bits without drops; with drops at 5 %, 2 of 20 runs, after a deferred restart, restart on the
shared clock, one sample before their own, moving m, c, k by up to 2e-5 relative.)

**The error of the estimate, from the noise.** White noise n_j of variance sigma^2 on the
samples enters the regressors through W = (the sample part of I1, I2, I3 of the noise), a linear
recursion of the noise (the same as S's). To first order the residual of (ID-4) at a sample is
-[m, c, k] . W there, and the least-squares error is

.. math::
    \hat\theta - \theta = -J^{-1} D, \quad D = \sum_k \varphi_k\, [m, c, k] \cdot W_k,
    \quad \operatorname{Cov}(\hat\theta) = \sigma^2 J^{-1} \Big(\sum_{i,i'} \theta_i \theta_{i'}
    P^{(ii')}\Big) J^{-T},                                                                  (ID-5)

with P^(ii') = Cov(D^(i), D^(i')) / sigma^2 and D^(i) = Sum_k phi_k W_(i,k), and J of (ID-7) at the
solution: rho moves with theta (N^-1 alone, as before, left the errors at 11-18 of their standard
errors with drops under a jumping force; the test's 300 N white force, 2 % drops). The residuals of
integrated equations are strongly correlated (W is a random walk and its integrals), so the usual
"residual sum of squares over the degrees of freedom" underestimates the error by an order of
magnitude. P is propagated exactly instead, O(1) per sample: the rows of the normal equations are
kept and folded in every ``_COV_ROWS`` rows through their moments (:meth:`Identifier._fold`), with
W_j = E(t_j - t_0) W_0 + the new noise, each sample's unit noise entering the three integrals as
g = [H, H^2/2, H^3/6]. The window's P is reduced by the same M as its normal equations, and windows
add up (their noises are independent; discounted by ``memory`` squared).

sigma is estimated from the samples themselves (:meth:`Identifier._noise_sample`): the 4th
divided difference of y over five consecutive read samples, regressed on that of the held force
(the unknown 1/m) and on the force switches' shares in the jumps of the first two derivatives of
z (-c/m^2 and (c^2/m - k)/m^2 times the switch), leaves the noise's and h^4 times the 4th
derivative of z (1e-10 m/s^2 noise-free). Noise-free data thus give sigma = 0 and are trusted as
exact. An unmodelled disturbance (a bias the set does not estimate, a nonlinearity) is not in
sigma: the figures are the noise's share of the error.

**Trust.** Two figures come with every estimate:

* ``condition``: the condition number of the reduced information on the shared unknowns, after
  scaling it to unit diagonal. Infinite when the data say nothing about one direction (a plant
  at rest under a constant force).
* ``rel_std``: the largest standard error (ID-5), relative to the parameter: m and k relative to
  themselves, c relative to the critical damping 2 sqrt(m k) (so that a lightly damped plant is
  not refused for its small c). Checked against the spread of the estimates over seeds in the
  tests.

``excited`` is True where every estimate is finite, m > 0 and k > 0, ``condition`` is below
``max_condition`` and ``rel_std`` below ``max_rel_std``.

Everything is vectorised over independent runs: y, u and every output have shape (n_runs,).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .config import check_flag, is_number
from .estimator import per_run
from .products import einsum  # np.einsum without its Python dispatch: the same bits (numerics/products.py)
from .samples import FIRST_SAMPLE, check_force, check_time
from .statespace import zoh

_N_PLANT = 3  # m, c, k
_N_NUISANCE = 2  # alpha, beta of each window
_MIN_DIFFERENCES = 8  # divided differences before sigma is estimated
# the pairs (i, i') of noise kernels, i <= i', for which P^(ii') is kept (P^(i'i) is its transpose)
_PAIR_I = np.array([0, 0, 0, 1, 1, 2])
_PAIR_J = np.array([0, 1, 2, 1, 2, 2])
_PAIR_WEIGHT = np.array([0.5, 1.0, 1.0, 0.5, 1.0, 0.5])
_COV_ROWS = 16  # read samples per row of the error's recursion (ID-5): 8 costs more per sample, 32 more at 200 runs
_FACTORIAL = (1.0, 1.0, 2.0, 6.0, 24.0)
_NOISE_STRIDE = 5  # samples between the divided differences of the noise level (they do not overlap; = 5, the ring)
_TAYLOR_TERMS = 24  # terms of the step response's series in NoiseLevel (model known): (1/2)^25 / 25! < 1e-23


@dataclass(frozen=True)
class IdentifierConfig:
    """Tunables of :class:`Identifier`.

    Parameters
    ----------
    window : float
        Length in s of each identification window (it restarts at this age). At 25 dB on the
        10 s periodic run (with the earlier trust rule), the state error with the identified model
        was 5.6, 2.3, 1.8, 1.9 and 6.2 times that with the true model for windows of 1, 2, 3, 4 and
        10 s: short windows spend their information on their own alpha, beta; long ones let the
        integrated noise grow.
    memory : float
        Weight in (0, 1] kept by the information of an ended window at each later window end.
    min_age : float
        A window younger than this (s) adds nothing to the estimate. The default, 0.04 s, lets a
        noise-free identification be trusted before the state estimator's first estimate at
        eps = 0.05 s (with 0.1 s, the integral-bias set fed a 10-20 % wrong prior for 0.05-0.1 s
        threw the closed loop to 3e5 m).
    bias : bool
        Identify a constant accelerometer bias as well (ID-2).
    max_condition : float
        ``excited`` needs the scaled reduced information's condition number below this.
    max_rel_std : float
        ``excited`` needs the relative standard error (ID-5) below this. (ID-5) is a first-order
        figure: with errors of 10-20 % the estimates have heavier tails than it says (at 0.2, 0.3 %
        of the trusted solves of the tests' plants at sigma = 0.1 m/s^2 were off by more than 5 of
        their standard errors; at 0.1, none but one damping of the lightly damped plant, 0.6 % of its
        critical damping).
    iterations : int
        Newton's steps on (ID-7) per solve, after one solve at the previous solution's rho.

    Examples
    --------
    >>> from accfb_mujoco import IdentifierConfig
    >>> cfg = IdentifierConfig(bias=True)
    >>> cfg.window, cfg.bias, cfg.n_shared  # m, c, k and the bias term
    (3.0, True, 4)
    """

    window: float = 3.0
    memory: float = 1.0
    min_age: float = 0.04
    bias: bool = False
    max_condition: float = 1e8
    max_rel_std: float = 0.1
    iterations: int = 3

    def __post_init__(self) -> None:
        if not (is_number(self.window) and self.window > 0):
            raise ValueError(f"the identification window must be a finite time > 0 s, got {self.window!r}")
        if not (is_number(self.memory) and 0 < self.memory <= 1):
            raise ValueError(f"memory must be in (0, 1], got {self.memory!r}")
        if not (is_number(self.min_age) and 0 < self.min_age < self.window):
            raise ValueError(f"min_age must be a time in (0, window = {self.window} s), got {self.min_age!r}")
        check_flag("bias", self.bias)
        if not (is_number(self.max_condition) and is_number(self.max_rel_std)):
            raise ValueError("max_condition and max_rel_std must be finite numbers")
        if not (self.max_condition > 1 and self.max_rel_std > 0):
            raise ValueError("max_condition must exceed 1 and max_rel_std must be > 0")
        if not (isinstance(self.iterations, int) and not isinstance(self.iterations, bool) and self.iterations >= 1):
            raise ValueError(f"iterations must be a whole number >= 1, got {self.iterations}")

    @property
    def n_shared(self) -> int:
        """Unknowns shared by every window: m, c, k (and gamma' = -k b_a with ``bias``)."""
        return _N_PLANT + (1 if self.bias else 0)


@dataclass(frozen=True)
class Identification:
    """The identifier's output at one sample; arrays of shape (n_runs,).

    Attributes
    ----------
    mass, damping, stiffness : m in kg, c in N*s/m, k in N/m (NaN before any estimate).
    x0, xdot0 : the current window's state at ``window_start``, in m and m/s (NaN while the
        window is younger than ``min_age``).
    bias : accelerometer bias in m/s^2 for the bias variant, else None.
    window_start : time in s at which each run's current window began.
    condition : condition number of the scaled reduced information on the shared unknowns.
    rel_std : largest relative standard error from the noise (ID-5).
    excited : bool, the estimate is trusted.
    covariance : (n_runs, 3, 3), the covariance of (m, c, k) from the noise (ID-5), SI units squared.
    bias_std : standard error of ``bias`` in m/s^2 (bias variant), else None.
    noise_std : the samples' noise sigma in m/s^2, as estimated (NaN until enough samples).

    Examples
    --------
    Two runs of a forced slider (m = 1 kg, c = 2 N*s/m, k = 4 N/m) at 1 kHz for 2 s:

    >>> import numpy as np
    >>> from accfb_mujoco import from_mechanical, identify
    >>> sys = from_mechanical([[1.0]], [[2.0]], [[4.0]], [1.0], [[1.0]])
    >>> t = np.arange(2001) * 1e-3
    >>> u = np.stack([np.sin(3.0 * t), np.cos(5.0 * t)])  # (2, 2001), held from t_k to t_(k+1)
    >>> Phi, Gamma = sys.zoh(1e-3)
    >>> x, acc = np.zeros((2, 2)), np.empty((2, t.size))
    >>> for k in range(t.size):
    ...     acc[:, k] = x @ sys.C[0] + sys.Dy[0] * (u[:, k - 1] if k else 0.0)
    ...     x = x @ Phi.T + np.outer(u[:, k], Gamma)
    >>> found = identify(t, acc, u)
    >>> found.mass.shape, found.covariance.shape
    ((2,), (2, 3, 3))
    >>> np.round(found.stiffness, 5), bool(found.excited.all())
    (array([4., 4.]), True)
    """

    mass: np.ndarray
    damping: np.ndarray
    stiffness: np.ndarray
    x0: np.ndarray
    xdot0: np.ndarray
    bias: np.ndarray | None
    window_start: np.ndarray
    condition: np.ndarray
    rel_std: np.ndarray
    excited: np.ndarray
    covariance: np.ndarray
    bias_std: np.ndarray | None
    noise_std: np.ndarray

    @property
    def mass_std(self) -> np.ndarray:
        """The standard error of ``mass`` in kg, from the noise (ID-5)."""
        return np.sqrt(np.clip(self.covariance[..., 0, 0], 0, None))

    @property
    def damping_std(self) -> np.ndarray:
        """The standard error of ``damping`` in N*s/m, from the noise (ID-5)."""
        return np.sqrt(np.clip(self.covariance[..., 1, 1], 0, None))

    @property
    def stiffness_std(self) -> np.ndarray:
        """The standard error of ``stiffness`` in N/m, from the noise (ID-5)."""
        return np.sqrt(np.clip(self.covariance[..., 2, 2], 0, None))


def _integral_weights(H) -> tuple[np.ndarray, np.ndarray]:
    """(w0, w1), each (3,) or (n_runs, 3): int_0^H (H - sigma)^n / n! f(sigma), n = 0, 1, 2, f linear from f(0), f(H).

    H is one interval for every run, or one per run; the arithmetic is the same either way.
    """
    H2 = H * H
    if np.ndim(H) == 0:
        return np.array([H / 2, H2 / 3, H2 * H / 8]), np.array([H / 2, H2 / 6, H2 * H / 24])
    w0, w1 = np.empty((H.size, 3)), np.empty((H.size, 3))
    w0[:, 0] = w1[:, 0] = H / 2
    w0[:, 1], w1[:, 1] = H2 / 3, H2 / 6
    w0[:, 2], w1[:, 2] = H2 * H / 8, H2 * H / 24
    return w0, w1


@lru_cache(maxsize=64)
def _interval_weights(h: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_integral_weights` of one interval h shared by every run, cached (read only)."""
    return _integral_weights(h)


@lru_cache(maxsize=64)
def _held_weights(h: float) -> np.ndarray:
    """int_0^h (h - sigma)^n / n! d sigma for n = 0, 1, 2: a force held over h in I1, I2, I3."""
    return np.array([h, h * h / 2, h**3 / 6])


@lru_cache(maxsize=64)
def _interval_lists(h: float) -> tuple[list, list]:
    """:func:`_interval_weights` as lists of floats (one run's :meth:`Identifier._advance_one`), cached."""
    return tuple(v.tolist() for v in _interval_weights(h))


@lru_cache(maxsize=64)
def _held_lists(h: float) -> list:
    """:func:`_held_weights` as a list of floats, cached."""
    return _held_weights(h).tolist()


@lru_cache(maxsize=64)
def _difference_weights(T: tuple[float, ...]) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
    """The 4th divided difference over five sample times T (s, about the middle one; read only), cached.

    Its weights w, the factor that gives its noise unit variance, and its weights on the jumps of the
    first two derivatives at the interior samples 1, 2, 3 (see :meth:`Identifier._noise_sample`).
    """
    T = np.array(T)
    w = 1.0 / np.prod(T[:, None] - T[None, :] + np.eye(5), axis=1)  # the divided difference's weights
    norm = 1.0 / np.sqrt(w @ w)  # each row's noise then has variance sigma^2
    after = np.clip(T[:, None] - T[None, 1:4], 0.0, None)  # (t_i - t_j)_+ at the switches j = 1, 2, 3
    return w, norm, w @ after, w @ (after * after / 2)


def _pair_sum(weights: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Sum over the pairs q of weights[r, q] P[r, a, b, q], term by term (the same bits for any batch size)."""
    out = weights[:, 0, None, None] * P[..., 0]
    for q in range(1, P.shape[-1]):
        out = out + weights[:, q, None, None] * P[..., q]
    return out


def _propagate_last(K: np.ndarray, H: np.ndarray) -> np.ndarray:
    """K E(H)^T: E(H) applied along the last axis of K (n_runs, ..., 3), H per run."""
    H = H.reshape((-1,) + (1,) * (K.ndim - 2))
    out = K.copy()  # in place on the copy: K_2 + H K_1 + H^2/2 K_0 summed in that order, fewer calls
    out[..., 1:] += H[..., None] * K[..., :2]
    out[..., 2] += (H * H / 2) * K[..., 0]
    return out


def _propagate(integrals: np.ndarray, H) -> np.ndarray:
    """E(H) I for I = [I1, I2, I3] along axis 1 (n_runs, 3, ...): carried over H s (per run, or shared)."""
    if np.ndim(H) and integrals.ndim > 2:
        H = H.reshape((-1,) + (1,) * (integrals.ndim - 2))
    out = integrals.copy()  # in place on the copy: I_3 + H I_2 + H^2/2 I_1 summed in that order, fewer calls
    out[:, 1:] += (H[:, None] if np.ndim(H) else H) * integrals[:, :2]
    out[:, 2] += (H * H / 2) * integrals[:, 0]
    return out


def _propagate_moments(Q: np.ndarray, h: float) -> np.ndarray:
    """Q_j = Sum_i du_i (t - t_i)^j / j!, j = 0..4 (n_runs, 5), carried over h s: Q_j += Sum_(l<j) h^(j-l)/(j-l)! Q_l"""
    out = Q.copy()
    step = 1.0
    for d in range(1, 5):  # h^d / d!
        step = step * h / d
        out[:, d:] += step * Q[:, : 5 - d]
    return out


def _kink_terms(Q: np.ndarray, H) -> np.ndarray:
    """(n_runs, 3): (ID-6)'s K_n = Sum_i du_i (r_i^(n+2) - r_i H^(n+1)) / (n+2)!, n = 0, 1, 2, in a gap of H s.

    Q are the moments of the gap's switches du_i at r_i s before its end (:func:`_propagate_moments`).
    """
    out = np.empty((Q.shape[0], 3))
    power = np.broadcast_to(np.asarray(H, dtype=float), Q.shape[:1])  # H^(n+1)
    for n in range(3):
        out[:, n] = Q[:, n + 2] - Q[:, 1] * (power / _FACTORIAL[n + 2])
        power = power * H
    return out


def _right_hand_side(G: np.ndarray, GK: np.ndarray, rho: np.ndarray) -> np.ndarray:
    """(ID-4)'s right-hand side of the normal equations at rho = (c/m, k/m): G [1, -rho_c, -rho_k] + GK (ID-6).

    The kink part is + 0.0 where no gap crossed a force switch: the same bits as without it.
    """
    weights = np.concatenate([np.ones((rho.shape[0], 1)), -rho], axis=1)
    return einsum("rij,rj->ri", G, weights) + einsum("rij,rj->ri", GK, _kink_weights(rho))


def _newton(Ninv: np.ndarray, N: np.ndarray, G: np.ndarray, GK: np.ndarray, theta: np.ndarray):
    """(step, J^-1): Newton's step on F(theta) = N theta - g(rho(theta)), rho = (theta_1, theta_2)/theta_0 (ID-7).

    J = dF/dtheta = N - A B^T, A = dg/drho (ns, 2), B = (drho/dtheta)^T (ns, 2); by Woodbury,
    J^-1 = N^-1 + N^-1 A S^-1 B^T N^-1 with S = I - B^T N^-1 A, 2 x 2 (N^-1 as :class:`_SpdInverse` has it).
    """
    n, ns = theta.shape
    t0 = theta[:, 0]
    rc, rk = theta[:, 1] / t0, theta[:, 2] / t0
    F = einsum("rij,rj->ri", N, theta) - _right_hand_side(G, GK, np.stack([rc, rk], axis=1))
    A = np.empty((n, ns, 2))
    A[:, :, 0] = -G[:, :, 1] + GK[:, :, 0] + 2 * rc[:, None] * GK[:, :, 1] + rk[:, None] * GK[:, :, 2]
    A[:, :, 1] = -G[:, :, 2] + rc[:, None] * GK[:, :, 2]
    B = np.zeros((n, ns, 2))
    B[:, 0, 0], B[:, 1, 0] = -rc / t0, 1.0 / t0
    B[:, 0, 1], B[:, 2, 1] = -rk / t0, 1.0 / t0
    NA = einsum("rij,rjk->rik", Ninv, A)
    BN = einsum("rji,rjk->rik", B, Ninv)  # B^T N^-1
    S = np.eye(2) - einsum("rji,rjk->rik", B, NA)
    det = S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] * S[:, 1, 0]
    Sinv = (
        np.stack([np.stack([S[:, 1, 1], -S[:, 0, 1]], 1), np.stack([-S[:, 1, 0], S[:, 0, 0]], 1)], 1)
        / det[:, None, None]
    )
    Jinv = Ninv + einsum("rij,rjk,rkl->ril", NA, Sinv, BN)
    return einsum("rij,rj->ri", Jinv, F), Jinv


def _kink_weights(rho: np.ndarray) -> np.ndarray:
    """(n_runs, 3): the weights [rho_c, rho_c^2, rho_c rho_k] of the kink columns K_0, K_1, K_2 in (ID-6)."""
    rc, rk = rho[:, 0], rho[:, 1]
    return np.stack([rc, rc * rc, rc * rk], axis=1)


class _Window:
    """One identification window per run: regressor integrals, normal equations, noise propagation."""

    def __init__(self, n_runs: int, p: int) -> None:
        self.t_start = np.zeros(n_runs)
        # the sample parts of I1, I2, I3 (SJ[..., 0]) and the force parts (SJ[..., 1], divided by m in the
        # true I), at each run's last read sample
        self.SJ = np.zeros((n_runs, 3, 2))
        self.U1 = np.zeros(n_runs)  # int u, exact under the hold, up to the latest sample
        self.NG = np.zeros((n_runs, p, p + 3))  # [Sum phi phi^T | Sum phi R^T], one array: one update per sample
        self.count = np.zeros(n_runs)  # equations (read samples after the start)
        # (ID-6): the kinks of z at dropped samples, K_n in I1, I2, I3 at the last read sample, and Sum phi K^T
        # (zero while no run of the window has joined a gap over a force switch)
        self.KS = np.zeros((n_runs, 3))
        self.NK = np.zeros((n_runs, p, 3))
        self.kinked = False
        # (ID-5), for unit noise variance (Identifier._cov_row): Cov(W) at the latest row, Cov(D^(i)_a, W_j)
        # as K[r, a, i, j], and P^(ii') as P[r, a, b, pair]; the rows since then and the time of the latest
        self.SWW = np.zeros((n_runs, 3, 3))
        self.K = np.zeros((n_runs, p, 3, 3))
        self.P = np.zeros((n_runs, p, p, 6))  # the pairs _PAIR_I, _PAIR_J
        self.pending = np.zeros(n_runs, dtype=np.int64)  # rows read since the latest fold
        self.t_row = np.zeros(n_runs)  # time of the latest fold (W_0 there)
        self.rows = np.zeros((n_runs, _COV_ROWS, p))  # the rows since: phi, time, interval before it
        self.row_t = np.zeros((n_runs, _COV_ROWS))
        self.row_h = np.zeros((n_runs, _COV_ROWS))
        self.aligned = True  # every run has as many rows pending (none has dropped a sample)

    def restart(self, mask: np.ndarray, t: float) -> None:
        """Start a new window at t in the runs of ``mask`` (their sample at t was read)."""
        for name in ("SJ", "U1", "NG", "count", "KS", "NK", "SWW", "K", "P", "pending", "rows"):
            arr = getattr(self, name)
            arr[mask] = 0.0
        self.t_start[mask] = t
        self.t_row[mask] = t
        self.aligned = bool(np.all(self.pending == self.pending[0]))
        self.kinked = bool(np.any(self.KS != 0.0))

    @property
    def N(self) -> np.ndarray:
        return self.NG[:, :, :-3]

    @property
    def G(self) -> np.ndarray:
        return self.NG[:, :, -3:]


class _SpdInverse:
    """The inverse of symmetric matrices M (n_runs, p, p), computed after scaling M to unit diagonal.

    ``condition`` is the condition number of the scaled matrix; directions whose eigenvalue is not
    positive give NaN rather than an exception.
    """

    def __init__(self, M: np.ndarray) -> None:
        d = np.sqrt(np.clip(einsum("rii->ri", M), 0.0, None))
        self.d = d = np.where(d > 0, d, 1.0)
        lam, V = np.linalg.eigh(M / (d[:, :, None] * d[:, None, :]))
        with np.errstate(divide="ignore", invalid="ignore"):
            self.condition = np.where(lam[:, 0] > 0, lam[:, -1] / lam[:, 0], np.inf)
            inv_lam = np.where(lam > lam[:, -1:] * 1e-15, 1.0 / lam, np.nan)
        scaled = einsum("rij,rj,rkj->rik", V, inv_lam, V)
        self.inverse = scaled / (d[:, :, None] * d[:, None, :])

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        return einsum("rij,rj->ri", self.inverse, rhs)


class NoiseLevel:
    """The samples' white-noise level sigma, from the samples themselves (one estimator, for the
    identifier and for the state estimates' standard deviations, :func:`~.api.estimate`).

    Every 5 samples, the 4th divided difference of the last five read samples of y is regressed on
    those of the held force (the 1/m part) and of its switches (the jumps of z' and z''); what is
    left is the noise's (:meth:`take`), and :meth:`variance` its variance, unbiased for white noise.
    O(1) per sample, on ``n_runs`` runs at once.

    ``model``: the plant known (a :class:`~.statespace.LinearSystem`, read by its accelerometer
    ``output``), as the state estimator knows it: the held force's whole share in the differences
    (its direct term and the exact step response of each switch) is subtracted instead of
    regressed, and what is left is the noise's. Needed in a closed loop that answers the noise
    hard: the force held after a sample is computed from that sample, so a regression on the
    force's switches takes part of the noise for the force's (chain2 at 0.05 m/s^2: the regression
    on the 1st-derivative jumps alone left 0.71 sigma in the differences after the first estimate;
    the known model 1.00). Without a model (the identifier, which does not know the plant) the
    regression is unbiased only while the force's own variation anchors its coefficients (the
    slider's step response does).
    """

    def __init__(self, n_runs: int, model=None, output: int = 0) -> None:
        n = self.n_runs = n_runs
        self._model = None
        if model is not None:  # (A, B, C row, D) of the read accelerometer; the step responses per time tuple
            A, B = np.asarray(model.A, float), np.asarray(model.B, float)
            self._model = (A, B, model.C[output], model.Dy[output])
            self._responses: dict[tuple, np.ndarray] = {}
            # C A^m B / (m + 1)!, m < _TAYLOR_TERMS: the step response's series, for short spans
            self._series, term = [], B.copy()
            for m in range(_TAYLOR_TERMS):
                self._series.append(float(model.C[output] @ term) / math.factorial(m + 1))
                term = A @ term
            self._reach = float(np.abs(A).sum(axis=0).max())  # ||A||_1: the series' reach is ||A|| tau <= 1/2
        # the noise level, from divided differences of y regressed on those of the held force
        # the last five y and held u (NaN: dropped) and sample times (the read ones of a run on a streak); a
        # ring written at sample % 5, in time order whenever it is used (every _NOISE_STRIDE = 5 samples)
        self._buf = (np.zeros((n, 5)), np.zeros((n, 5)))
        self._streak = np.zeros(n, dtype=np.int64)  # consecutive read samples up to now (with _streak_all)
        self._streak_all = 0  # samples read by every run since _streak was last brought up to date
        self._times = np.full(5, np.nan)
        self._samples = 0
        self._Z = np.zeros((n, 4, 4))  # Sum x x^T of the rows of NoiseLevel.take
        self._nz = np.zeros(n)

    def take(self, t: float, y: np.ndarray, u: np.ndarray, read: np.ndarray, everywhere: bool) -> None:
        """Add the 4th divided difference of the last five read samples to the noise's regression.

        z = y - u/m is smooth between samples, but its first derivatives jump at every force switch
        by constants times the switch (-c/m^2, (c^2/m - k)/m^2). The divided difference of y is
        regressed on that of the held force (the 1/m part) and on the switches' shares in the divided
        differences of (t - t_j)_+^r / r!, r = 1, 2 (the jumps): what is left is the noise's, plus
        h^4 times the 4th derivative of z (about 1e-10 m/s^2 noise-free). Five consecutive read
        samples are needed.
        """
        if everywhere:  # every run read: counted here, added to the streaks where they are used
            self._streak_all += 1
        else:
            self._streak = np.where(read, self._streak + (self._streak_all + 1), 0)
            self._streak_all = 0
        Yb, Ub = self._buf
        slot = self._samples % _NOISE_STRIDE  # the ring is in time order when it is used, below
        Yb[:, slot], Ub[:, slot] = y, u
        self._times[slot] = t
        self._samples += 1
        if self._samples % _NOISE_STRIDE:
            return
        if self._streak_all:
            self._streak += self._streak_all
            self._streak_all = 0
        ok = self._streak >= 5  # then its last five read samples are the last five samples
        every = bool(ok[0]) if self.n_runs == 1 else bool(ok.all())
        if not every and not ok.any():
            return
        T = self._times - self._times[2]  # about the middle sample, for conditioning
        w, norm, kink1, kink2 = _difference_weights(tuple(T.tolist()))  # exact times: no rounding here
        switch = Ub[:, 2:] - Ub[:, 1:-1]  # the held force changes at the interior samples 1, 2, 3
        if self._model is not None:
            self._take_known(T, Yb, Ub, switch, w, norm, ok, every)
            return
        x = np.empty((self.n_runs, 4))
        x[:, 0] = einsum("ri,i->r", Yb, w)
        x[:, 1] = einsum("ri,i->r", Ub, w)
        x[:, 2] = einsum("rj,j->r", switch, kink1)
        x[:, 3] = einsum("rj,j->r", switch, kink2)
        x *= norm
        if not every:
            x = np.where(ok[:, None], x, 0.0)
        self._Z += x[:, :, None] * x[:, None, :]
        self._nz += ok

    def _take_known(self, T, Yb, Ub, switch, w, norm, ok, every) -> None:
        """:meth:`take` with the plant known: the difference of y less the held force's exact share."""
        key = tuple(T.tolist())
        response = self._responses.get(key)
        if response is None:
            response = self._responses[key] = self._switch_weights(T, w)
            if len(self._responses) > 256:  # irregular times: keep the cache bounded
                self._responses.clear()
        _, _, _, D = self._model
        r = einsum("ri,i->r", Yb, w) - D * einsum("ri,i->r", Ub, w) - einsum("rj,j->r", switch, response)
        r *= norm
        if not every:
            r = np.where(ok, r, 0.0)
        self._Z[:, 0, 0] += r * r
        self._nz += ok

    def _switch_weights(self, T: np.ndarray, w: np.ndarray) -> np.ndarray:
        """The divided difference's weights on the switches at the interior samples j = 1, 2, 3: the
        sum over the later samples i of w_i s(t_i - t_j), s the accelerometer's step response less
        its direct term (C int_0^tau e^(A s) ds B): its Taylor series where ||A|| tau <= 1/2 (the
        terms left out below 1e-23 of it: rounding), else the matrix exponential."""
        A, B, C, _ = self._model
        short = self._reach * (T[4] - T[1]) <= 0.5
        out = np.zeros(3)
        for j in (1, 2, 3):
            for i in range(j + 1, 5):
                tau = T[i] - T[j]
                if short:
                    s = 0.0
                    for c in reversed(self._series):  # Horner: sum_m c_m tau^(m+1)
                        s = (s + c) * tau
                else:
                    s = C @ zoh(A, B, tau)[1]
                out[j - 1] += w[i] * s
        return out

    def variance(self) -> np.ndarray:
        """sigma^2 of the samples' noise in (m/s^2)^2 per run, as estimated; NaN before enough samples."""
        if self._model is not None:  # nothing regressed: the mean square of the differences
            return np.where(self._nz >= _MIN_DIFFERENCES, self._Z[:, 0, 0] / np.maximum(self._nz, 1), np.nan)
        Z, n = self._Z, self._nz
        d = np.sqrt(einsum("rii->ri", Z[:, 1:, 1:]))
        d = np.where(d > 0, d, 1.0)
        lam, V = np.linalg.eigh(Z[:, 1:, 1:] / (d[:, :, None] * d[:, None, :]))
        top = np.maximum(lam[:, -1:], 1e-300)
        inv_lam = np.where(lam > 1e-12 * top, 1.0 / np.where(lam > 0, lam, 1.0), 0.0)  # null directions left out
        proj = einsum("rji,rj->ri", V, Z[:, 1:, 0] / d)
        explained = einsum("ri,ri->r", proj * proj, inv_lam)  # the regressors' share
        var = np.clip(Z[:, 0, 0] - explained, 0.0, None) / np.maximum(n - 3, 1)
        return np.where(n >= _MIN_DIFFERENCES, var, np.nan)


class Identifier:
    """Identifies m, c, k (and b_a) from acceleration samples and the known force; see the module docstring.

    Parameters
    ----------
    config : IdentifierConfig, optional
    n_runs : int
        Number of independent runs identified at once.

    Notes
    -----
    Call :meth:`update` once per sample, in time order, with the force u in N held over the
    interval that ends at t (the force under which y was read). The first sample's force is the
    one acting before the first sample (zero in the closed loop). A non-finite y is a dropped
    read (the first sample of a run must be read); the force must always be finite.

    Examples
    --------
    One sample at a time, a forced slider (m = 1 kg, c = 2 N*s/m, k = 4 N/m) at 1 kHz:

    >>> import numpy as np
    >>> from accfb_mujoco import Identifier, from_mechanical
    >>> sys = from_mechanical([[1.0]], [[2.0]], [[4.0]], [1.0], [[1.0]])
    >>> Phi, Gamma = sys.zoh(1e-3)
    >>> ident, x, u_held = Identifier(n_runs=1), np.zeros(2), 0.0
    >>> for k in range(2001):
    ...     t = k * 1e-3
    ...     y = sys.C[0] @ x + sys.Dy[0] * u_held  # read at t under the force held until t
    ...     found = ident.update(t, y, u_held, solve=k == 2000)
    ...     u_held = np.sin(3.0 * t)  # the force from t on
    ...     x = Phi @ x + Gamma * u_held
    >>> print(f"m = {found.mass[0]:.5f} kg, c = {found.damping[0]:.5f} N*s/m, k = {found.stiffness[0]:.5f} N/m")
    m = 1.00000 kg, c = 2.00000 N*s/m, k = 4.00000 N/m
    """

    def __init__(self, config: IdentifierConfig | None = None, n_runs: int = 1) -> None:
        if not (isinstance(n_runs, (int, np.integer)) and n_runs >= 1):
            raise ValueError(f"n_runs must be a whole number >= 1, got {n_runs}")
        self.config = config or IdentifierConfig()
        self.n_runs = n = int(n_runs)
        self._ns = ns = self.config.n_shared
        self._p = ns + _N_NUISANCE
        self._window: _Window | None = None
        # information on the shared unknowns of the ended windows: reduced N, G, P (ID-5)
        self._N = np.zeros((n, ns, ns))
        self._G = np.zeros((n, ns, 3))
        self._GK = np.zeros((n, ns, 3))  # the kink columns of G (ID-6)
        self._P = np.zeros((n, ns, ns, 6))
        self._windows_done = np.zeros(n)  # discounted number of ended windows
        self._t_prev: float | None = None
        # the last read sample of each run: its time, y, the force under which it was read, and
        # the exact force integrals (E-propagated) held since
        self._t_last = np.zeros(n)
        self._last_yu = np.zeros((n, 2))  # [y, -u] of the last read sample (u: the force it was read under)
        self._F = np.zeros((n, 3))  # the held force integrals; stale (never read) while _synced
        # the force switches inside each run's pending gap, as the moments of _propagate_moments (ID-6), and the
        # runs that dropped the latest sample with its force (its switch is known at the next sample)
        self._Q = np.zeros((n, 5))
        self._dropped: np.ndarray | None = None
        self._u_dropped = np.zeros(n)
        self._restart_from = np.inf  # no window restarts before this time (s)
        self._restart_age = self.config.window - 1e-9 * self.config.window  # s: a window restarts at this age
        self._synced = True  # every run's last read sample is the latest sample
        self._noise = NoiseLevel(n)  # the noise level (sigma), from the same samples
        self._rho = np.zeros((n, 2))  # c/m, k/m for the O(h) force terms
        self._phi = np.zeros((n, self._p))  # each run's latest row of the normal equations
        self.last: Identification | None = None

    def update(self, t: float, y, u, solve: bool = True) -> Identification | None:
        """Take the sample y (m/s^2, NaN if dropped) read at t (s) under the force u (N) held until t.

        Returns the estimate with every sample in the data so far; with ``solve=False`` only
        accumulates (O(1), cheaper) and returns None.
        """
        t = float(t)
        y, u = per_run(y, self.n_runs), per_run(u, self.n_runs)
        check_force(u)
        read = np.isfinite(y)
        everywhere = bool(read.all())
        if self._window is None and not everywhere:
            raise ValueError(FIRST_SAMPLE)
        if self._t_prev is not None:
            check_time(t, self._t_prev)
        return self.take(t, y, u, read, everywhere, solve)

    def take(self, t: float, y: np.ndarray, u: np.ndarray, read: np.ndarray, everywhere: bool, solve: bool):
        """:meth:`update` on samples already checked: t a float after the latest sample, y and u arrays
        (n_runs,) of floats, u finite, ``read`` = isfinite(y) and ``everywhere`` = read.all() (the first
        sample read). :class:`~.selftuning.SelfTuningEstimator` checks them once for both."""
        age = self._restart_age
        if self._window is None:
            self._window = _Window(self.n_runs, self._p)
            self._window.t_start[:] = t
            self._window.t_row[:] = t
            self._t_last[:] = t
            self._last_yu[:, 0], self._last_yu[:, 1] = y, -u
            self._noise.take(t, y, u, read, everywhere)
            self._restart_from = t
        else:
            self._advance(t, t - self._t_prev, y, u, read, everywhere)
        self._t_prev = t
        result = None
        if solve:
            result = self.last = self._solve(t)
        if t - self._restart_from >= age:  # the earliest start's age: t - t_start is no larger for any run
            restart = read & (t - self._window.t_start >= age)
            if restart.any():
                self._close_window(restart)
                self._window.restart(restart, t)
                self._restart_from = float(self._window.t_start.min())
        return result

    def _advance(self, t: float, h: float, y: np.ndarray, u: np.ndarray, read: np.ndarray, everywhere: bool) -> None:
        w = self._window
        if self.n_runs == 1 and everywhere and self._synced and w.aligned:  # the common case of a run alone
            self._advance_one(t, h, y, u, read)
            return
        # the held force over the interval that ends at t: exact, whether the sample is read or not. While
        # synced, the force integrals since each run's last read sample are zero before this interval
        F = u[:, None] * _held_weights(h)
        if not self._synced:
            F = _propagate(self._F, h) + F
        w.U1 = w.U1 + u * h
        self._noise.take(t, y, u, read, everywhere)
        gap = not self._synced  # some run joins this sample to an earlier one: the switches in its gap (ID-6)
        if gap:
            if self._dropped is not None:  # the force switched at the latest sample, which these runs dropped
                self._Q[:, 0] += np.where(self._dropped, u - self._u_dropped, 0.0)
            self._Q = _propagate_moments(self._Q, h)
        self._dropped = None if everywhere else ~read
        if not everywhere:
            self._u_dropped = u.copy()
        if not everywhere and not read.any():
            self._F, self._synced = F, False
            return
        # from each run's last read sample: h (the same for all when none has a gap pending), or a gap
        H = h if self._synced else t - self._t_last
        w0, w1 = _interval_weights(H) if np.ndim(H) == 0 else _integral_weights(H)
        # (ID-3), the samples' and the forces' parts over [t_a, t_b] at once: SJ[..., 0] takes y, SJ[..., 1]
        # takes -u (and the held force F). Elementwise only: a run alone must be the batch of one, bit for bit
        yu = np.empty((self.n_runs, 2))  # [y, -u] of this sample
        yu[:, 0] = y if everywhere else np.where(read, y, 0.0)
        np.negative(u, out=yu[:, 1])
        SJ = _propagate(w.SJ, H)
        SJ += w0[..., None] * self._last_yu[:, None, :]
        SJ += w1[..., None] * yu[:, None, :]
        SJ[:, :, 1] += F
        ns, p = self._ns, self._p
        s = t - w.t_start
        X = np.empty((self.n_runs, p + 3))  # [phi | R], R = [U_1 - J_1, J_2, J_3]
        X[:, :3] = SJ[:, :, 0]
        if self.config.bias:
            X[:, 3] = s**3 / 6
        X[:, ns], X[:, ns + 1] = s, s * s / 2
        X[:, p:] = SJ[:, :, 1]
        X[:, p] = w.U1 - X[:, p]
        phi = X[:, :p]
        self._phi = phi if everywhere else np.where(read[:, None], phi, self._phi)  # each run's latest row
        if not everywhere:
            X = X * read[:, None]  # a dropped sample adds no equation
            phi = X[:, :p]
        w.NG += phi[:, :, None] * X[:, None, :]
        w.count += 1.0 if everywhere else read
        # keep the row for the error's recursion, folded in every _COV_ROWS rows (_fold)
        if everywhere and w.aligned:  # every run at the same row of its fold
            slot = int(w.pending[0])
            w.rows[:, slot], w.row_t[:, slot], w.row_h[:, slot] = phi, t, H
            w.pending += 1
            full = np.full(self.n_runs, True) if slot + 1 >= _COV_ROWS else None
        else:
            w.aligned = False
            runs = np.flatnonzero(read)
            slot = w.pending[runs]
            w.rows[runs, slot] = phi[runs]
            w.row_t[runs, slot] = t
            w.row_h[runs, slot] = H if np.ndim(H) == 0 else H[runs]
            w.pending[runs] += 1
            full = w.pending >= _COV_ROWS
            full = full if full.any() else None
        self._synced = everywhere
        if full is not None:
            self._commit_fold(w, t, full)
        # (ID-6): the kinks of z in the gaps that end here, carried on like S and J; zero until a run of the
        # window has joined a gap over a force switch (then every later row has them)
        ends = gap and bool((read & np.any(self._Q != 0.0, axis=1)).any())
        if ends or w.kinked:
            KS = _propagate(w.KS, H)
            if ends:
                KS += _kink_terms(self._Q, H)
                w.kinked = True
            w.KS = KS if everywhere else np.where(read[:, None], KS, w.KS)
            w.NK += phi[:, :, None] * w.KS[:, None, :]  # phi is zero where the sample is dropped
        if gap:
            self._Q = np.where(read[:, None], 0.0, self._Q)
        if everywhere:
            w.SJ = SJ
            self._t_last[:] = t
            self._last_yu = yu
        else:
            r1 = read[:, None]
            w.SJ = np.where(read[:, None, None], SJ, w.SJ)
            self._t_last = np.where(read, t, self._t_last)
            self._last_yu = np.where(r1, yu, self._last_yu)
            self._F = np.where(r1, 0.0, F)

    def _advance_one(self, t: float, h: float, y: np.ndarray, u: np.ndarray, read: np.ndarray) -> None:
        """:meth:`_advance` of a single run whose samples were all read so far in the window (synced, aligned).

        The same operations in the same order on Python floats (:mod:`.runs`: the same IEEE operations as
        numpy's elementwise ones, so the same bits as the run in a batch, tested), the products of the normal
        equations and the folds in numpy as in the batch: a few numpy calls per sample instead of about forty.
        """
        w = self._window
        yv, uv = float(y[0]), float(u[0])
        hw0, hw1, hw2 = _held_lists(h)
        F = (uv * hw0, uv * hw1, uv * hw2)  # u[:, None] * _held_weights(h)
        U1 = float(w.U1[0]) + uv * h
        w.U1[0] = U1
        self._noise.take(t, y, u, read, True)
        H = h
        w0, w1 = _interval_lists(H)
        ly, lu = self._last_yu[0].tolist()  # [y, -u] of the latest sample
        nu = -uv
        (o00, o01), (o10, o11), (o20, o21) = w.SJ[0].tolist()
        half = H * H / 2
        # _propagate, then + w0 [y, -u]_last + w1 [y, -u], then the held force on the force parts
        S00 = (o00 + w0[0] * ly) + w1[0] * yv
        S10 = ((o10 + H * o00) + w0[1] * ly) + w1[1] * yv
        S20 = (((o20 + H * o10) + half * o00) + w0[2] * ly) + w1[2] * yv
        S01 = ((o01 + w0[0] * lu) + w1[0] * nu) + F[0]
        S11 = (((o11 + H * o01) + w0[1] * lu) + w1[1] * nu) + F[1]
        S21 = ((((o21 + H * o11) + half * o01) + w0[2] * lu) + w1[2] * nu) + F[2]
        sv = t - float(w.t_start[0])
        X = np.array([[S00, S10, S20] + ([0.0] if self.config.bias else []) + [sv, sv * sv / 2, U1 - S01, S11, S21]])
        if self.config.bias:
            X[:, 3] = (t - w.t_start) ** 3 / 6  # numpy's power, as the batch computes it
        phi = X[:, : self._p]
        self._phi = phi
        w.NG += phi[:, :, None] * X[:, None, :]
        if w.kinked:  # (ID-6) after a gap over a force switch: _propagate's operations, as _advance does
            k0, k1, k2 = w.KS[0].tolist()
            KS = np.array([[k0, k1 + H * k0, (k2 + H * k1) + half * k0]])
            w.KS = KS
            w.NK += phi[:, :, None] * KS[:, None, :]
        w.count[0] += 1.0
        slot = int(w.pending[0])
        w.rows[0, slot], w.row_t[0, slot], w.row_h[0, slot] = phi[0], t, H
        w.pending[0] = slot + 1
        if slot + 1 >= _COV_ROWS:
            self._commit_fold(w, t, np.full(1, True))
        w.SJ = np.array([[[S00, S01], [S10, S11], [S20, S21]]])
        self._t_last[0] = t
        self._last_yu = np.array([[yv, nu]])

    def _fold(self, w: _Window, t_end: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(P, K, Cov(W)) with the rows kept since the latest fold added, every run (ID-5).

        Rows j since the fold at t_0 (W = W_0 there) add Delta^(i) = Sum_j phi_j W_(j,i) to D^(i), with
        W_j = E(tau_j) W_0 + Sum_(l <= j) E(t_j - t_l) g_l n_l, tau_j = t_j - t_0 and g_l = [H, H^2/2,
        H^3/6] (a sample's unit noise in the three integrals, H the interval before it). With the
        moments Phi_d = Sum_j phi_j tau_j^d / d! and Psi_l = Sum_(j >= l) phi_j E(t_j - t_l) g_l:
        Cov(D^(i)_a, Delta^(i')_b) = Sum_l K[a, i, l] Phi_(i'-l)[b]; Cov(Delta^(i), Delta^(i')) =
        Sum_(l,l') Cov(W_0)[l, l'] Phi_(i-l) Phi_(i'-l')^T + Sum_l Psi_(l,i) Psi_(l,i')^T; and for
        the next fold K' = K E(tau)^T + Cov(Delta, W_end), Cov(W_end) = E Cov(W_0) E^T + Sum_l e_l e_l^T.
        """
        n, p = self.n_runs, self._p
        live = np.arange(_COV_ROWS)[None, :] < w.pending[:, None]  # (n, rows)
        rows = w.rows * live[:, :, None]
        tau_j = np.where(live, w.row_t - w.t_row[:, None], 0.0)
        tau = t_end - w.t_row
        # M[r, l, i, b] = Phi_(i - l)[b] for l <= i, so that Sum_j phi_j E(tau_j)[i, l] = M[l, i]. Products of
        # small matrices per run are batched matmul (each run's own product, whatever the batch size)
        M = np.zeros((n, 3, 3, p))
        for d, tau_d in enumerate((np.ones_like(tau_j), tau_j, tau_j**2 / 2.0)):  # tau_j^d / d!
            Phi_d = einsum("rj,rja->ra", tau_d, rows)
            for k in range(3 - d):
                M[:, k, k + d] = Phi_d
        M = M.reshape(n, 3, 3 * p)  # [l, (i, b)]
        # Psi[r, i, l, a] = Sum_(j >= l) phi_j[a] (E(t_j - t_l) g_l)[i]
        dt = w.row_t[:, None, :] - w.row_t[:, :, None]  # t_j - t_l
        H = w.row_h[:, :, None]
        later = (dt >= 0) & live[:, None, :] & live[:, :, None]
        T = np.zeros((n, 3, _COV_ROWS, _COV_ROWS))
        T[:, 0] = H
        Hdt, HH = H * dt, H * H  # shared by the two rows: the same products, made once
        T[:, 1] = Hdt + HH / 2
        T[:, 2] = Hdt * dt / 2 + HH * dt / 2 + H**3 / 6
        T *= later[:, None]
        Psi = np.matmul(T, rows[:, None])  # (n, i, l, a)
        end = np.maximum(t_end[:, None] - w.row_t, 0.0) * live  # each row's noise seen from the end
        Hl = w.row_h * live
        HE, HH = Hl * end, Hl * Hl
        e = np.stack([Hl, HE + HH / 2, HE * end / 2 + HH * end / 2 + Hl**3 / 6], axis=2)
        # X[(a, i), (i', b)] = Cov(D^(i)_a, Delta^(i')_b) = Sum_l K[a, i, l] M[l, (i', b)]
        X = np.matmul(w.K.reshape(n, 3 * p, 3), M).reshape(n, p, 3, 3, p)
        # V[(i, a), (i', b)] = Cov(Delta^(i)_a, Delta^(i')_b) = M^T Cov(W_0) M + Sum_l Psi_l Psi_l^T
        Q = np.swapaxes(Psi, 1, 2).reshape(n, _COV_ROWS, 3 * p)  # [l, (i, a)]
        V = np.matmul(np.swapaxes(M, 1, 2), np.matmul(w.SWW, M)) + np.matmul(np.swapaxes(Q, 1, 2), Q)
        V = V.reshape(n, 3, p, 3, p)
        XI, XJ = X[:, :, _PAIR_I, _PAIR_J, :], X[:, :, _PAIR_J, _PAIR_I, :]  # (n, a, pair, b)
        VP = V[:, _PAIR_I, :, _PAIR_J, :]  # (pair, n, a, b): the advanced indices move to the front
        dP = (XI + XJ).swapaxes(2, 3) + VP.transpose(1, 2, 3, 0)  # the pair axis last
        P = w.P + dP
        # the next fold: K' = K E(tau)^T + M^T Cov(W_0) E(tau)^T + Sum_l Psi_l e_l^T; Cov(W_end)
        S0E = _propagate_last(w.SWW, tau)  # Cov(W_0) E(tau)^T
        K = _propagate_last(w.K, tau)
        K += np.matmul(np.swapaxes(M, 1, 2), S0E).reshape(n, 3, p, 3).swapaxes(1, 2)
        K += np.matmul(np.swapaxes(Psi, 2, 3), e[:, None]).swapaxes(1, 2)  # (n, i, a, k) -> (n, a, i, k)
        SWW = _propagate(S0E, tau) + np.matmul(np.swapaxes(e, 1, 2), e)
        return P, K, SWW

    def _commit_fold(self, w: _Window, t, which: np.ndarray) -> None:
        """Fold the pending rows of the runs ``which`` at t (s: one time, or each run's)."""
        t = np.full(self.n_runs, t) if np.ndim(t) == 0 else t
        P, K, SWW = self._fold(w, t)
        if which.all():
            w.P, w.K, w.SWW = P, K, SWW
            w.t_row = t.copy()
        else:
            w.P = np.where(which[:, None, None, None], P, w.P)
            w.K = np.where(which[:, None, None, None], K, w.K)
            w.SWW = np.where(which[:, None, None], SWW, w.SWW)
            w.t_row = np.where(which, t, w.t_row)
        w.pending = np.where(which, 0, w.pending)

    def noise_variance(self) -> np.ndarray:
        """sigma^2 of the samples' noise in (m/s^2)^2 per run, as estimated; NaN before enough samples
        (:meth:`NoiseLevel.variance`)."""
        return self._noise.variance()

    def _reduce(self, w: _Window) -> tuple[np.ndarray, ...]:
        """The window's (N, G) on the shared unknowns, its nuisance eliminated by M = [I, -B C^-1]; M and C^-1."""
        ns = self._ns
        B, C = w.N[:, :ns, ns:], w.N[:, ns:, ns:]
        det = C[:, 0, 0] * C[:, 1, 1] - C[:, 0, 1] * C[:, 1, 0]
        good = det > 1e-14 * (C[:, 0, 0] * C[:, 1, 1])
        with np.errstate(invalid="ignore", divide="ignore"):
            Cinv = np.stack([np.stack([C[:, 1, 1], -C[:, 0, 1]], 1), np.stack([-C[:, 1, 0], C[:, 0, 0]], 1)], 1)
            Cinv = Cinv / np.where(good, det, 1.0)[:, None, None]
        Cinv = np.where(good[:, None, None], Cinv, 0.0)  # a window too young to fix its nuisance: no information
        M = np.concatenate([np.broadcast_to(np.eye(ns), (self.n_runs, ns, ns)), -einsum("rij,rjk->rik", B, Cinv)], 2)
        M = np.where(good[:, None, None], M, 0.0)
        N = einsum("rai,rbi->rab", einsum("rai,rij->raj", M, w.N), M)
        G = einsum("rai,rij->raj", M, w.G)
        GK = einsum("rai,rij->raj", M, w.NK)
        return N, G, GK, M, Cinv

    def _close_window(self, ending: np.ndarray) -> None:
        w = self._window
        N, G, GK, M, _ = self._reduce(w)
        lam = self.config.memory
        e1, e2, e3 = ending[:, None, None], ending[:, None, None], ending[:, None, None, None]
        # the rows still pending belong to the ending window
        P_end, _, _ = self._fold(w, self._t_last)
        P = einsum("raiq,rbi->rabq", einsum("rai,rijq->rajq", M, P_end), M)
        self._N = np.where(e1, lam * self._N + N, self._N)
        self._G = np.where(e2, lam * self._G + G, self._G)
        self._GK = np.where(e2, lam * self._GK + GK, self._GK)
        self._P = np.where(e3, lam * lam * self._P + P, self._P)
        self._windows_done = np.where(ending, lam * self._windows_done + 1, self._windows_done)

    def _solve(self, t: float) -> Identification:
        cfg, w, n, ns = self.config, self._window, self.n_runs, self._ns
        current = t - w.t_start >= cfg.min_age
        pending = w.pending > 0
        if pending.any():  # the rows since the latest fold, folded now: the error (ID-5) needs them
            self._commit_fold(w, self._t_last, pending)
        Nw, Gw, GKw, Mw, Cinv = self._reduce(w)
        c1 = current[:, None, None]
        N = self._N + np.where(c1, Nw, 0.0)
        sigma2 = self.noise_variance()
        G = self._G + np.where(c1, Gw, 0.0)
        GK = self._GK + np.where(c1, GKw, 0.0)
        nan = np.full(n, np.nan)
        if not (current.any() or self._windows_done.any()):
            return Identification(
                nan,
                nan,
                nan,
                nan,
                nan,
                nan.copy() if cfg.bias else None,
                w.t_start.copy(),
                np.full(n, np.inf),
                np.full(n, np.inf),
                np.zeros(n, dtype=bool),
                np.full((n, 3, 3), np.nan),
                nan.copy() if cfg.bias else None,
                np.sqrt(self.noise_variance()),
            )
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = _SpdInverse(N)
            cond = inv.condition
            # (ID-7): one solve at the previous solution's rho, then Newton's steps on rho = (c, k)/m
            theta = inv.solve(_right_hand_side(G, GK, self._rho))
            for _ in range(cfg.iterations):
                step, _ = _newton(inv.inverse, N, G, GK, theta)
                new = theta - step
                fine = np.all(np.isfinite(new), axis=1) & (new[:, 0] != 0)
                theta = np.where(fine[:, None], new, theta)
            rho = theta[:, 1:3] / theta[:, :1]
            ok = np.all(np.isfinite(rho), axis=1)
            self._rho = np.where(ok[:, None], rho, self._rho)
            _, Jinv = _newton(inv.inverse, N, G, GK, theta)  # theta's sensitivity to the equations, for (ID-5)
            Jinv = np.where(np.all(np.isfinite(Jinv), axis=(1, 2))[:, None, None], Jinv, inv.inverse)
            m, c, k = theta[:, 0], theta[:, 1], theta[:, 2]
            # (ID-5): Cov = sigma^2 N^-1 (Sum theta_i theta_i' P^(ii')) N^-1
            # Sum over i, i' of theta_i theta_i' P^(ii') = X + X^T, X over the kept pairs, the diagonal ones halved
            pair = theta[:, _PAIR_I] * theta[:, _PAIR_J] * _PAIR_WEIGHT
            X = _pair_sum(pair, self._P)
            Xw = _pair_sum(pair, w.P)  # the rows not yet folded were folded above
            X = X + np.where(c1, einsum("raj,rbj->rab", einsum("rai,rij->raj", Mw, Xw), Mw), 0.0)
            Ptheta = X + np.swapaxes(X, 1, 2)  # P^(ii') + P^(i'i), as kept by _advance
            cov = einsum("raj,rbj->rab", einsum("rai,rij->raj", Jinv, Ptheta), Jinv)
            cov = sigma2[:, None, None] * cov
            var = einsum("rii->ri", cov)
            std = np.sqrt(np.clip(var, 0, None))
            scale = np.stack([np.abs(m), 2 * np.sqrt(np.abs(m * k)), np.abs(k)], axis=1)
            rel_std = np.max(std[:, :3] / scale, axis=1)
            rel_std = np.where(np.isfinite(rel_std), rel_std, np.inf)
            bias = bias_std = None
            if cfg.bias:
                gamma = theta[:, 3]
                bias = -gamma / k
                # b = -gamma/k: its gradient in (k, gamma) is (gamma/k^2, -1/k)
                grad = np.stack([gamma / (k * k), -1.0 / k], axis=1)
                sub = cov[:, [2, 3]][:, :, [2, 3]]
                bias_std = np.sqrt(np.clip(einsum("ri,rij,rj->r", grad, sub, grad), 0, None))
            # the current window's nuisance given the shared unknowns: eta = C^-1 (G2 w - B^T theta)
            Bt = np.swapaxes(w.N[:, :ns, ns:], 1, 2)
            gw = _right_hand_side(w.G[:, ns:], w.NK[:, ns:], self._rho)
            eta = einsum("rij,rj->ri", Cinv, gw - einsum("rij,rj->ri", Bt, theta))
            if cfg.bias:
                xdot0 = (eta[:, 1] + c * bias) / k
                x0 = (eta[:, 0] + m * bias - c * xdot0) / k
            else:
                xdot0 = eta[:, 1] / k
                x0 = (eta[:, 0] - c * xdot0) / k
            x0, xdot0 = np.where(current, x0, np.nan), np.where(current, xdot0, np.nan)
            finite = np.isfinite(m) & np.isfinite(c) & np.isfinite(k)
            excited = finite & (m > 0) & (k > 0) & (cond < cfg.max_condition) & (rel_std < cfg.max_rel_std)
        return Identification(
            m,
            c,
            k,
            x0,
            xdot0,
            bias,
            w.t_start.copy(),
            cond,
            rel_std,
            excited,
            cov[:, :3, :3],
            bias_std,
            np.sqrt(sigma2),
        )
