"""Error figures of a run, computed in numpy from its trace.

The error series (true minus estimate, true minus reference) are computed once, by
:func:`estimation_errors` and :func:`run_errors`; the recorder draws them, the Monte Carlo
statistics and the comparison take them per step, and :func:`error_figures` sums them up. The
RMS window and the settling threshold live here, and every label that names them is formatted
from them.

A recording read back (:func:`accfb_mujoco.recording.load`) gives a trace of its own
(``Recording.trace()``), so the figures of an ``.rrd`` file come from the same definitions.

Run:  python -c "from accfb_mujoco.numerics.metrics import RMS_LABEL, SETTLE_LABEL; print(RMS_LABEL, SETTLE_LABEL)"
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

RMS_WINDOW = (0.5, 2.0)  # s: the interval of the RMS figures
SETTLED_FROM = 0.5  # s: start of the "after settling" figures and of the max tracking-error figure
SETTLE_BAND = 1e-3  # m: the position error band of the settling time
_TIME_TOL = 1e-12  # s: sample times are multiples of the control period, up to rounding

# Symbols as the viewer's font can draw them: one combining mark per letter, so the velocity
# estimate is v̂ (x with both a hat and a dot loses the dot on screen).
X_HAT, XDOT_HAT, X_INT_HAT = "x̂", "v̂", "∫x̂"
RMS_LABEL = f"{RMS_WINDOW[0]:g}–{RMS_WINDOW[1]:g} s"  # "0.5–2 s"
SETTLED_LABEL = f"t ≥ {SETTLED_FROM:g} s"
SETTLE_LABEL = f"{SETTLE_BAND * 1e3:g} mm"  # "1 mm"


def in_rms_window(t: np.ndarray) -> np.ndarray:
    """Where the times ``t`` in s lie inside :data:`RMS_WINDOW` (bool, the shape of ``t``)."""
    lo, hi = RMS_WINDOW
    t = np.asarray(t)
    return (t >= lo - _TIME_TOL) & (t <= hi + _TIME_TOL)


def settled(t: np.ndarray) -> np.ndarray:
    """Where the times ``t`` in s lie at or after :data:`SETTLED_FROM` (bool)."""
    return np.asarray(t) >= SETTLED_FROM - _TIME_TOL


def estimation_errors(x, xdot, x_int, est_x, est_xdot, est_x_int) -> dict[str, np.ndarray]:
    """True minus estimate: ``{"x_err": x − x̂, "xdot_err": ẋ − v̂, "x_int_err": ∫x − ∫x̂}``.

    Arrays of any one shape: (T,) for a trace, (n_runs,) for one step of a batch. In m, m/s, m*s.
    """
    return {
        "x_err": np.asarray(x) - est_x,
        "xdot_err": np.asarray(xdot) - est_xdot,
        "x_int_err": np.asarray(x_int) - est_x_int,
    }


@dataclass(frozen=True)
class RunErrors:
    """Every error series of one run, on its instants ``t`` (s), each of shape (T,).

    Estimation errors are NaN where no estimate existed (``valid`` False); ``bias_err`` is NaN
    where the bias was not estimated.
    """

    t: np.ndarray
    valid: np.ndarray  # bool: an estimate exists
    x_err: np.ndarray  # x − x̂, m
    xdot_err: np.ndarray  # ẋ − v̂, m/s
    x_int_err: np.ndarray  # ∫x − ∫x̂, m*s
    x0_err: np.ndarray  # x̂(0) − x(0), m
    xdot0_err: np.ndarray  # v̂(0) − ẋ(0), m/s
    tracking_err: np.ndarray  # x − x*, m
    xdot_tracking_err: np.ndarray  # ẋ − ẋ*, m/s
    x_int_tracking_err: np.ndarray  # ∫x − ∫x*, m*s
    bias_err: np.ndarray  # β̂ − β, m/s^2


def run_errors(trace) -> RunErrors:
    """The error series of a run.

    Parameters
    ----------
    trace
        A :class:`~accfb_mujoco.simulation.loop.Trace`, or any object with its arrays ``t``,
        ``x``, ``xdot``, ``x_int``, ``x_ref``, ``xdot_ref``, ``x_int_ref``, ``est_valid``,
        ``est_x``, ``est_xdot``, ``est_x_int``, ``est_x0``, ``est_xdot0``, ``est_bias``, the
        floats ``x0`` and ``xdot0``, and ``config`` (the true bias is
        ``config["scenario"]["accel_bias"]``, 0 if absent).
    """
    tr = trace
    valid = np.asarray(tr.est_valid, dtype=bool)
    err = estimation_errors(tr.x, tr.xdot, tr.x_int, tr.est_x, tr.est_xdot, tr.est_x_int)
    nan = np.full(np.shape(tr.t), np.nan)
    beta = float((tr.config or {}).get("scenario", {}).get("accel_bias", 0.0))
    has_bias = valid & np.isfinite(tr.est_bias)
    return RunErrors(
        t=np.asarray(tr.t),
        valid=valid,
        x_err=np.where(valid, err["x_err"], nan),
        xdot_err=np.where(valid, err["xdot_err"], nan),
        x_int_err=np.where(valid, err["x_int_err"], nan),
        x0_err=np.where(valid, np.asarray(tr.est_x0) - tr.x0, nan),
        xdot0_err=np.where(valid, np.asarray(tr.est_xdot0) - tr.xdot0, nan),
        tracking_err=np.asarray(tr.x) - tr.x_ref,
        xdot_tracking_err=np.asarray(tr.xdot) - tr.xdot_ref,
        x_int_tracking_err=np.asarray(tr.x_int) - tr.x_int_ref,
        bias_err=np.where(has_bias, np.asarray(tr.est_bias) - beta, nan),
    )


@dataclass(frozen=True)
class ErrorFigures:
    """Figures of one run (SI units): maxima over every estimate (t >= epsilon), RMS over
    :data:`RMS_WINDOW`, "settled" figures from :data:`SETTLED_FROM`."""

    max_x_err: float  # max |x - x_hat|, m
    max_xdot_err: float  # max |xdot - xdot_hat|, m/s
    max_x_int_err: float  # max |int x - int x_hat|, m*s
    max_x0_err: float  # max |x_hat(0) - x(0)|, m
    max_xdot0_err: float  # max |xdot_hat(0) - xdot(0)|, m/s
    rms_x_err: float  # m
    rms_xdot_err: float  # m/s
    rms_x_int_err: float  # m*s
    rms_x0_err: float  # m
    rms_xdot0_err: float  # m/s
    max_tracking_err: float  # max |x - x*| once settled, m
    final_tracking_err: float  # |x - x*| at the last sample, m
    first_estimate_time: float  # s
    max_x_err_settled: float  # max |x - x_hat| once settled, m
    settle_time: float  # s: from then on |x - x_hat| < SETTLE_BAND (inf if never)
    max_bias_err_settled: float  # max |beta_hat - beta| once settled, m/s^2 (nan: not estimated)

    def as_dict(self) -> dict:
        return asdict(self)


def _amax(e: np.ndarray) -> float:
    return float(np.max(np.abs(e))) if e.size else float("nan")


def _rms(t: np.ndarray, e: np.ndarray) -> float:
    sel = in_rms_window(t)
    return float(np.sqrt(np.mean(e[sel] ** 2))) if sel.any() else float("nan")


def settle_time(t: np.ndarray, x_err: np.ndarray) -> float:
    """Time in s from which |x − x̂| stays below :data:`SETTLE_BAND`; NaN counts as outside; inf if never."""
    outside = np.flatnonzero(~(np.abs(x_err) < SETTLE_BAND))
    if outside.size == 0:
        return float(t[0]) if t.size else float("inf")
    return float(t[outside[-1] + 1]) if outside[-1] + 1 < t.size else float("inf")


def error_figures(trace) -> ErrorFigures:
    """The figures of a run, from its trace (see :func:`run_errors`) or its :class:`RunErrors`."""
    e = trace if isinstance(trace, RunErrors) else run_errors(trace)
    v = e.valid
    tv = e.t[v]
    later = settled(tv)
    bias = np.isfinite(e.bias_err) & settled(e.t)
    return ErrorFigures(
        max_x_err=_amax(e.x_err[v]),
        max_xdot_err=_amax(e.xdot_err[v]),
        max_x_int_err=_amax(e.x_int_err[v]),
        max_x0_err=_amax(e.x0_err[v]),
        max_xdot0_err=_amax(e.xdot0_err[v]),
        rms_x_err=_rms(tv, e.x_err[v]),
        rms_xdot_err=_rms(tv, e.xdot_err[v]),
        rms_x_int_err=_rms(tv, e.x_int_err[v]),
        rms_x0_err=_rms(tv, e.x0_err[v]),
        rms_xdot0_err=_rms(tv, e.xdot0_err[v]),
        max_tracking_err=_amax(e.tracking_err[settled(e.t)]),
        final_tracking_err=float(abs(e.tracking_err[-1])),
        first_estimate_time=float(tv[0]) if tv.size else float("nan"),
        max_x_err_settled=_amax(e.x_err[v][later]),
        settle_time=settle_time(tv, e.x_err[v]),
        max_bias_err_settled=_amax(e.bias_err[bias]) if bias.any() else float("nan"),
    )


_ROWS = (
    (f"max abs(x − {X_HAT}) (m)", "max_x_err"),
    (f"max abs(ẋ − {XDOT_HAT}) (m/s)", "max_xdot_err"),
    (f"max abs(∫x − {X_INT_HAT}) (m·s)", "max_x_int_err"),
    (f"max abs({X_HAT}(0) − x(0)) (m)", "max_x0_err"),
    (f"max abs({XDOT_HAT}(0) − ẋ(0)) (m/s)", "max_xdot0_err"),
    (f"RMS x − {X_HAT}, {RMS_LABEL} (m)", "rms_x_err"),
    (f"RMS ẋ − {XDOT_HAT}, {RMS_LABEL} (m/s)", "rms_xdot_err"),
    (f"RMS ∫x − {X_INT_HAT}, {RMS_LABEL} (m·s)", "rms_x_int_err"),
    (f"RMS {X_HAT}(0) − x(0), {RMS_LABEL} (m)", "rms_x0_err"),
    (f"RMS {XDOT_HAT}(0) − ẋ(0), {RMS_LABEL} (m/s)", "rms_xdot0_err"),
    (f"max abs(x − {X_HAT}), {SETTLED_LABEL} (m)", "max_x_err_settled"),
    (f"abs(x − {X_HAT}) < {SETTLE_LABEL} from t = (s)", "settle_time"),
    (f"max abs(β̂ − β), {SETTLED_LABEL} (m/s²)", "max_bias_err_settled"),
    (f"max abs(x − x*), {SETTLED_LABEL} (m)", "max_tracking_err"),
    ("abs(x − x*) at the end (m)", "final_tracking_err"),
)


def markdown_table(runs: dict[str, ErrorFigures]) -> str:
    """A Markdown table with one column per run."""
    names = list(runs)
    lines = ["| figure | " + " | ".join(names) + " |", "|---|" + "---:|" * len(names)]
    for label, key in _ROWS:
        values = [getattr(runs[n], key) for n in names]
        if all(np.isnan(v) for v in values):
            continue
        cells = ["—" if np.isnan(v) else f"{v:.3f}" if key == "settle_time" else f"{v:.2e}" for v in values]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def rms_window_note(duration: float) -> str | None:
    """A warning when a run of ``duration`` s ends before the RMS interval starts (its RMS figures are NaN)."""
    if duration > RMS_WINDOW[0]:
        return None
    return (
        f"the runs last {duration:g} s and end before the RMS interval ({RMS_LABEL}) starts: "
        "the RMS figures are NaN (run longer than the interval's start for them)"
    )
