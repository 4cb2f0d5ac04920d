"""The trace of a batch of closed-loop runs, one for every model: arrays shaped (runs, instants, carts).

A :class:`Trace` holds R runs of K + 1 control instants of a chain of c carts with p
accelerometers (the slider: c = p = 1), sample k at ``t[k]``:

====================================================  =================  =========
field                                                 shape              unit
====================================================  =================  =========
t                                                     (K+1,)             s
x, xdot, x_int (true position, velocity, integral)    (R, K+1, c)        m, m/s, m*s
y_true, y_meas (NaN where dropped), dropped           (R, K+1, p)        m/s^2
u (held from t[k] to t[k+1]; NaN once diverged)       (R, K+1)           N
x_ref, xdot_ref (the reference of every cart)         (K+1, c)           m, m/s
xddot_ref, x_int_ref (of the controlled cart)         (K+1,)             m/s^2, m*s
est_valid (an estimate existed)                       (K+1,)             bool
est_x, est_xdot, est_x_int, est_x0, est_xdot0         (R, K+1, c)        m, m/s, m*s
est_window_start                                      (R, K+1)           s
est_window_x0, est_window_xdot0                       (R, K+1, c)        m, m/s
est_bias (NaN unless estimated)                       (R, K+1, p)        m/s^2
id_mass, id_damping, id_stiffness, id_bias, id_excited  (R, K+1) or None  kg, N*s/m, N/m, m/s^2
id_mass_std, id_damping_std, id_stiffness_std,        (R, K+1) or None  kg, N*s/m, N/m, m/s^2
id_bias_std (the identification's standard errors)
est_x_std, est_xdot_std, est_x_int_std, est_x0_std,   (R, K+1, c)        m, m/s, m*s, m, m/s
est_xdot0_std (predicted standard deviations) or None
est_bias_std (NaN unless estimated) or None           (R, K+1, p)        m/s^2
est_cov_x_xdot (predicted covariance of x, xdot)      (R, K+1, c)        m^2/s
x0, xdot0 (the true initial state)                    (c,)               m, m/s
====================================================  =================  =========

The predicted standard deviations (the ``ERROR_BARS`` fields) exist when the run's noise sigma is
above 0 and ``Scenario.error_bars`` is True (every estimator carries them: the slider's algebraic
one, the self-tuning one, a chain's general one): NaN where no estimate existed; None when off
(noise-free, or ``error_bars=False``).

Estimates are NaN where none existed. ``config`` is the batch's configuration and ``runs[r]``
what belongs to run r alone (its seed, its dropped samples, its realised SNR).

The views: :meth:`Trace.view` is one run of one cart as 1-D arrays (:class:`CartView`), what the
paper's 12-panel figure, the metrics and the slider's tables read; a chain's recording reads the
trace itself, every cart of run 0 (:mod:`accfb_mujoco.recording.chain`).

Run:  python -c "from accfb_mujoco.simulation import loop, plant, scenario
      tr = loop.simulate_trace(plant.load_plant(), scenario.Scenario(), [1]); print(tr.x.shape)"
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# the arrays with a run axis first (the identification's too, when it exists)
PER_RUN = (
    "x",
    "xdot",
    "x_int",
    "y_true",
    "y_meas",
    "dropped",
    "u",
    "est_x",
    "est_xdot",
    "est_x_int",
    "est_x0",
    "est_xdot0",
    "est_window_start",
    "est_window_x0",
    "est_window_xdot0",
    "est_bias",
)
IDENTIFICATION = ("id_mass", "id_damping", "id_stiffness", "id_bias", "id_excited")
# the identification's standard errors (with the identification)
IDENTIFICATION_STD = ("id_mass_std", "id_damping_std", "id_stiffness_std", "id_bias_std")
# the predicted standard deviations of the estimates, and the covariance of (x, xdot) (None when off)
ERROR_BARS = (
    "est_x_int_std",
    "est_x_std",
    "est_xdot_std",
    "est_x0_std",
    "est_xdot0_std",
    "est_bias_std",
    "est_cov_x_xdot",
)


@dataclass
class Trace:
    """R runs of a closed loop, arrays shaped (runs, instants, carts): see the module docstring."""

    t: np.ndarray
    x: np.ndarray
    xdot: np.ndarray
    x_int: np.ndarray
    y_true: np.ndarray
    y_meas: np.ndarray
    dropped: np.ndarray
    u: np.ndarray
    x_ref: np.ndarray
    xdot_ref: np.ndarray
    xddot_ref: np.ndarray
    x_int_ref: np.ndarray
    est_valid: np.ndarray
    est_x: np.ndarray
    est_xdot: np.ndarray
    est_x_int: np.ndarray
    est_x0: np.ndarray
    est_xdot0: np.ndarray
    est_window_start: np.ndarray
    est_window_x0: np.ndarray
    est_window_xdot0: np.ndarray
    est_bias: np.ndarray
    x0: np.ndarray
    xdot0: np.ndarray
    controlled: int = 0  # the cart the force drives (the flat output's cart on a chain)
    config: dict = field(default_factory=dict)
    runs: list[dict] = field(default_factory=list)
    id_mass: np.ndarray | None = None
    id_damping: np.ndarray | None = None
    id_stiffness: np.ndarray | None = None
    id_bias: np.ndarray | None = None
    id_excited: np.ndarray | None = None
    id_mass_std: np.ndarray | None = None
    id_damping_std: np.ndarray | None = None
    id_stiffness_std: np.ndarray | None = None
    id_bias_std: np.ndarray | None = None
    est_x_int_std: np.ndarray | None = None
    est_x_std: np.ndarray | None = None
    est_xdot_std: np.ndarray | None = None
    est_x0_std: np.ndarray | None = None
    est_xdot0_std: np.ndarray | None = None
    est_bias_std: np.ndarray | None = None
    est_cov_x_xdot: np.ndarray | None = None

    @property
    def n_runs(self) -> int:
        return self.x.shape[0]

    @property
    def n_carts(self) -> int:
        return self.x.shape[2]

    def view(self, run: int = 0, cart: int = 0, sensor: int = 0) -> CartView:
        """Run ``run`` of cart ``cart`` as 1-D arrays (K+1,), with accelerometer row ``sensor`` (the
        slider's one, the shipped chains' one): the paper's figure of one cart.

        The arrays are views of the trace's; ``config`` is the batch's with the run's own entries.
        """
        if not (0 <= cart < self.n_carts and 0 <= sensor < self.y_true.shape[2]):
            raise ValueError(
                f"cart {cart}, accelerometer {sensor}: the trace has {self.n_carts} carts and "
                f"{self.y_true.shape[2]} accelerometers"
            )
        r, k, j = run, cart, sensor
        ids = {} if self.id_mass is None else {name: getattr(self, name)[r] for name in IDENTIFICATION}
        ids |= {name: getattr(self, name)[r] for name in IDENTIFICATION_STD if getattr(self, name) is not None}
        bars = {
            name: getattr(self, name)[r, :, j if name == "est_bias_std" else k]
            for name in ERROR_BARS
            if getattr(self, name) is not None
        }
        return CartView(
            t=self.t,
            x=self.x[r, :, k],
            xdot=self.xdot[r, :, k],
            x_int=self.x_int[r, :, k],
            y_true=self.y_true[r, :, j],
            y_meas=self.y_meas[r, :, j],
            dropped=self.dropped[r, :, j],
            u=self.u[r],
            x_ref=self.x_ref[:, k],
            xdot_ref=self.xdot_ref[:, k],
            xddot_ref=self.xddot_ref,
            x_int_ref=self.x_int_ref,
            est_valid=self.est_valid,
            est_x=self.est_x[r, :, k],
            est_xdot=self.est_xdot[r, :, k],
            est_x_int=self.est_x_int[r, :, k],
            est_x0=self.est_x0[r, :, k],
            est_xdot0=self.est_xdot0[r, :, k],
            est_window_start=self.est_window_start[r],
            est_window_x0=self.est_window_x0[r, :, k],
            est_window_xdot0=self.est_window_xdot0[r, :, k],
            est_bias=self.est_bias[r, :, j],
            x0=float(self.x0[k]),
            xdot0=float(self.xdot0[k]),
            config=dict(self.config, **(self.runs[r] if self.runs else {})),
            **ids,
            **bars,
        )

    def views(self, cart: int = 0) -> list[CartView]:
        """:meth:`view` of cart ``cart`` for every run, in order."""
        return [self.view(r, cart) for r in range(self.n_runs)]


@dataclass
class CartView:
    """One run of one cart of a :class:`Trace`, arrays (K+1,) (the reference x_ref, xdot_ref the cart's,
    xddot_ref, x_int_ref the controlled cart's): the fields of the trace without their run and cart axes.

    Estimates are NaN where none existed (``est_valid`` False): before epsilon, and with a single
    window after each restart until it is epsilon old again. ``y_meas`` is NaN where the sample
    was dropped (``dropped`` True).
    """

    t: np.ndarray  # s
    x: np.ndarray  # true position, m
    xdot: np.ndarray  # true velocity, m/s
    x_int: np.ndarray  # true integral of x since t = 0, m*s
    y_true: np.ndarray  # the true acceleration, the noise-free and bias-free sample, m/s^2
    y_meas: np.ndarray  # sample given to the estimator, m/s^2
    dropped: np.ndarray  # bool: the sample was dropped
    u: np.ndarray  # force computed at t[k] and held until t[k+1], N
    x_ref: np.ndarray
    xdot_ref: np.ndarray
    xddot_ref: np.ndarray
    x_int_ref: np.ndarray
    est_valid: np.ndarray  # bool
    est_x: np.ndarray
    est_xdot: np.ndarray
    est_x_int: np.ndarray
    est_x0: np.ndarray  # the run's initial state, as estimated
    est_xdot0: np.ndarray
    est_window_start: np.ndarray  # s: start of the window that supplied the estimate
    est_window_x0: np.ndarray  # that window's own initial state, as estimated
    est_window_xdot0: np.ndarray
    est_bias: np.ndarray  # m/s^2, NaN for sets that do not estimate it
    x0: float  # true initial state
    xdot0: float
    config: dict  # scenario, plant parameters, noise level, versions
    # identification of m, c, k (scenario.identify only, else None): the identifier's latest solution,
    # NaN before its first estimate; bias NaN unless the equation set estimates one
    id_mass: np.ndarray | None = None  # kg
    id_damping: np.ndarray | None = None  # N*s/m
    id_stiffness: np.ndarray | None = None  # N/m
    id_bias: np.ndarray | None = None  # m/s^2
    id_excited: np.ndarray | None = None  # bool: the identification is trusted
    # the identification's standard errors (NaN where none; bias NaN without the bias variant)
    id_mass_std: np.ndarray | None = None  # kg
    id_damping_std: np.ndarray | None = None  # N*s/m
    id_stiffness_std: np.ndarray | None = None  # N/m
    id_bias_std: np.ndarray | None = None  # m/s^2
    # the predicted standard deviations of the estimates (the Trace's ERROR_BARS; None when off)
    est_x_int_std: np.ndarray | None = None  # m*s
    est_x_std: np.ndarray | None = None  # m
    est_xdot_std: np.ndarray | None = None  # m/s
    est_x0_std: np.ndarray | None = None  # m
    est_xdot0_std: np.ndarray | None = None  # m/s
    est_bias_std: np.ndarray | None = None  # m/s^2
    est_cov_x_xdot: np.ndarray | None = None  # m^2/s


def summary(tr: Trace, after: float | None = None) -> dict:
    """Max estimation errors over t >= ``after`` (default: the first estimate), per run (R,), over
    every cart, and the controlled cart's tracking error at the end."""
    start = tr.t[np.argmax(tr.est_valid)] if after is None else after
    sel = (tr.t >= start - 1e-12) & tr.est_valid
    if not sel.any():  # no estimate at all (eps "auto" that never reached its max_std)
        nan = np.full(tr.x.shape[0], np.nan)
        return {
            "position_max_m": nan,
            "velocity_max_m_s": nan,
            "integral_max_m_s": nan,
            "tracking_end_m": tr.x[:, -1, tr.controlled] - tr.x_ref[-1, tr.controlled],
        }
    return {
        "position_max_m": np.max(np.abs(tr.x[:, sel] - tr.est_x[:, sel]), axis=(1, 2)),
        "velocity_max_m_s": np.max(np.abs(tr.xdot[:, sel] - tr.est_xdot[:, sel]), axis=(1, 2)),
        "integral_max_m_s": np.max(np.abs(tr.x_int[:, sel] - tr.est_x_int[:, sel]), axis=(1, 2)),
        "tracking_end_m": tr.x[:, -1, tr.controlled] - tr.x_ref[-1, tr.controlled],
    }
