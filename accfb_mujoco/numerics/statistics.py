"""Monte Carlo statistics of the closed loop, computed while the batch streams by.

:class:`StreamingStats` observes :func:`accfb_mujoco.simulation.loop.run_batch` block by block (the loop
hands its instants over in blocks of a few dozen), or any loop step by step. For each signal it
keeps, per time, the mean and the 5th, 50th and 95th percentiles across runs, and per run the sum
of squares over the instants of the RMS interval (``metrics.RMS_WINDOW``) at which that run has an
estimate (with eps "auto" they differ from run to run, :class:`RunRms`). Samples are taken in blocks of a few
dozen instants, so memory grows with N + T, never with N x T. With eps "auto" an instant's bands (and
error-bar sums) are over the runs with an estimate there, drawn where at least :data:`BAND_MIN_SHARE`
of the runs have one; a fixed eps gives every run an estimate or none, and its bands are over all.

With error bars (blocks that carry the estimator's predicted standard deviations, see
:data:`ERROR_BARS_OF`; a chain's for every cart), it also sums per instant each signal's predicted
sigma over the runs, counts the runs whose error lies within their own ±2 sigma and the runs
counted, and sums the errors and their squares (the empirical standard deviation across runs):
:attr:`McResult.predicted_std`, :attr:`McResult.coverage` and :attr:`McResult.empirical_std`
(:func:`bars_result`). Sums per instant over the runs: the same whatever the blocks of instants;
the counts exact whatever the blocks of runs. A block of runs run elsewhere hands on its sums
(:meth:`StreamingStats.bars`), which :func:`merge_bars` adds: in block order, the same bits as
one process running the same blocks.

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
EDGE_GRID = np.unique(
    np.clip(
        np.concatenate(
            [np.linspace(0.0, 1.0, 51)] + [np.linspace(q / 100 - 0.025, q / 100 + 0.025, 51) for q in QUANTILES]
        ),
        0.0,
        1.0,
    )
)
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
# the signals that have a predicted standard deviation: the loop's field of it (a StepBlock's)
ERROR_BARS_OF = {
    "x_err": "est_x_std",
    "xdot_err": "est_xdot_std",
    "x_int_err": "est_x_int_std",
    "x0_hat": "est_x0_std",
    "xdot0_hat": "est_xdot0_std",
}
RATIO_AT = 0.5  # s: the instant of the printed ratio of the empirical to the predicted standard deviation
# eps "auto": the bands over time (and the error bars' mean, coverage and spread) at an instant are over the
# runs that have an estimate there, drawn where at least this share of the runs has one (a fixed eps: all
# runs have one or none, and the bands are over all of them, as ever)
BAND_MIN_SHARE = 0.5


def band_min_runs(n_runs: int) -> int:
    """eps "auto": the runs with an estimate an instant needs for its bands, ``BAND_MIN_SHARE`` of ``n_runs``."""
    return max(1, int(np.ceil(BAND_MIN_SHARE * n_runs)))


def _named(per_cart: dict[str, np.ndarray], joints) -> dict[str, np.ndarray]:
    """Per-cart signals (..., c) by name: the slider's names of cart 0 (``joints`` None), else
    ``<joint>/<signal>`` for every cart, carts in the model's order."""
    if joints is None:
        return {name: values[..., 0] for name, values in per_cart.items()}
    return {f"{j}/{name}": per_cart[name][..., k] for k, j in enumerate(joints) for name in SIGNALS}


def step_signals(step, joints=None) -> dict[str, np.ndarray]:
    """The signals of one control instant (a loop's Step), each (n_runs,); estimate-based ones are
    NaN before eps. ``joints`` None: the slider's :data:`SIGNALS` of its one cart; else every
    cart's, named ``<joint>/<signal>``."""
    e = step.est
    nan = np.full(step.x.shape, np.nan)
    err = {} if e is None else estimation_errors(step.x, step.xdot, step.x_int, e.x, e.xdot, e.x_int)
    per_cart = {
        "x_err": err.get("x_err", nan),
        "xdot_err": err.get("xdot_err", nan),
        "x_int_err": err.get("x_int_err", nan),
        "tracking_err": step.x - step.ref.x,
        "x0_hat": nan if e is None else np.asarray(e.x0, dtype=float),
        "xdot0_hat": nan if e is None else np.asarray(e.xdot0, dtype=float),
    }
    return _named(per_cart, joints)


def block_signals(block, joints=None) -> dict[str, np.ndarray]:
    """The signals over a block of instants (a loop's StepBlock), each (B, n_runs); estimate-based
    ones are NaN before eps. The same values as :func:`step_signals`, instant by instant.

    Cart by cart, on the block's columns (B, n_runs) of that cart (``block.column``)."""
    out = {}
    for k, prefix in [(0, "")] if joints is None else [(k, f"{j}/") for k, j in enumerate(joints)]:

        def col(name: str, k=k) -> np.ndarray:
            return block.column(name, k)

        x = col("x")
        err = estimation_errors(x, col("xdot"), col("x_int"), col("est_x"), col("est_xdot"), col("est_x_int"))
        out |= {
            f"{prefix}x_err": err["x_err"],
            f"{prefix}xdot_err": err["xdot_err"],
            f"{prefix}x_int_err": err["x_int_err"],
            f"{prefix}tracking_err": x - block.ref["x"][:, k, None],
            f"{prefix}x0_hat": col("est_x0"),
            f"{prefix}xdot0_hat": col("est_xdot0"),
        }
    return out


@dataclass
class McResult:
    """Statistics of a batch. ``bands[name]`` has rows mean, p5, p50, p95, each (T,), NaN where no
    run had a value; ``rms[name]`` is (n_runs,) over the RMS window; ``true`` holds x(0) and xdot(0)
    (for the slider's signals; for other signals, the value each signal's RMS is taken against).
    ``identification[name]`` (identifying runs only, else None) is each run's final identified
    mass (kg), damping (N*s/m) and stiffness (N/m), (n_runs,), NaN where none existed."""

    t: np.ndarray
    bands: dict[str, np.ndarray]
    rms: dict[str, np.ndarray]
    true: dict[str, float]
    config: dict
    identification: dict[str, np.ndarray] | None = None
    # a Monte Carlo split over processes keeps no per-run arrays (``rms`` is None): per signal, the
    # (median, p5, p95, mean) of its per-run RMS from merged histograms (see ``config["rms_error_bound"]``)
    rms_summary: dict[str, tuple[float, float, float, float]] | None = None
    # with error bars: per signal that has one, the predicted standard deviation averaged over the
    # runs, and the fraction of the runs inside their own ±2 predicted sigma, each (T,), NaN where no
    # run had an estimate (eps "auto": over the runs with one, where at least config["band_min_runs"] have)
    predicted_std: dict[str, np.ndarray] | None = None
    coverage: dict[str, np.ndarray] | None = None
    # with error bars: the standard deviation of each signal's error across the runs (T,) (ddof 1)
    empirical_std: dict[str, np.ndarray] | None = None
    # per run, the instants of the RMS window at which it had an estimate (n_runs,): its RMS is over
    # them; 0 for a run without a figure (eps "auto"). None when split (``config["rms_runs"]``)
    rms_counts: np.ndarray | None = None
    # eps "auto" with error bars: per signal, the runs with an estimate at each instant (T,), over which
    # predicted_std, coverage and empirical_std are; None otherwise (every run, where drawn)
    bar_runs: dict[str, np.ndarray] | None = None

    def rms_runs(self) -> tuple[int, int]:
        """(runs with a per-run RMS, runs): a run without an estimate in the RMS window has none."""
        n = int(self.config.get("n_runs", 0)) if self.rms is None else next(iter(self.rms.values())).size
        if self.rms_counts is None:
            return int(self.config.get("rms_runs", n)), n
        return int(np.count_nonzero(self.rms_counts)), int(self.rms_counts.size)

    def runs_with_rms(self) -> np.ndarray:
        """The numbers of the runs that have a per-run RMS (in order; every run's when ``rms_counts`` is None)."""
        if self.rms_counts is None:
            return np.arange(next(iter(self.rms.values())).size)
        return np.flatnonzero(self.rms_counts > 0)

    def rms_runs_label(self) -> str:
        """Which runs a per-run RMS chart shows: ``runs 0–19``, else ``17 of 20 runs: those with an
        estimate`` in the window (eps "auto"; a run without one has no bar), or ``none of 20 runs has an estimate``."""
        have, n = self.rms_runs()
        if have == n:
            return f"runs 0–{n - 1}"
        return f"none of {n} runs has an estimate" if have == 0 else f"{have} of {n} runs: those with an estimate"

    def rms_statistics(self, signal: str) -> tuple[float, float, float, float]:
        """(median, p5, p95, mean) of the per-run RMS of ``signal`` over the runs that have one (see
        :meth:`rms_runs`), NaN when none has: exact from ``rms``, else ``rms_summary``."""
        if self.rms is None:
            return self.rms_summary[signal]
        r = self.rms[signal]
        if self.rms_counts is not None and not np.all(self.rms_counts > 0):
            r = r[self.rms_counts > 0]  # a run without an estimate in the window has no figure
            if r.size == 0:
                return (np.nan,) * 4
        return float(np.median(r)), float(np.percentile(r, 5)), float(np.percentile(r, 95)), float(np.mean(r))


def slider_truths(x0: float | None, xdot0: float | None) -> dict[str, float]:
    """What each slider signal's RMS is taken against: the true initial state for x0_hat, xdot0_hat, else 0."""
    known = {"x0": x0, "xdot0": xdot0}
    return {name: known.get(RMS_OF.get(name), 0.0) for name in SIGNALS}


class RunRms:
    """Each run's RMS of every signal over the RMS window: call with each step, then :meth:`result`.

    The per-run half of :class:`StreamingStats`, alone: what a sweep keeps of a run. Run j's RMS
    depends on run j's samples only, so it is the same in any batch or block of runs. ``signals``
    maps each name to what its RMS is taken against (default: the slider's, from x0 and xdot0).

    Run j's RMS of a signal is over the instants of the RMS window at which run j has an estimate,
    the tracking error's too: :attr:`count` (n_runs,) counts them per run. With a fixed eps every
    run has an estimate at the same instants (every instant of the window from eps on). With
    ``gated`` (eps "auto": the gate withholds a run's estimate, NaN, while its predicted position
    std is above max_std) a run has an estimate where its estimated position is a number; a run
    with no such instant has no figure (NaN, :meth:`result`).
    """

    def __init__(
        self,
        n_runs: int,
        x0: float | None = None,
        xdot0: float | None = None,
        *,
        signals: dict[str, float] | None = None,
        gated: bool = False,
    ) -> None:
        self._truth = dict(slider_truths(x0, xdot0) if signals is None else signals)
        self._sq = {name: np.zeros(n_runs) for name in self._truth}
        self.count = np.zeros(n_runs, dtype=np.int64)  # per run: the instants in the RMS window with an estimate
        self.gated = gated

    def add(self, signals: dict[str, np.ndarray], runs: slice = slice(None), has: np.ndarray | None = None) -> None:
        """Add one instant of the RMS window: ``signals`` (from :func:`step_signals`) of the runs
        ``runs``; ``has`` (runs,) the runs that have an estimate there (None: every run)."""
        if has is None:
            self.count[runs] += 1
            for name, values in signals.items():
                self._sq[name][runs] += (values - self._truth[name]) ** 2
            return
        self.count[runs] += has
        for name, values in signals.items():
            self._sq[name][runs] += np.where(has, (values - self._truth[name]) ** 2, 0.0)  # + 0.0: the same bits

    def add_rows(
        self,
        signals: dict[str, np.ndarray],
        rows: np.ndarray,
        runs: slice = slice(None),
        has: np.ndarray | None = None,
    ) -> None:
        """:meth:`add` for the instants ``rows`` of a block of ``signals`` (B, runs): the same sums,
        instant by instant from the sum so far (cumsum adds in order). ``has`` (rows, runs): which
        runs have an estimate at each of ``rows`` (None: every run); a term without is 0.0, which
        leaves the sum's bits as they are."""
        self.count[runs] += rows.size if has is None else has.sum(axis=0)
        for name, values in signals.items():
            sq = self._sq[name]
            terms = (values[rows] - self._truth[name]) ** 2
            if has is not None:
                terms = np.where(has, terms, 0.0)
            sq[runs] = np.cumsum(np.concatenate([sq[None, runs], terms]), axis=0)[-1]

    def __call__(self, step) -> None:
        """The slider's observer: the instants of ``metrics.RMS_WINDOW`` that have an estimate."""
        if in_rms_window(step.t) and step.est is not None:
            self.add(step_signals(step), has=step_has_estimate(step) if self.gated else None)

    def result(self) -> dict[str, np.ndarray]:
        """Per signal, (n_runs,) RMS over each run's instants added; NaN for a run that had none (a
        run shorter than the window, or eps "auto" without an estimate in it): the figure does not
        exist (a zero would read as a perfect estimate)."""
        n = self.count
        if np.all(n > 0):
            return {name: np.sqrt(sq / n) for name, sq in self._sq.items()}
        with np.errstate(invalid="ignore", divide="ignore"):
            return {name: np.where(n > 0, np.sqrt(sq / n), np.nan) for name, sq in self._sq.items()}


def step_has_estimate(step) -> np.ndarray:
    """eps "auto": the runs (n_runs,) whose estimate the gate used at a step (its position a number)."""
    x = np.asarray(step.est.x, dtype=float)
    return ~np.isnan(x if x.ndim == 1 else x[:, 0])


def block_has_estimate(block, rows: np.ndarray) -> np.ndarray:
    """eps "auto": at the instants ``rows`` of a StepBlock, the runs (rows, R) whose estimate the
    gate used (cart 0's estimated position a number: the gate is one per run, over its carts)."""
    return ~np.isnan(block.column("est_x", 0)[rows])


class StreamingStats:
    """The observer: call with each :class:`~accfb_mujoco.simulation.loop.Step` of a loop, or give it
    the slider loop's blocks (:meth:`take_block`, the same statistics); then :meth:`result`.

    The runs may come in several blocks of runs, each a batch of its own, in order: call
    :meth:`start_block` before each (a single batch of all ``n_runs`` needs no call). With one
    block the percentiles are exact; with several they come from the merged histograms described
    in the module docstring.

    By default the signals are the slider's :data:`SIGNALS`, taken from each step by
    :func:`step_signals`, with the RMS over ``metrics.RMS_WINDOW``. A chain passes its own:
    ``signals`` maps each name to the value its RMS is taken against (0 for an error, the truth for
    an estimated initial state), ``joints`` its carts' names (the signals ``<joint>/<signal>`` of
    :func:`step_signals` and :func:`block_signals`), and ``rms_window`` the RMS interval (lo, hi)
    in s. ``extract(step)``, instead, returns each signal's (n_runs,) values at a step (NaN for all
    runs where it has none): such statistics take steps only.

    ``histograms`` asks for the histogram method even for one block: one block of a Monte Carlo
    split over processes, whose edges (``edges``, per signal) come from its first block.

    ``gated`` (eps "auto"): whether a run has an estimate is read per run (:class:`RunRms`): each
    run's RMS is over the instants of the window at which it has one.
    """

    def __init__(
        self,
        n_runs: int,
        n_samples: int,
        x0: float | None = None,
        xdot0: float | None = None,
        block: int = 64,
        *,
        signals: dict[str, float] | None = None,
        extract=None,
        joints=None,
        rms_window: tuple[float, float] | None = None,
        histograms: bool = False,
        edges: dict[str, np.ndarray] | None = None,
        gated: bool = False,
    ) -> None:
        self.n_runs, self.x0, self.xdot0 = n_runs, x0, xdot0
        if signals is None:
            signals = slider_truths(x0, xdot0)
            self._true = {"x0": x0, "xdot0": xdot0}
        else:
            self._true = dict(signals)
        self._joints = None if joints is None else tuple(joints)
        self._extract = extract or (step_signals if joints is None else (lambda step: step_signals(step, self._joints)))
        self._custom = extract is not None
        if rms_window is None:
            self._in_window = in_rms_window
        else:
            lo, hi = rms_window
            self._in_window = lambda t: lo - 1e-12 <= t <= hi + 1e-12
        self.rms_window = rms_window
        self.t = np.zeros(n_samples)
        self.bands = {name: np.full((4, n_samples), np.nan) for name in signals}
        self._rms = RunRms(n_runs, signals=signals, gated=gated)
        self._block = block
        self._first, self._size, self._index = 0, n_runs, 0  # the current block of runs
        self._buf: dict[str, np.ndarray] = {}
        self._rows: list[int] = []
        # per signal: sums, min, max, edges, counts over blocks (several blocks, or asked for)
        self._merged = new_histograms(n_samples, self.bands) if histograms else None
        self._set_edges = edges is None
        for name, e in (edges or {}).items():
            self._merged[name]["edges"][:] = e
        self._truths = dict(signals)  # what each signal's error is taken against (its RMS' truth)
        self._bars: dict[str, dict[str, np.ndarray]] | None = None  # the error bars' sums, once a block has them

    @staticmethod
    def bytes_needed(
        n_runs: int,
        n_samples: int,
        block_runs: int,
        block: int = 64,
        n_signals: int = len(SIGNALS),
        error_bars: bool = True,
    ) -> int:
        """Memory of the statistics in bytes: ``n_runs`` runs in blocks of ``block_runs``, ``n_signals`` signals
        (the slider's :data:`SIGNALS`, or a chain's, as many per cart); with ``error_bars`` (a noisy run's, by
        default: an upper bound) the ±2σ sums of :func:`new_bars` too, 40 bytes per instant for each signal
        with a predicted sigma (:data:`ERROR_BARS_OF`, per cart)."""
        per_signal = 4 * 8 * n_samples + 8 * n_runs + 8 * block * block_runs  # bands, RMS sums, buffer
        if n_runs > block_runs:
            per_signal += n_samples * (8 * 3 + EDGE_GRID.size * 4 + (EDGE_GRID.size + 1) * 4)
        need = n_signals * per_signal + 8 * n_samples
        if error_bars:  # the sums of sigma, the error, its square (float64); inside and runs (int64)
            carts = -(-n_signals // len(SIGNALS))
            need += carts * len(ERROR_BARS_OF) * n_samples * (3 * 8 + 2 * 8)
        return need

    def start_block(self, first: int, size: int) -> None:
        """The next steps are those of runs ``first`` to ``first + size - 1``."""
        self._flush()
        if self._index == 0 and size < self.n_runs and self._merged is None:
            self._merged = new_histograms(self.t.size, self.bands)
        if first > 0:
            self._index += 1
        self._first, self._size = first, size
        self._buf = {}

    def __call__(self, step) -> None:
        self.t[step.k] = step.t
        signals = self._extract(step)
        if not self._buf:
            self._buf = {name: np.empty((self._block, self._size)) for name in self.bands}
        j = len(self._rows)
        for name, values in signals.items():
            self._buf[name][j] = values
        self._rows.append(step.k)
        if self._in_window(step.t) and step.est is not None:
            has = step_has_estimate(step) if self._rms.gated else None
            self._rms.add(signals, slice(self._first, self._first + self._size), has)
        if len(self._rows) == self._block:
            self._flush()

    def take_block(self, block) -> None:
        """Take a :class:`~accfb_mujoco.simulation.loop.StepBlock` of the current block of runs: the
        same statistics as its steps one by one."""
        if self._custom:
            raise TypeError("statistics of a custom extract take the loop's steps, not its blocks")
        rows = block.k0 + np.arange(block.t.size)
        self.t[rows] = block.t
        signals = block_signals(block, self._joints)
        window = np.array([self._in_window(t) for t in block.t.tolist()], dtype=bool)
        runs = slice(self._first, self._first + self._size)
        at = np.flatnonzero(window & block.valid)
        self._rms.add_rows(signals, at, runs, block_has_estimate(block, at) if self._rms.gated else None)
        self._bands(rows, signals)
        if block.error_bars:
            self._error_bars(rows, signals, block)

    def _error_bars(self, rows: np.ndarray, signals: dict[str, np.ndarray], block) -> None:
        """Per instant ``rows`` with an estimate, over the block's runs, for every cart: the sum of each
        signal's predicted sigma, the count of runs within ±2 sigma and of the runs, the sums of the
        error and its square."""
        carts = [(0, "")] if self._joints is None else [(k, f"{j}/") for k, j in enumerate(self._joints)]
        if self._bars is None:
            self._bars = new_bars(self.t.size, [p + name for _, p in carts for name in ERROR_BARS_OF])
        valid = block.valid
        if not valid.any():
            return
        at = rows[valid]
        for k, prefix in carts:
            for signal, field in ERROR_BARS_OF.items():
                name = prefix + signal
                std = block.column(field, k)[valid]  # (b, runs)
                err = signals[name][valid] - self._truths[name]
                acc = self._bars[name]
                if self._rms.gated:  # eps "auto": over the runs with an estimate (a sigma) at each instant
                    has = ~np.isnan(std)
                    std, err = np.where(has, std, 0.0), np.where(has, err, 0.0)
                    inside = (np.abs(err) <= 2.0 * std) & has
                    acc["runs"][at] += has.sum(axis=1)
                else:
                    with np.errstate(invalid="ignore"):
                        inside = np.abs(err) <= 2.0 * std
                    acc["runs"][at] += std.shape[1]
                acc["std"][at] += std.sum(axis=1)
                acc["inside"][at] += inside.sum(axis=1)
                acc["sum"][at] += err.sum(axis=1)
                acc["sumsq"][at] += (err * err).sum(axis=1)

    def bars(self) -> dict[str, dict[str, np.ndarray]] | None:
        """The error bars' sums and counts per signal and instant (None without error bars): what a
        block of a split Monte Carlo hands on, for :func:`merge_bars`."""
        return self._bars

    def _flush(self) -> None:
        rows = np.array(self._rows, dtype=int)
        if rows.size:
            self._bands(rows, {name: buf[: rows.size] for name, buf in self._buf.items()})
        self._rows = []

    def _bands(self, rows: np.ndarray, signals: dict[str, np.ndarray]) -> None:
        """Per instant ``rows``: the mean and the percentiles across runs of each signal (B, runs), or
        their merged histograms; gated (eps "auto"), over the runs with a value (:meth:`_gated_bands`)."""
        if self._rms.gated:
            self._gated_bands(rows, signals)
            return
        if self._merged is None and len(signals) == len(self.bands):
            # every signal at once, (signals, B, runs); instants without an estimate give NaN, as
            # the bands start (the same values as signal by signal)
            names = list(signals)
            stacked = np.stack([signals[name] for name in names])
            mean, pct = stacked.mean(axis=2), np.percentile(stacked, QUANTILES, axis=2)
            for i, name in enumerate(names):
                self.bands[name][0, rows] = mean[i]
                self.bands[name][1:, rows] = pct[:, i]
            return
        for name, block in signals.items():
            has = ~np.isnan(block[:, 0])  # estimates exist for all runs or none
            if not has.any():
                continue
            b, at = block[has], rows[has]
            if self._merged is None:
                self.bands[name][0, at] = b.mean(axis=1)
                self.bands[name][1:, at] = np.percentile(b, QUANTILES, axis=1)
                continue
            add_to_histogram(self._merged[name], at, b, set_edges=self._index == 0 and self._set_edges)

    def _gated_bands(self, rows: np.ndarray, signals: dict[str, np.ndarray]) -> None:
        """eps "auto": per instant and signal, the mean and percentiles over the runs with a value there (an
        estimate: NaN elsewhere), where at least :func:`band_min_runs` of all the runs have one (one block of
        runs), or those runs counted into the merged histograms (several: the instants are chosen when
        they are merged, :func:`histogram_bands`). Where every run has one, the same values as a fixed eps's."""
        need = band_min_runs(self.n_runs)
        for name, block in signals.items():
            has = ~np.isnan(block)
            count = has.sum(axis=1)
            if self._merged is not None:
                some = count > 0
                add_to_histogram(
                    self._merged[name],
                    rows[some],
                    block[some],
                    set_edges=self._index == 0 and self._set_edges,
                    has=has[some],
                )
                continue
            full, part = count == block.shape[1], (count >= need) & (count < block.shape[1])
            if full.any():  # as without the gate
                b = block[full]
                self.bands[name][0, rows[full]] = b.mean(axis=1)
                self.bands[name][1:, rows[full]] = np.percentile(b, QUANTILES, axis=1)
            if part.any():
                b = block[part]
                self.bands[name][0, rows[part]] = np.nanmean(b, axis=1)
                self.bands[name][1:, rows[part]] = np.nanpercentile(b, QUANTILES, axis=1)

    def histograms(self) -> dict:
        """The merged histograms (after the last step): what a block of a split Monte Carlo hands on."""
        self._flush()
        return self._merged

    def per_run_rms(self) -> dict[str, np.ndarray]:
        """Each run's RMS, (n_runs,) per signal."""
        self._flush()
        return self._rms.result()

    def _merge(self) -> dict:
        """Fill the bands from the merged histograms; return the largest error bound per signal and row."""
        return histogram_bands(
            self._merged, self.n_runs, self.bands, band_min_runs(self.n_runs) if self._rms.gated else None
        )

    def result(self, config: dict) -> McResult:
        self._flush()
        rms = self._rms.result()
        config = dict(config)
        if self._merged is not None:
            config["band_error_bound"] = self._merge()
            config["band_method"] = "histogram merged over blocks of runs, edges from the first block's quantiles"
        else:
            config["band_method"] = "exact percentiles across all runs"
        if self._rms.gated:  # eps "auto": the bands' instants and runs (see _gated_bands)
            config["band_min_runs"] = band_min_runs(self.n_runs)
        result = McResult(t=self.t, bands=self.bands, rms=rms, true=self._true, config=config)
        result.rms_counts = self._rms.count.copy()
        if self._bars is not None:
            need = band_min_runs(self.n_runs) if self._rms.gated else None
            result.predicted_std, result.coverage, result.empirical_std = bars_result(self._bars, self.n_runs, need)
            if need is not None:
                result.bar_runs = {name: acc["runs"].copy() for name, acc in self._bars.items()}
        return result


def new_bars(n_samples: int, names) -> dict[str, dict[str, np.ndarray]]:
    """Empty error-bar sums of ``n_samples`` instants per signal: of the predicted sigma (``std``), the
    error (``sum``) and its square (``sumsq``) over the runs; the runs inside ±2 sigma (``inside``)
    and the runs counted (``runs``)."""
    T = n_samples
    return {
        name: {key: np.zeros(T) for key in ("std", "sum", "sumsq")}
        | {key: np.zeros(T, np.int64) for key in ("inside", "runs")}
        for name in names
    }


def merge_bars(into: dict, part: dict) -> None:
    """Add the error-bar sums and counts of another block of runs to ``into``. The counts merge exactly
    in any order; the sums are added as the calls come: in block order, the same bits as
    :class:`StreamingStats` adding the same blocks of runs in one process."""
    for name, acc in into.items():
        for key, values in part[name].items():
            acc[key] += values


def bars_result(bars: dict, n_runs: int, min_runs: int | None = None) -> tuple[dict, dict, dict]:
    """(predicted_std, coverage, empirical_std) of :class:`McResult` from the sums of ``n_runs`` runs: per
    signal (T,), NaN at the instants where not every run had an estimate (or a sigma was NaN); with
    ``min_runs`` (eps "auto", whose sums are over the runs with an estimate), over those runs where at
    least ``min_runs`` have one."""
    if min_runs is not None:
        return _gated_bars_result(bars, min_runs)
    n = n_runs
    predicted, coverage, empirical = {}, {}, {}
    for name, acc in bars.items():
        has = (acc["runs"] == n) & np.isfinite(acc["std"])  # the instants with an estimate in every run
        predicted[name] = np.where(has, acc["std"] / n, np.nan)
        coverage[name] = np.where(has, acc["inside"] / n, np.nan)
        var = (acc["sumsq"] - acc["sum"] ** 2 / n) / max(n - 1, 1)
        empirical[name] = np.where(has & (n > 1), np.sqrt(np.maximum(var, 0.0)), np.nan)  # one run: no spread
    return predicted, coverage, empirical


def _gated_bars_result(bars: dict, min_runs: int) -> tuple[dict, dict, dict]:
    """:func:`bars_result` over the runs counted at each instant, where at least ``min_runs`` are."""
    predicted, coverage, empirical = {}, {}, {}
    for name, acc in bars.items():
        n = acc["runs"]
        has = (n >= min_runs) & np.isfinite(acc["std"])
        m = np.where(has, n, 1)  # no division by 0 where it is not drawn
        predicted[name] = np.where(has, acc["std"] / m, np.nan)
        coverage[name] = np.where(has, acc["inside"] / m, np.nan)
        var = (acc["sumsq"] - acc["sum"] ** 2 / m) / np.maximum(m - 1, 1)
        empirical[name] = np.where(has & (n > 1), np.sqrt(np.maximum(var, 0.0)), np.nan)
    return predicted, coverage, empirical


def new_histograms(n_samples: int, names=SIGNALS) -> dict:
    """Empty merged histograms of ``n_samples`` instants per signal: sum, min, max, bin edges, counts."""
    T, E = n_samples, EDGE_GRID.size
    return {
        name: dict(
            sum=np.zeros(T),
            lo=np.full(T, np.inf),
            hi=np.full(T, -np.inf),
            edges=np.zeros((T, E), np.float32),
            counts=np.zeros((T, E + 1), np.int32),
        )
        for name in names
    }


def add_to_histogram(m: dict, at: np.ndarray, b: np.ndarray, set_edges: bool, has: np.ndarray | None = None) -> None:
    """Count ``b`` (instants ``at`` x runs) into the histograms ``m``; the first block sets the edges.

    ``has`` (eps "auto"), the same shape: count only those values (the runs with an estimate; at least one
    per instant); the first block sets the edges of the instants where it has a value."""
    if has is not None:
        _add_some_to_histogram(m, at, b, has, set_edges)
        return
    m["sum"][at] += b.sum(axis=1)
    m["lo"][at] = np.minimum(m["lo"][at], b.min(axis=1))
    m["hi"][at] = np.maximum(m["hi"][at], b.max(axis=1))
    if set_edges:
        m["edges"][at] = np.quantile(b, EDGE_GRID, axis=1).T.astype(np.float32)
    edges = m["edges"][at].astype(float)
    for r, k in enumerate(at):
        idx = np.searchsorted(edges[r], b[r], side="right")
        m["counts"][k] += np.bincount(idx, minlength=EDGE_GRID.size + 1).astype(np.int32)


def _add_some_to_histogram(m: dict, at: np.ndarray, b: np.ndarray, has: np.ndarray, set_edges: bool) -> None:
    m["sum"][at] += np.where(has, b, 0.0).sum(axis=1)
    m["lo"][at] = np.minimum(m["lo"][at], np.where(has, b, np.inf).min(axis=1))
    m["hi"][at] = np.maximum(m["hi"][at], np.where(has, b, -np.inf).max(axis=1))
    for r, k in enumerate(at):
        values = b[r][has[r]]
        if set_edges:
            m["edges"][k] = np.quantile(values, EDGE_GRID).astype(np.float32)
        idx = np.searchsorted(m["edges"][k].astype(float), values, side="right")
        m["counts"][k] += np.bincount(idx, minlength=EDGE_GRID.size + 1).astype(np.int32)


def merge_histograms(into: dict, part: dict, sums: bool = True) -> None:
    """Add the histograms of another block of runs (same edges) to ``into``.

    Counts, minima and maxima merge exactly in any order. The sums (``sums``) are added as the
    calls come: in block order, as one process adds its blocks, the mean does not depend on
    where the blocks ran; a caller whose blocks come in another order adds them itself.
    """
    for name, m in into.items():
        p = part[name]
        if sums:
            m["sum"] += p["sum"]
        np.minimum(m["lo"], p["lo"], out=m["lo"])
        np.maximum(m["hi"], p["hi"], out=m["hi"])
        m["counts"] += p["counts"]


def histogram_bands(merged: dict, n: int, bands: dict[str, np.ndarray], min_runs: int | None = None) -> dict:
    """Fill ``bands`` (rows mean, p5, p50, p95) from merged histograms of ``n`` runs; the error bound of each.

    ``min_runs`` (eps "auto", whose histograms count the runs with an estimate): the instants where at
    least that many runs are counted, each over its own count."""
    bounds = {}
    for name, m in merged.items():
        counted = m["counts"].sum(axis=1)
        have = np.flatnonzero(counted == n if min_runs is None else counted >= min_runs)
        runs = n if min_runs is None else counted[have]
        band = bands[name]
        band[0, have] = m["sum"][have] / runs
        bounds[name] = {}
        for row, q in enumerate(QUANTILES, start=1):
            value, bound = _histogram_quantile(m, have, q, runs)
            band[row, have] = value
            bounds[name][f"p{q:g}"] = float(bound.max()) if bound.size else 0.0
    return bounds


def _histogram_quantile(m: dict, rows: np.ndarray, q: float, n) -> tuple[np.ndarray, np.ndarray]:
    """numpy's linear-interpolation percentile ``q`` of the n counted values at each row (n: one count, or
    one per row), and its error bound.

    Order statistic j lies in the bin where the cumulative count first exceeds j; within the bin it
    is placed by its rank, uniformly. The true value lies between the bin's edges (the tracked
    minimum and maximum close the outer bins), so the bin's width bounds the error.
    """
    edges = m["edges"][rows].astype(float)
    counts = m["counts"][rows].astype(np.int64)
    lower = np.concatenate([m["lo"][rows, None], edges], axis=1)  # bin i spans [lower[i], upper[i]]
    upper = np.concatenate([edges, m["hi"][rows, None]], axis=1)
    cum = np.cumsum(counts, axis=1)
    n = np.asarray(n)
    r = q / 100 * (n - 1)
    j0 = np.floor(r).astype(np.int64)
    out, width = [], []
    for j in (j0, np.minimum(j0 + 1, n - 1)):
        b = np.argmax(cum > np.reshape(j, (-1, 1)), axis=1)  # the bin holding order statistic j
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


def ratio_instant(t: np.ndarray, has: np.ndarray, at: float) -> int:
    """The index of the instant nearest ``at`` s at which ``has`` (an estimate exists), or the first one after
    it with one (a chain's eps, or eps "auto", may start later), else the last one with one."""
    k = int(np.argmin(np.abs(t - at)))
    if not has[k]:
        later = np.flatnonzero(has & (t >= at))
        k = int(later[0]) if later.size else int(np.flatnonzero(has)[-1])
    return k


def error_bar_table(result: McResult, after: float | None = None, ratio_at: float = RATIO_AT) -> str | None:
    """Markdown, one line per signal with error bars (a chain's: per cart, ``<joint>: ...``): the
    fraction of (run, instant) pairs within the runs' own ±2 predicted sigma over ``after`` (default:
    the first estimate) to the end, in %, and the ratio of the empirical standard deviation across
    runs to the mean predicted sigma at ``ratio_at`` s (or at the first estimate after it, when
    none exists there); None without error bars."""
    if not result.coverage:
        return None
    names = list(result.coverage)
    t, has = result.t, np.isfinite(result.coverage[names[0]])
    if result.bar_runs is not None:  # eps "auto": the instants where every run has an estimate, as ever
        has &= result.bar_runs[names[0]] == result.rms_runs()[1]
    if not has.any():
        return None
    start = t[np.argmax(has)] if after is None else after
    span = has & (t >= start - 1e-12)
    k = ratio_instant(t, has, ratio_at)
    head = f"| predicted ±2σ | runs inside, {start:g}–{t[-1]:g} s (%) | empirical / predicted σ at {t[k]:g} s |"
    lines = [head, "|---|---:|---:|"]
    for name in names:
        joint, _, signal = name.rpartition("/")
        cover = 100.0 * float(np.mean(result.coverage[name][span]))
        ratio = result.empirical_std[name][k] / result.predicted_std[name][k]
        unit = SIGNALS[signal][1]
        shown = f"{ratio:.3f}" if np.isfinite(ratio) else "—"  # one run: no spread to compare
        lines.append(f"| {joint + ': ' if joint else ''}{rms_label(signal)} ({unit}) | {cover:.2f} | {shown} |")
    return "\n".join(lines)


def rms_table(results: dict[str, McResult]) -> str:
    """Markdown: median, p95 and mean of the per-run RMS over the RMS window, one column group per
    result; then, for a result in which not every run has a figure (eps "auto": no estimate in the
    window), a line saying over how many runs its statistics are (``—`` where none has one)."""
    names = list(results)
    head = f"| RMS over {RMS_LABEL} | " + " | ".join(f"{n}: median | {n}: p95 | {n}: mean" for n in names) + " |"
    lines = [head, "|---|" + "---:|" * (3 * len(names))]
    for signal, (_, unit) in SIGNALS.items():
        text = rms_label(signal)
        cells = []
        for n in names:
            none = results[n].rms_runs()[0] == 0
            median, _, p95, mean = results[n].rms_statistics(signal)
            cells += [NO_FIGURE] * 3 if none else [f"{median:.2e}", f"{p95:.2e}", f"{mean:.2e}"]
        lines.append(f"| {text} ({unit}) | " + " | ".join(cells) + " |")
    notes = [line for n in names if (line := rms_runs_note(results[n], n if len(names) > 1 else None))]
    return "\n".join(lines + ([""] + notes if notes else []))


NO_FIGURE = "—"  # a table's cell where no run has a figure


def rms_runs_note(result: McResult, name: str | None = None) -> str | None:
    """One line when not every run has a per-run RMS (eps "auto": some have no estimate in the RMS
    window): over how many runs the statistics are; None when every run has one."""
    have, n = result.rms_runs()
    if have == n:
        return None
    which = f"{name}: " if name else ""
    if have == 0:
        return f"{which}RMS: none of the {n} runs has an estimate in the RMS window ({NO_FIGURE})"
    return f"{which}RMS over the {have} of {n} runs with an estimate in the RMS window"
