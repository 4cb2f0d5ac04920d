"""Monte Carlo statistics of the closed loop, computed while the batch streams by.

:class:`StreamingStats` observes :func:`accfb_mujoco.loop.run_batch` step by step. For each
signal it keeps, per time, the mean and the 5th, 50th and 95th percentiles across runs, and per
run the sum of squares over the RMS interval (``metrics.RMS_WINDOW``). Samples are buffered in blocks of a few
hundred instants, so memory grows with N + T, never with N x T.

Run:  accfb-mc --runs 1000 --noise-snr 25 --out recordings/mc.rrd
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .metrics import RMS_LABEL, X_HAT, X_INT_HAT, XDOT_HAT, estimation_errors, in_rms_window

QUANTILES = (5.0, 50.0, 95.0)
# signal name -> (label, unit)
SIGNALS = {
    "x_err": (f"position estimation error x − {X_HAT}", "m"),
    "xdot_err": (f"velocity estimation error ẋ − {XDOT_HAT}", "m/s"),
    "x_int_err": (f"integral estimation error ∫x − {X_INT_HAT}", "m·s"),
    "tracking_err": ("position tracking error x − x*", "m"),
    "x0_hat": (f"estimated initial position {X_HAT}(0)", "m"),
    "xdot0_hat": (f"estimated initial velocity {XDOT_HAT}(0)", "m/s"),
}
# the RMS of x0_hat and xdot0_hat is taken of their errors against the true initial state
RMS_OF = {"x0_hat": "x0", "xdot0_hat": "xdot0"}


def step_signals(step) -> dict[str, np.ndarray]:
    """The signals of one control instant, each (n_runs,); estimate-based ones are NaN before eps."""
    e = step.est
    nan = np.full(step.x.shape, np.nan)
    err = {} if e is None else estimation_errors(step.x, step.xdot, step.x_int, e.x, e.xdot, e.x_int)
    return {
        "x_err": err.get("x_err", nan),
        "xdot_err": err.get("xdot_err", nan),
        "x_int_err": err.get("x_int_err", nan),
        "tracking_err": step.x - step.ref.x,
        "x0_hat": nan if e is None else np.asarray(e.x0, dtype=float),
        "xdot0_hat": nan if e is None else np.asarray(e.xdot0, dtype=float),
    }


@dataclass
class McResult:
    """Statistics of a batch. ``bands[name]`` has rows mean, p5, p50, p95, each (T,), NaN where no
    run had a value; ``rms[name]`` is (n_runs,) over the RMS window; ``true`` holds x(0) and xdot(0)."""

    t: np.ndarray
    bands: dict[str, np.ndarray]
    rms: dict[str, np.ndarray]
    true: dict[str, float]
    config: dict


class StreamingStats:
    """The observer: call with each :class:`~accfb_mujoco.loop.Step`; then :meth:`result`."""

    def __init__(self, n_runs: int, n_samples: int, x0: float, xdot0: float, block: int = 256) -> None:
        self.n_runs, self.x0, self.xdot0 = n_runs, x0, xdot0
        self.t = np.zeros(n_samples)
        self.bands = {name: np.full((4, n_samples), np.nan) for name in SIGNALS}
        self._sq = {name: np.zeros(n_runs) for name in SIGNALS}
        # what each signal's RMS is taken against: the true initial state for x0_hat, xdot0_hat
        known = {"x0": x0, "xdot0": xdot0}
        self._truth = {name: known.get(RMS_OF.get(name), 0.0) for name in SIGNALS}
        self._count = 0
        self._block = block
        self._buf = {name: np.empty((block, n_runs)) for name in SIGNALS}
        self._rows: list[int] = []

    def __call__(self, step) -> None:
        self.t[step.k] = step.t
        signals = step_signals(step)
        j = len(self._rows)
        for name, values in signals.items():
            self._buf[name][j] = values
        self._rows.append(step.k)
        if in_rms_window(step.t) and step.est is not None:
            self._count += 1
            for name, values in signals.items():
                self._sq[name] += (values - self._truth[name]) ** 2
        if len(self._rows) == self._block:
            self._flush()

    def _flush(self) -> None:
        rows = np.array(self._rows)
        n = rows.size
        if n == 0:
            return
        for name, buf in self._buf.items():
            block = buf[:n]
            has = ~np.isnan(block[:, 0])  # estimates exist for all runs or none
            if has.any():
                b = block[has]
                self.bands[name][0, rows[has]] = b.mean(axis=1)
                self.bands[name][1:, rows[has]] = np.percentile(b, QUANTILES, axis=1)
        self._rows = []

    def result(self, config: dict) -> McResult:
        self._flush()
        count = max(self._count, 1)
        rms = {name: np.sqrt(sq / count) for name, sq in self._sq.items()}
        return McResult(t=self.t, bands=self.bands, rms=rms, true={"x0": self.x0, "xdot0": self.xdot0}, config=config)


def rms_label(signal: str) -> str:
    """What the RMS of a signal is taken of: its label, with the initial-state estimates against the truth."""
    label = SIGNALS[signal][0]
    if signal not in RMS_OF:
        return label
    label = label.replace("estimated ", "")
    return label.replace(f"{X_HAT}(0)", f"{X_HAT}(0) − x(0)").replace(f"{XDOT_HAT}(0)", f"{XDOT_HAT}(0) − ẋ(0)")


def rms_table(results: dict[str, McResult]) -> str:
    """Markdown: median, p95 and mean of the per-run RMS over the RMS window, one column group per result."""
    names = list(results)
    head = f"| RMS over {RMS_LABEL} | " + " | ".join(f"{n}: median | {n}: p95 | {n}: mean" for n in names) + " |"
    lines = [head, "|---|" + "---:|" * (3 * len(names))]
    for signal, (_, unit) in SIGNALS.items():
        text = rms_label(signal)
        cells = []
        for n in names:
            r = results[n].rms[signal]
            cells += [f"{np.median(r):.2e}", f"{np.percentile(r, 95):.2e}", f"{np.mean(r):.2e}"]
        lines.append(f"| {text} ({unit}) | " + " | ".join(cells) + " |")
    return "\n".join(lines)
