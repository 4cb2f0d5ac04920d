"""Error figures of a run, computed from its series (a trace's or a recording read back).

Both :func:`accfb_mujoco.recording.series_of` (in memory) and
:func:`accfb_mujoco.recording.load` (from an .rrd file) give ``{entity path: (t, values)}``;
:func:`error_figures` takes either, so the printed table and the tests use one definition.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

P = "panels/"
RMS_WINDOW = (0.5, 2.0)  # s: the interval of the RMS figures
TRACKING_FROM = 0.5  # s: start of the max tracking-error figure
SETTLED_FROM = 0.5  # s: start of the "after settling" figures
SETTLE_BAND = 1e-3  # m: the position error band of the settling time
BIAS = "estimator/bias_estimate"
BIAS_TRUE = "estimator/bias_true"


@dataclass(frozen=True)
class ErrorFigures:
    """Figures of one run (SI units). Maxima over every estimate (t >= epsilon); RMS over 0.5-2 s."""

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
    max_tracking_err: float  # max |x - x*| for t >= 0.5 s, m
    final_tracking_err: float  # |x - x*| at the last sample, m
    first_estimate_time: float  # s
    max_x_err_settled: float  # max |x - x_hat| for t >= 0.5 s, m
    settle_time: float  # s: from then on |x - x_hat| < 1e-3 m (inf if never)
    max_bias_err_settled: float  # max |beta_hat - beta| for t >= 0.5 s, m/s^2 (nan: not estimated)

    def as_dict(self) -> dict:
        return asdict(self)


def _rms(t: np.ndarray, e: np.ndarray) -> float:
    lo, hi = RMS_WINDOW
    sel = (t >= lo - 1e-12) & (t <= hi + 1e-12)
    return float(np.sqrt(np.mean(e[sel] ** 2))) if sel.any() else float("nan")


def error_figures(series: dict[str, tuple[np.ndarray, np.ndarray]]) -> ErrorFigures:
    """The figures of a run from its series, keyed as in :mod:`accfb_mujoco.recording`."""
    ex = series[P + "05_position_estimation_error/error"]
    ev = series[P + "08_velocity_estimation_error/error"]
    ei = series[P + "02_integral_estimation_error/error"]
    tx0, x0_hat = series[P + "11_initial_position_estimate/estimate"]
    tv0, v0_hat = series[P + "12_initial_velocity_estimate/estimate"]
    x0 = series[P + "11_initial_position_estimate/true"][1][0]
    v0 = series[P + "12_initial_velocity_estimate/true"][1][0]
    tt, et = series[P + "06_position_tracking_error/error"]

    def amax(e: np.ndarray) -> float:
        return float(np.max(np.abs(e))) if e.size else float("nan")

    settled = ex[0] >= SETTLED_FROM - 1e-12
    outside = np.flatnonzero(np.abs(ex[1]) >= SETTLE_BAND)
    if outside.size == 0:
        settle = float(ex[0][0]) if ex[0].size else float("inf")
    else:
        settle = float(ex[0][outside[-1] + 1]) if outside[-1] + 1 < ex[0].size else float("inf")
    bias_err = float("nan")
    if BIAS in series:
        tb, b_hat = series[BIAS]
        bias_err = amax((b_hat - series[BIAS_TRUE][1][0])[tb >= SETTLED_FROM - 1e-12])

    return ErrorFigures(
        max_x_err=amax(ex[1]),
        max_xdot_err=amax(ev[1]),
        max_x_int_err=amax(ei[1]),
        max_x0_err=amax(x0_hat - x0),
        max_xdot0_err=amax(v0_hat - v0),
        rms_x_err=_rms(*ex),
        rms_xdot_err=_rms(*ev),
        rms_x_int_err=_rms(*ei),
        rms_x0_err=_rms(tx0, x0_hat - x0),
        rms_xdot0_err=_rms(tv0, v0_hat - v0),
        max_tracking_err=amax(et[tt >= TRACKING_FROM - 1e-12]),
        final_tracking_err=float(abs(et[-1])),
        first_estimate_time=float(ex[0][0]) if ex[0].size else float("nan"),
        max_x_err_settled=amax(ex[1][settled]),
        settle_time=settle,
        max_bias_err_settled=bias_err,
    )


_ROWS = (
    ("max abs(x − x̂) (m)", "max_x_err"),
    ("max abs(ẋ − x̂̇) (m/s)", "max_xdot_err"),
    ("max abs(∫x − ∫x̂) (m·s)", "max_x_int_err"),
    ("max abs(x̂(0) − x(0)) (m)", "max_x0_err"),
    ("max abs(x̂̇(0) − ẋ(0)) (m/s)", "max_xdot0_err"),
    ("RMS x − x̂, 0.5–2 s (m)", "rms_x_err"),
    ("RMS ẋ − x̂̇, 0.5–2 s (m/s)", "rms_xdot_err"),
    ("RMS ∫x − ∫x̂, 0.5–2 s (m·s)", "rms_x_int_err"),
    ("RMS x̂(0) − x(0), 0.5–2 s (m)", "rms_x0_err"),
    ("RMS x̂̇(0) − ẋ(0), 0.5–2 s (m/s)", "rms_xdot0_err"),
    ("max abs(x − x̂), t ≥ 0.5 s (m)", "max_x_err_settled"),
    ("abs(x − x̂) < 1 mm from t = (s)", "settle_time"),
    ("max abs(β̂ − β), t ≥ 0.5 s (m/s²)", "max_bias_err_settled"),
    ("max abs(x − x*), t ≥ 0.5 s (m)", "max_tracking_err"),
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
