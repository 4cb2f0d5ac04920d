"""Monte Carlo statistics of the closed loop, computed while the batch streams by.

:class:`StreamingStats` observes :func:`accfb_mujoco.loop.run_batch` block by block (the loop
hands its instants over in blocks of a few dozen). For each signal it keeps, per time, the mean and
the 5th, 50th and 95th percentiles across runs, and per run the sum of squares over the RMS
interval (``metrics.RMS_WINDOW``). Memory grows with N + T, never with N x T.

Run:  accfb-mc --runs 1000 --noise-snr 25 --out recordings/mc.rrd
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .metrics import RMS_LABEL, X_HAT, X_INT_HAT, XDOT_HAT, estimation_errors, in_rms_window

QUANTILES = (5.0, 50.0, 95.0)
# The probabilities at which the first block's values set the histogram's bin edges: every 2 %,
# and every 0.1 % within 2.5 % of each wanted quantile (the first block's quantiles scatter by
# about sqrt(p (1 - p) / n) around the true ones: 0.7 % for p95 and 1000 runs).
EDGE_GRID = np.unique(np.clip(np.concatenate(
    [np.linspace(0.0, 1.0, 51)] + [np.linspace(q / 100 - 0.025, q / 100 + 0.025, 51) for q in QUANTILES]
), 0.0, 1.0))  # fmt: skip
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


def block_signals(block) -> dict[str, np.ndarray]:
    """The signals of a block of control instants, each (B, n_runs); estimate-based ones are NaN before eps."""
    f = block
    err = estimation_errors(f["x"], f["xdot"], f["x_int"], f["est_x"], f["est_xdot"], f["est_x_int"])
    return {
        "x_err": err["x_err"],
        "xdot_err": err["xdot_err"],
        "x_int_err": err["x_int_err"],
        "tracking_err": f["x"] - block.ref["x"][:, None],
        "x0_hat": f["est_x0"],
        "xdot0_hat": f["est_xdot0"],
    }


@dataclass
class McResult:
    """Statistics of a batch. ``bands[name]`` has rows mean, p5, p50, p95, each (T,), NaN where no
    run had a value; ``rms[name]`` is (n_runs,) over the RMS window; ``true`` holds x(0) and xdot(0).
    ``identification[name]`` (identifying runs only, else None) is each run's final identified
    mass (kg), damping (N*s/m) and stiffness (N/m), (n_runs,), NaN where none existed."""

    t: np.ndarray
    bands: dict[str, np.ndarray]
    rms: dict[str, np.ndarray]
    true: dict[str, float]
    config: dict
    identification: dict[str, np.ndarray] | None = None


class StreamingStats:
    """The observer: give it each block of instants (:meth:`take_block`); then :meth:`result`.

    The runs may come in several blocks of runs, each a batch of its own, in order: call
    :meth:`start_block` before each (a single batch of all ``n_runs`` needs no call). With one
    block the percentiles are exact; with several they come from the merged histograms described
    in the module docstring.
    """

    def __init__(self, n_runs: int, n_samples: int, x0: float, xdot0: float) -> None:
        self.n_runs, self.x0, self.xdot0 = n_runs, x0, xdot0
        self.t = np.zeros(n_samples)
        self.bands = {name: np.full((4, n_samples), np.nan) for name in SIGNALS}
        self._sq = {name: np.zeros(n_runs) for name in SIGNALS}
        # what each signal's RMS is taken against: the true initial state for x0_hat, xdot0_hat
        known = {"x0": x0, "xdot0": xdot0}
        self._truth = {name: known.get(RMS_OF.get(name), 0.0) for name in SIGNALS}
        self._count = 0
        self._first, self._size, self._index = 0, n_runs, 0  # the current block of runs
        self._merged = None  # per signal: sums, min, max, edges, counts over blocks (several blocks only)

    @staticmethod
    def bytes_needed(n_runs: int, n_samples: int, block_runs: int, block: int = 64) -> int:
        """Memory of the statistics, in bytes, for ``n_runs`` runs in blocks of ``block_runs``
        (``block``: the instants of a block of the loop, whose signals it computes at once)."""
        per_signal = 4 * 8 * n_samples + 8 * n_runs + 8 * block * block_runs  # bands, RMS sums, a block's signals
        if n_runs > block_runs:
            per_signal += n_samples * (8 * 3 + EDGE_GRID.size * 4 + (EDGE_GRID.size + 1) * 4)
        return len(SIGNALS) * per_signal + 8 * n_samples

    def start_block(self, first: int, size: int) -> None:
        """The next steps are those of runs ``first`` to ``first + size - 1``."""
        if self._index == 0 and size < self.n_runs and self._merged is None:
            T = self.t.size
            self._merged = {
                name: dict(sum=np.zeros(T), lo=np.full(T, np.inf), hi=np.full(T, -np.inf),
                           edges=np.zeros((T, EDGE_GRID.size), np.float32),
                           counts=np.zeros((T, EDGE_GRID.size + 1), np.int32))
                for name in SIGNALS
            }  # fmt: skip
        if first > 0:
            self._index += 1
        self._first, self._size = first, size

    def take_block(self, block) -> None:
        """Take a :class:`~accfb_mujoco.simulation.loop.StepBlock` of the current block of runs."""
        rows = block.k0 + np.arange(block.t.size)
        self.t[rows] = block.t
        signals = block_signals(block)
        runs = slice(self._first, self._first + self._size)
        sel = np.flatnonzero(in_rms_window(block.t) & block.valid)
        if sel.size:
            if self._index == 0:
                self._count += sel.size  # every block of runs sees the same instants
            for name, values in signals.items():
                # instant by instant, from the sum so far (cumsum adds in order): the same sums
                # whatever the blocks of runs or of instants
                sq = self._sq[name]
                terms = (values[sel] - self._truth[name]) ** 2
                sq[runs] = np.cumsum(np.concatenate([sq[None, runs], terms]), axis=0)[-1]
        self._bands(rows, signals)

    def _bands(self, rows: np.ndarray, signals: dict) -> None:
        """Per instant: the mean and the percentiles across runs (or their merged histograms).

        Instants without an estimate (NaN) give NaN, as the bands start."""
        if self._merged is None:  # every signal at once: (signals, B, runs)
            stacked = np.stack([signals[name] for name in SIGNALS])
            mean, pct = stacked.mean(axis=2), np.percentile(stacked, QUANTILES, axis=2)
            for i, name in enumerate(SIGNALS):
                self.bands[name][0, rows] = mean[i]
                self.bands[name][1:, rows] = pct[:, i]
            return
        for name, block in signals.items():
            has = ~np.isnan(block[:, 0])  # estimates exist for all runs or none
            if not has.any():
                continue
            b, at = block[has], rows[has]
            m = self._merged[name]
            m["sum"][at] += b.sum(axis=1)
            m["lo"][at] = np.minimum(m["lo"][at], b.min(axis=1))
            m["hi"][at] = np.maximum(m["hi"][at], b.max(axis=1))
            if self._index == 0:
                m["edges"][at] = np.quantile(b, EDGE_GRID, axis=1).T.astype(np.float32)
            edges = m["edges"][at].astype(float)
            for r, k in enumerate(at):
                idx = np.searchsorted(edges[r], b[r], side="right")
                m["counts"][k] += np.bincount(idx, minlength=EDGE_GRID.size + 1).astype(np.int32)

    def _merge(self) -> dict:
        """Fill the bands from the merged histograms; return the largest error bound per signal and row."""
        bounds = {}
        n = self.n_runs
        for name, m in self._merged.items():
            have = np.flatnonzero(m["counts"].sum(axis=1) == n)
            band = self.bands[name]
            band[0, have] = m["sum"][have] / n
            bounds[name] = {}
            for row, q in enumerate(QUANTILES, start=1):
                value, bound = _histogram_quantile(m, have, q, n)
                band[row, have] = value
                bounds[name][f"p{q:g}"] = float(bound.max()) if bound.size else 0.0
        return bounds

    def result(self, config: dict) -> McResult:
        count = max(self._count, 1)
        rms = {name: np.sqrt(sq / count) for name, sq in self._sq.items()}
        config = dict(config)
        if self._merged is not None:
            config["band_error_bound"] = self._merge()
            config["band_method"] = "histogram merged over blocks of runs, edges from the first block's quantiles"
        else:
            config["band_method"] = "exact percentiles across all runs"
        return McResult(t=self.t, bands=self.bands, rms=rms, true={"x0": self.x0, "xdot0": self.xdot0}, config=config)


def _histogram_quantile(m: dict, rows: np.ndarray, q: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """numpy's linear-interpolation percentile ``q`` of the n counted values at each row, and its error bound.

    Order statistic j lies in the bin where the cumulative count first exceeds j; within the bin it
    is placed by its rank, uniformly. The true value lies between the bin's edges (the tracked
    minimum and maximum close the outer bins), so the bin's width bounds the error.
    """
    edges = m["edges"][rows].astype(float)
    counts = m["counts"][rows].astype(np.int64)
    lower = np.concatenate([m["lo"][rows, None], edges], axis=1)  # bin i spans [lower[i], upper[i]]
    upper = np.concatenate([edges, m["hi"][rows, None]], axis=1)
    cum = np.cumsum(counts, axis=1)
    r = q / 100 * (n - 1)
    j0 = int(np.floor(r))
    out, width = [], []
    for j in (j0, min(j0 + 1, n - 1)):
        b = np.argmax(cum > j, axis=1)  # the bin holding order statistic j
        pick = np.arange(rows.size)
        c, start = counts[pick, b], cum[pick, b] - counts[pick, b]
        lo, hi = lower[pick, b], upper[pick, b]
        out.append(lo + (hi - lo) * (j - start + 0.5) / c)
        width.append((lo, hi))
    f = r - j0
    value = (1 - f) * out[0] + f * out[1]
    bound = np.maximum(width[1][1] - value, value - width[0][0])  # the true value lies in [lo_j0, hi_j0+1]
    return value, bound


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
