"""The closed loop of every model: MuJoCo plant, accelerometer samples, an estimator, a controller.

An explicit stepping loop, not ``mjcb_control``. The model integrates with RK4, under which
``mjcb_control`` runs four times per step at the intermediate stage states; the force would then
not be held over the step, and the callback's accelerometer value is stale (docs/equations.md, section 10). The
explicit loop gives exact zero-order-hold semantics and has no global state to uninstall:

    for each control instant t_k:
        pace(k, t_k)                    (optional: a live run's wall-clock pacing)
        mj_forward                      sensors at t_k, force u_{k-1} still acting
        y_k = accelerometers + bias + noise (one per accelerometer; NaN where the read is dropped)
        estimate = estimator.step(t_k, y_k, u_{k-1})          (:mod:`.estimators`)
        u_k = controller.force(reference at t_k, estimate)      (:mod:`.controllers`)
        hold u_k over the next control period (``nstep`` physics steps of mj_step)

One loop for every plant: the slider (one cart, one accelerometer) runs the PID of eq. (13) on
the algebraic estimator, a chain flat-output tracking on the general estimator; both are the
scenario's defaults of the two factories, and any estimator and controller of the protocols may
replace them. The loop's observers take its instants in blocks (:class:`StepBlock`, the trace's
arrays with the instant axis first), or one by one through :class:`PerStep`;
:class:`TraceRecorder` keeps them as a :class:`~accfb_mujoco.simulation.trace.Trace` of arrays
(runs, instants, carts). :func:`simulate_trace` runs a scenario on any model.

Speed. A single run of the slider carries its per-run values as plain floats
(:mod:`accfb_mujoco.numerics.runs`) and packs each row of the record with one ``struct`` call;
a batch runs the same code on arrays (and the slider's per-run values are (n_runs,) arrays, one
call per row's leading fields). A single run's step costs about two ``mj_step`` (scripts/bench.py).
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace

import mujoco
import numpy as np

from .. import __version__
from ..numerics.estimator import Estimate
from ..numerics.noise import GaussianNoise, SampleDropper, sigma_for_snr, snr_db
from ..numerics.reference import ReferenceSample
from ..numerics.runs import array, values
from . import messages
from .controllers import LoopController, make_controller
from .estimators import estimator_config, loop_estimator, make_estimator
from .plant import Plant
from .scenario import Scenario, control_steps
from .trace import ERROR_BARS, IDENTIFICATION_STD, CartView, Trace

BLOCK = 64  # control instants per block of rows handed to block observers (run_batch's default)
# The fields of a row, in order: per cart (c values), per accelerometer (p values), per run (one).
CART_FIELDS = ("x", "xdot", "x_int")
SENSOR_FIELDS = ("y_true", "y_meas", "dropped")
# the estimate's fields, in the order of the estimators' row values (NaN where no estimate existed)
ESTIMATE_ROW = (
    "est_x_int",
    "est_x",
    "est_xdot",
    "est_x0",
    "est_xdot0",
    "est_window_x0",
    "est_window_xdot0",
    "est_window_start",
    "est_bias",
)
ROW_FIELDS = CART_FIELDS + SENSOR_FIELDS + ("u",) + ESTIMATE_ROW
# with error bars (an estimator that carries them): the predicted standard deviations after the
# estimate, in the order of the estimators' values (NaN where no estimate existed)
STD_ROW = ERROR_BARS
# with identification (the self-tuning estimator): the identifier's latest solution, NaN before its
# first, then its standard errors
ID_FIELDS = ("id_mass", "id_damping", "id_stiffness", "id_bias", "id_excited") + IDENTIFICATION_STD
PER_RUN_FIELDS = ("u", "est_window_start") + ID_FIELDS  # one value per run, no cart or accelerometer axis
PER_SENSOR_FIELDS = SENSOR_FIELDS + ("est_bias", "est_bias_std")  # one value per accelerometer


def row_layout(c: int, p: int, identify: bool = False, error_bars: bool = False) -> dict[str, tuple[int, int, bool]]:
    """Each field's columns lo:hi in a row of c carts and p accelerometers, and whether it has a
    cart or accelerometer axis (False: one value per run)."""
    layout, lo = {}, 0
    for name in ROW_FIELDS + (STD_ROW if error_bars else ()) + (ID_FIELDS if identify else ()):
        per_run = name in PER_RUN_FIELDS
        width = 1 if per_run else p if name in PER_SENSOR_FIELDS else c
        layout[name] = (lo, lo + width, not per_run)
        lo += width
    return layout


@dataclass(frozen=True)
class Step:
    """One control instant of a batch of R runs of c carts with p accelerometers (the slider: c = p = 1).

    x, xdot, x_int (R, c) in m, m/s, m*s (x_int the true integral since t = 0); y_true, y_meas
    (R, p) in m/s^2 (y_meas NaN where dropped), dropped (R, p); u (R,) the force commanded now in N
    (NaN once a run has diverged), u_applied (R,) the force the plant holds until the next instant
    (0 once diverged); ref the reference (x, xdot (c,); xddot, x_int of the controlled cart); est
    the estimate, fields (R, c) (bias (R, p) or None), or None before the first.
    """

    k: int
    t: float  # s
    x: np.ndarray
    xdot: np.ndarray
    x_int: np.ndarray
    y_true: np.ndarray
    y_meas: np.ndarray
    dropped: np.ndarray
    u: np.ndarray
    ref: ReferenceSample
    est: Estimate | None
    u_applied: np.ndarray


class StepBlock:
    """Control instants k0 .. k0 + B - 1 of a batch of R runs: the trace's arrays, instant axis first.

    ``block[name]`` for each field of :data:`ROW_FIELDS` (and :data:`STD_ROW` with error bars,
    :data:`ID_FIELDS` with identification) has shape (B, R, c) for a cart's field, (B, R, p) for an accelerometer's,
    (B, R) for ``u``, ``est_window_start`` and the identification: views of :attr:`data`,
    (B, columns, R). ``t``, ``valid`` (an estimate existed) and ``identified`` (an identification
    existed) have shape (B,); the reference ``ref["x"]``, ``ref["xdot"]`` (B, c), ``ref["xddot"]``,
    ``ref["x_int"]`` (B,).
    """

    def __init__(self, k0: int, data: np.ndarray, layout: dict, t: np.ndarray, ref: dict) -> None:
        self.k0, self.data, self.layout, self.t, self.ref = k0, data, layout, t, ref

    @property
    def error_bars(self) -> bool:
        """Whether the block carries the predicted standard deviations (:data:`STD_ROW`)."""
        return "est_x_std" in self.layout

    def __getitem__(self, name: str) -> np.ndarray:
        lo, hi, wide = self.layout[name]
        return self.data[:, lo:hi].swapaxes(1, 2) if wide else self.data[:, lo]

    def column(self, name: str, j: int = 0) -> np.ndarray:
        """Cart (or accelerometer) j's values of a field, (B, R): ``block[name][:, :, j]``, the
        block's own column."""
        lo, hi, _ = self.layout[name]
        if not 0 <= j < hi - lo:
            raise IndexError(f"{name} has {hi - lo} columns, not {j + 1}")
        return self.data[:, lo + j]

    @property
    def valid(self) -> np.ndarray:
        return ~np.isnan(self["est_window_start"][:, 0])  # an estimate has a window start

    @property
    def identified(self) -> np.ndarray:
        if "id_excited" not in self.layout:
            return np.zeros(self.t.size, dtype=bool)
        return ~np.isnan(self["id_excited"][:, 0])  # an identification has an excitation flag


class PerStep:
    """The per-step adaptor on the block protocol: hands each instant of every block to ``on_step``
    as a :class:`Step`, in order.

    Every value is the block's, bit for bit (tests/test_loop.py): the estimate is an
    :class:`~accfb_mujoco.numerics.estimator.Estimate` of the block's ``est_*`` (None where no
    estimate existed; its bias None where no run has one), ``u_applied`` the commanded force, 0
    where a diverged run's reads NaN. The identification reaches observers in the blocks only.
    """

    def __init__(self, on_step: Callable[[Step], None]) -> None:
        self.on_step = on_step

    def take_block(self, block: StepBlock) -> None:
        cols = {name: block[name] for name in ROW_FIELDS}
        valid, ref = block.valid, block.ref
        for i in range(block.t.size):
            row = {name: c[i].copy() for name, c in cols.items()}
            est = None
            if valid[i]:
                bias = row["est_bias"]
                est = Estimate(
                    x_int=row["est_x_int"],
                    x=row["est_x"],
                    xdot=row["est_xdot"],
                    x0=row["est_x0"],
                    xdot0=row["est_xdot0"],
                    window_x0=row["est_window_x0"],
                    window_xdot0=row["est_window_xdot0"],
                    window_start=float(row["est_window_start"][0]),
                    bias=None if np.isnan(bias).all() else bias,
                )
            u = row["u"]
            self.on_step(
                Step(
                    block.k0 + i,
                    float(block.t[i]),
                    row["x"],
                    row["xdot"],
                    row["x_int"],
                    row["y_true"],
                    row["y_meas"],
                    row["dropped"] == 1.0,
                    u,
                    ReferenceSample(**{name: r[i] for name, r in ref.items()}),
                    est,
                    np.where(np.isnan(u), 0.0, u),
                )
            )


class _Rows:
    """The rows of the current block, as the loop makes them: per-run values, in two tuples.

    ``put(head, tail)`` takes a row: the loop's own values (the fields up to the estimate's), then
    the estimate's (and the identification's); it returns whether the block is full. A single run
    of one cart, floats, is packed into the block's array as it is (one call, no numpy call per
    value); a batch of one cart writes its leading fields, arrays (R,), in one call; a chain's row,
    arrays (R, width), is one concatenate into a row (R, columns), the block transposed once when taken.
    """

    def __init__(self, layout: dict, n_runs: int, floats: bool, block: int) -> None:
        self.layout, self.count, self.size = layout, 0, block
        F = max(hi for _, hi, _ in layout.values())
        nan = float("nan")
        n_tail = len(ESTIMATE_ROW) + (len(STD_ROW) if "est_x_std" in layout else 0)
        self.no_estimate = (nan if floats else np.full(n_runs, nan),) * n_tail  # the tail before one
        self._wide = False
        if floats:
            row = struct.Struct(f"{F}d")
            self._pack_into, self._at = row.pack_into, [row.size * i for i in range(block)]
            self._bytes = bytearray(block * row.size)  # packed into (cheaper than into the array)
            self._buf = np.frombuffer(self._bytes).reshape(block, F, 1)
            self.put = self._pack
        else:
            self._buf = np.empty((block, F, n_runs))
            if F == len(layout):  # one cart, one accelerometer: a column per field
                self.put = self._write
                # the leading fields are arrays in every row of a batch: written in one call
                self._lead = layout["est_window_start"][0]
            else:  # a chain: rows (R, F), one concatenate of the (R, width) values, transposed per block
                self._wide = True
                self._buf = np.empty((block, n_runs, F))
                self.no_estimate = (nan,) * n_tail
                self._est = layout["est_x_int"][0]  # the estimate's first column
                self._start = layout["est_window_start"][0]
                self._bias = slice(*layout["est_bias"][:2])
                self._ids = [layout[name][0] for name in ID_FIELDS if name in layout]
                # the standard deviations (error bars), after the bias: their columns, in STD_ROW's order
                self._std = [slice(*layout[name][:2]) for name in STD_ROW if name in layout]
                self.put = self._write_wide

    def _pack(self, head: tuple, tail: tuple) -> bool:
        self._pack_into(self._bytes, self._at[self.count], *head, *tail)
        self.count += 1
        return self.count == self.size

    def _write(self, head: tuple, tail: tuple) -> bool:
        row = head + tail
        out, lead = self._buf[self.count], self._lead
        out[:lead] = row[:lead]
        for f in range(lead, len(row)):  # the window start (a float), the bias, the identification
            out[f] = row[f]
        self.count += 1
        return self.count == self.size

    def _write_wide(self, head: tuple, tail: tuple) -> bool:
        out = self._buf[self.count]  # (R, F)
        x, xdot, x_int, y, y_meas, dropped, u = head
        if tail is self.no_estimate:
            np.concatenate((x, xdot, x_int, y, y_meas, dropped, u[:, None]), axis=1, out=out[:, : self._est])
            out[:, self._est :] = np.nan
        else:
            x_int_e, x_e, xdot_e, x0_e, xdot0_e, wx0, wxdot0, start, bias = tail[:9]
            pieces = (x, xdot, x_int, y, y_meas, dropped, u[:, None], x_int_e, x_e, xdot_e, x0_e, xdot0_e, wx0, wxdot0)
            np.concatenate(pieces, axis=1, out=out[:, : self._start])
            out[:, self._start] = start
            out[:, self._bias] = bias
            n_std = len(self._std)
            for cols, value in zip(self._std, tail[9 : 9 + n_std], strict=True):
                out[:, cols] = value
            for lo, value in zip(self._ids, tail[9 + n_std :], strict=True):
                out[:, lo] = value
        self.count += 1
        return self.count == self.size

    def put_std(self, fields) -> None:
        """The standard deviations of the rows so far (STD_ROW's fields, each (rows, n_runs)), set
        after the rows themselves: a batch of one cart whose estimator took its drops a block at once.
        The rows were put without them (a row without an estimate has them NaN, as the estimator's)."""
        lo = self.layout[STD_ROW[0]][0]  # row_layout puts STD_ROW's columns side by side, in its order
        self._buf[: self.count, lo : lo + len(STD_ROW)] = np.stack(fields, axis=1)

    def take(self, k0: int, t: np.ndarray, ref: dict[str, np.ndarray]) -> StepBlock:
        """The block so far, starting at instant k0; the rows are emptied."""
        B, self.count = self.count, 0
        at = slice(k0, k0 + B)
        data = (self._buf[:B].transpose(0, 2, 1) if self._wide else self._buf[:B]).copy()  # a new array
        return StepBlock(k0, data, self.layout, t[at], {name: r[at] for name, r in ref.items()})


def samples(plant: Plant, sc: Scenario) -> int:
    """The number of control instants of a run, K + 1 (samples at 0, h, ..., duration)."""
    return control_steps(sc, plant.params.timestep)[1] + 1


def initial_state(plant: Plant, sc: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """The run's true initial positions and velocities (c,) each: the scenario's, else the model's keyframe."""
    p = plant.params
    q0, qdot0 = np.asarray(p.q0, dtype=float).reshape(-1), np.asarray(p.qdot0, dtype=float).reshape(-1)
    if sc.x0 is not None:
        q0 = np.full_like(q0, sc.x0)
    if sc.xdot0 is not None:
        qdot0 = np.full_like(qdot0, sc.xdot0)
    return q0, qdot0


def _single(plant: Plant) -> Plant:
    """A plant of one run of the same model."""
    return plant if plant.n_runs == 1 else Plant(plant.single_model, plant.path)


_clean: dict[tuple, np.ndarray] = {}  # clean_signal's runs in this process, by model and quiet scenario
CLEAN_CACHE = 32  # the latest kept (a run of 2 s at 1 kHz is 16 kB per accelerometer)


def clean_signal(plant: Plant, sc: Scenario) -> np.ndarray:
    """The accelerometer samples (K+1, p) in m/s^2 of the scenario's run without noise or dropped samples.

    Nothing random is left in it, so every seed of a batch shares the same signal and sigma.
    ``plant`` may hold any number of runs; the noise-free run is a single one of the same model.
    The run is a function of the compiled model and the noise-free scenario alone: it is made once
    per process for each (the model's bytes, the scenario), and a copy returned.
    """
    single = _single(plant)
    quiet = replace(sc, noise_snr_db=None, noise_std=None, drop_rate=0.0)
    if not plant.scalar:  # the general estimator's tunables, chosen once
        cfg = estimator_config(plant, sc)
        quiet = replace(quiet, eps=cfg.eps, t_max=cfg.t_max, windows=cfg.windows)
    model = single.single_model
    saved = np.empty(mujoco.mj_sizeModel(model), dtype=np.uint8)
    mujoco.mj_saveModel(model, None, saved)
    key = (saved.tobytes(), quiet)
    got = _clean.pop(key, None)
    if got is None:
        if len(_clean) >= CLEAN_CACHE:
            del _clean[next(iter(_clean))]  # the least recently used
        recorder = TraceRecorder(1, samples(single, quiet))
        run_batch(single, quiet, [sc.seed], 0.0, recorder)
        got = recorder.cols["y_true"][0].copy()
        got.flags.writeable = False
    _clean[key] = got
    return got.copy()


def noise_sigma(plant: Plant, sc: Scenario) -> np.ndarray:
    """sigma (p,) in m/s^2 of each accelerometer's noise (zeros for a noise-free scenario).

    One definition for every model (docs/equations.md, section 8): with ``noise_std``, that
    absolute sigma for every accelerometer; with ``noise_snr_db``, accelerometer j's sigma is
    :func:`~accfb_mujoco.numerics.noise.sigma_for_snr` of its own samples in the scenario's
    noise-free closed-loop run (:func:`clean_signal`), RMS / 10^(SNR/20). The paper's SNR compares
    the noise with the accelerometer signal; the closed loop's signal depends on the noise, so the
    noise-free run of the same scenario sets it. On a chain every accelerometer then has the
    requested SNR against its own signal, so a weak row is not drowned by a level set from a
    strong one.
    """
    p = plant.system.p
    if sc.noise_std is not None:
        return np.full(p, float(sc.noise_std))
    if sc.noise_snr_db is None:
        return np.zeros(p)
    clean = clean_signal(plant, sc)
    return np.array([sigma_for_snr(clean[:, j], sc.noise_snr_db) for j in range(clean.shape[1])])


def run_batch(
    plant: Plant,
    sc: Scenario,
    seeds,
    sigma,
    on_step,
    progress: Callable[[float], None] | None = None,
    estimator=None,
    controller: LoopController | None = None,
    *,
    pace: Callable[[int, float], None] | None = None,
    block: int = BLOCK,
) -> dict:
    """Run one closed loop per seed, all in the plant's model at once; return the configuration.

    The plant (any model of :mod:`.plant`) must hold exactly ``len(seeds)`` runs. Run j draws its
    noise and dropouts from ``seeds[j]`` alone (accelerometer i > 0 from the seed's stream i), so
    it is the same whether it runs alone or in a batch. ``sigma`` is each accelerometer's noise
    sigma in m/s^2, (p,) or one value for all (:func:`noise_sigma`).

    ``on_step`` observes the run: an object with a ``take_block`` method gets every instant in
    :class:`StepBlock` s of ``block`` instants (:class:`TraceRecorder`, the Monte Carlo
    statistics); any other callable gets a :class:`Step` of every instant, in order, through the
    :class:`PerStep` adaptor of the blocks (a block's instants once the block is full: observers
    see the run, they do not steer it). ``pace(k, t_k)``, if given, is called at each control
    instant just before the plant is read (a live run's wall-clock pacing).

    ``estimator`` replaces the scenario's (:func:`~accfb_mujoco.simulation.estimators.make_estimator`):
    any estimator :func:`~accfb_mujoco.simulation.estimators.loop_estimator` takes, for
    ``len(seeds)`` runs; ``controller`` replaces the scenario's
    (:func:`~accfb_mujoco.simulation.controllers.make_controller`). Without an estimator, a
    scenario with ``identify`` runs the self-tuning estimator, and each block carries its
    identification.
    """
    seeds = np.atleast_1d(np.asarray(seeds, dtype=np.int64))
    n_runs = seeds.size
    if plant.n_runs != n_runs:
        raise ValueError(f"the plant holds {plant.n_runs} runs for {n_runs} seeds")
    if not (isinstance(block, (int, np.integer)) and block >= 1):
        raise ValueError(f"the observers' block must be a whole number of instants >= 1, got {block}")
    p = plant.params
    system = plant.system
    c, n_acc = system.c, system.p
    scalar = plant.scalar  # one cart, one accelerometer: per-run values, floats for a single run
    one = scalar and n_runs == 1
    per_run = values if scalar else _same  # a batch's array as the loop's per-run values
    nstep, n, h = control_steps(sc, p.timestep)
    tuner = None
    sigma = np.broadcast_to(np.asarray(sigma, dtype=float).reshape(-1), (n_acc,))
    if estimator is None:  # the scenario's, from the factory outside the loop
        estimator = make_estimator(plant, sc, n_runs, sigma)  # eps "auto" and the error bars need the noise's sigma
        tuner = estimator.tuner  # its identification is recorded (identify only)
    else:
        estimator = loop_estimator(plant, estimator, n_runs)
    # the rows are handed over a block at a time: an estimator that can makes a block's std at once
    defer = getattr(estimator, "defer", None)
    fill_std = estimator.fill_std if defer is not None and defer() else None
    estimate = estimator.step  # (after defer: it may change the step)
    controller = make_controller(plant, sc) if controller is None else controller
    t = np.arange(n + 1) * h
    ref_columns, ref_instants = controller.plan(t, n_runs)
    force = controller.force
    ever_excited = np.zeros(n_runs, dtype=bool)

    draw_noise = draw_drops = None
    if np.any(sigma > 0):
        if scalar:
            draw_noise = GaussianNoise(float(sigma[0]), seeds).draw
        else:
            noises = [GaussianNoise(float(s), seeds, stream=j) for j, s in enumerate(sigma)]
            draw_noise = lambda: np.stack([g.draw() for g in noises], axis=1)  # noqa: E731
    if sc.drop_rate > 0:
        if scalar:
            draw_drops = SampleDropper(sc.drop_rate, seeds).draw
        else:
            droppers = [SampleDropper(sc.drop_rate, seeds, stream=j) for j in range(n_acc)]
            draw_drops = lambda: np.stack([d.draw() for d in droppers], axis=1)  # noqa: E731
    if scalar:
        read = plant.read  # (y, x, xdot) as per-run values
    else:
        sense = plant.sense

        def read():
            y, state = sense()
            return y, state[:, :c], state[:, c:]

    every = max(1, n // 100)
    blocks = getattr(on_step, "take_block", None) or PerStep(on_step).take_block  # the one protocol: blocks
    layout = row_layout(c, n_acc, tuner is not None, estimator.error_bars)
    rows = _Rows(layout, n_runs, one, block)
    put = rows.put
    nan = float("nan")
    no_estimate = rows.no_estimate
    no_identification = (nan,) * len(ID_FIELDS)

    warnings_before = messages.count()
    q0, qdot0 = initial_state(plant, sc)
    if scalar:
        plant.reset(float(q0[0]), float(qdot0[0]))
    else:
        plant.reset()
    zero = 0.0 if one else np.zeros(n_runs) if scalar else np.zeros((n_runs, c))
    u_held = 0.0 if one else np.zeros(n_runs)  # the force acting before the first command
    x_int = zero
    x_prev = xdot_prev = None
    diverged = np.zeros(n_runs, dtype=bool)
    any_diverged = False
    # the steps without drops: never written
    dropped = False if one else np.zeros(n_runs, dtype=bool) if scalar else np.zeros((n_runs, n_acc), dtype=bool)
    bias = sc.accel_bias
    half_h, h2_12 = 0.5 * h, h * h / 12  # the same scalars as 0.5 * h * (...) and h * h / 12 * (...)
    step, max_value = plant.step, mujoco.mjMAXVAL  # looked up once
    corrupted = bias != 0.0 or draw_noise is not None or draw_drops is not None  # the sample is not the reading
    ident = None
    with np.errstate(over="ignore", invalid="ignore"):  # a diverging run shows as inf or NaN (see below)
        for k, (t_k, ref_k) in enumerate(zip(t.tolist(), ref_instants, strict=True)):
            if pace is not None:
                pace(k, t_k)
            y, x, xdot = read()
            y_meas = y
            if corrupted:
                if bias != 0.0:
                    y_meas = y + bias
                if draw_noise is not None:
                    y_meas = y_meas + per_run(draw_noise())
                if draw_drops is not None and k > 0:
                    drops = draw_drops()
                    if drops.any():
                        y_meas = per_run(np.where(drops, np.nan, y_meas))
                    dropped = bool(drops[0]) if one else drops
            est = estimate(t_k, y_meas, u_held)
            if tuner is not None:
                ident = tuner.identification
                if ident is not None:
                    ever_excited |= ident.excited
            u = force(ref_k, est)
            # A loop whose estimate diverged commands a huge or non-finite force. Such a run is unstable: it is
            # marked, its force reads NaN in the trace from then on, and the plant and the estimator
            # get no force rather than a NaN (MuJoCo would zero it silently, and NaN would poison the
            # estimator's integrals).
            if any_diverged or not (abs(u) < max_value if one else _sane(u)):
                forces = array(u, n_runs)
                diverged |= ~(np.abs(forces) < max_value)  # NaN too
                any_diverged = True
                u = per_run(np.where(diverged, np.nan, forces))
                applied = per_run(np.where(diverged, 0.0, forces))
            else:
                applied = u
            if k > 0:
                # the true integral of x: trapezoid with its end corrections (exact for the cubic
                # Hermite interpolant of x and xdot), O(h^4), far below the estimation errors
                x_int = x_int + half_h * (x_prev + x) + h2_12 * (xdot_prev - xdot)
            tail = no_estimate if est is None else est
            if tuner is not None:
                tail += no_identification if ident is None else estimator.identification()
            if put((x, xdot, x_int, y, y_meas, dropped, u), tail) or k == n:
                if fill_std is not None:
                    fill_std(rows)
                blocks(rows.take(k + 1 - rows.count, t, ref_columns))
            if k < n:
                u_held = applied
                step(u_held, nstep)
            x_prev, xdot_prev = x, xdot
            if progress is not None and (k % every == 0 or k == n):
                progress(k / max(n, 1))
    warnings = messages.count() - warnings_before
    if scalar:
        config = {
            "scenario": sc.as_dict(),
            "plant": p.as_dict(),
            "control_period_s": h,
            "physics_steps_per_control": nstep,
            "noise_sigma": float(sigma[0]),
            "error_bars": _error_bars(sc, sigma, estimator, tuner),
            "diverged_runs": int(diverged.sum()),
            "mujoco_warnings": warnings,  # shown on stderr once messages.install() ran
            "versions": {"mujoco": mujoco.__version__, "accfb_mujoco": __version__},
        } | controller.config()
        if tuner is not None:
            config["identification"] = {"prior": list(tuner.prior), "excited_runs": int(ever_excited.sum())}
        auto = getattr(estimator.estimator, "auto_warning", None)  # eps "auto": runs that never reached max_std
        if auto is not None and auto():
            config["eps_auto_warning"] = auto()
        return config
    cfg = getattr(estimator.estimator, "config", None) or estimator_config(plant, sc)
    control = controller.config()
    config = {
        "model": plant.path,
        "control_period_s": h,
        "estimator": asdict(cfg),
        "noise_sigma": sigma.tolist(),
        "seeds": [int(s) for s in seeds],
        "diverged_runs": int(diverged.sum()),
        "dropped_samples": estimator.dropped.tolist(),
        "K": control.get("K"),
        "k_I": control.get("k_I"),
        "observability_warning": plant.observability.warning,
        "joints": list(p.joint_names),
        "sensors": list(p.sensor_names),
        "geometry": plant.layout,
        "controlled": control.get("controlled", 0),
        "accel_bias": sc.accel_bias,
        "drop_rate": sc.drop_rate,
        "noise_snr_db": sc.noise_snr_db,
        "duration_s": sc.duration,
        "mujoco_warnings": warnings,
    }
    auto = getattr(estimator.estimator, "auto_warning", None)  # eps "auto": runs that never reached max_std
    if auto is not None and auto():
        config["eps_auto_warning"] = auto()
    return config


def _error_bars(sc: Scenario, sigma: np.ndarray, estimator, tuner) -> str:
    """What the run's configuration says of its predicted standard deviations."""
    if estimator.error_bars:
        which = "" if tuner is None else " (self-tuning: the noise's share with the model in use, plus the model's own)"
        return f"predicted standard deviations for sigma = {float(np.max(sigma)):.6g} m/s^2{which}"
    if not np.any(sigma > 0):
        return "none: noise-free"
    if not sc.error_bars:
        return "none: switched off (error_bars False)"
    return "none: this estimator carries no variance"


def _same(a):
    return a


def _sane(u: np.ndarray) -> bool:
    """Whether every force is below MuJoCo's bound on a sane value (1e10); NaN is not (max propagates it)."""
    return bool(np.abs(u).max() < mujoco.mjMAXVAL)


class TraceRecorder:
    """Keeps every instant of every run of a batch: the block observer behind :func:`simulate_trace`.

    Each block is written into the trace's arrays as it comes (allocated from the first block's
    layout; NaN where no instant came): one value per field, instant and run, as a Trace holds
    them. ``cols[name]`` has the :class:`~accfb_mujoco.simulation.trace.Trace`'s shape: (R, K+1, c)
    for a cart's field, (R, K+1, p) for an accelerometer's, (R, K+1) for ``u`` and
    ``est_window_start``; ``dropped`` (R, K+1, p) bool, ``valid`` (K+1,), ``ref`` the reference,
    ``ident`` the identification (None unless one existed).
    """

    FIELDS = tuple(name for name in ROW_FIELDS if name != "dropped")  # the Trace's per-run arrays; dropped: its own
    IDENT = {"mass": "id_mass", "damping": "id_damping", "stiffness": "id_stiffness", "bias": "id_bias"}
    IDENT_STD = {f"{name}_std": f"{field}_std" for name, field in IDENT.items()}  # the standard errors

    def __init__(self, n_runs: int, n_samples: int) -> None:
        self._shape = (n_runs, n_samples)
        self._arrays: dict[str, np.ndarray] | None = None
        self._identified = False

    def _allocate(self, layout: dict, ref_shapes: dict[str, tuple]) -> None:
        R, T = self._shape
        self._arrays = {
            name: np.full((R, T, hi - lo) if wide else (R, T), np.nan) for name, (lo, hi, wide) in layout.items()
        }
        self._arrays["dropped"] = np.zeros(self._arrays["dropped"].shape, dtype=bool)
        self.valid = np.zeros(T, dtype=bool)
        self.ref = {name: np.zeros((T, *shape)) for name, shape in ref_shapes.items()}

    def take_block(self, block: StepBlock) -> None:
        if self._arrays is None:
            self._allocate(block.layout, {name: np.shape(r)[1:] for name, r in block.ref.items()})
        at = slice(block.k0, block.k0 + block.t.size)
        data, layout = block.data, block.layout  # (B, columns, R)
        for name, a in self._arrays.items():
            lo, hi, wide = layout[name]
            values = data[:, lo:hi].transpose(2, 0, 1) if wide else data[:, lo].T  # (R, B, ...)
            a[:, at] = values == 1.0 if name == "dropped" else values
        self.valid[at] = block.valid
        for name, r in self.ref.items():
            r[at] = block.ref[name]
        self._identified = self._identified or bool(block.identified.any())

    def _arrays_or_empty(self) -> dict[str, np.ndarray]:
        if self._arrays is None:  # no block came: every field NaN, of one cart
            self._allocate(row_layout(1, 1), {"x": (1,), "xdot": (1,), "xddot": (), "x_int": ()})
        return self._arrays

    @property
    def cols(self) -> dict[str, np.ndarray]:
        """Each of :attr:`FIELDS` in the trace's shape, NaN where no sample came."""
        arrays = self._arrays_or_empty()
        return {name: arrays[name] for name in self.FIELDS}

    @property
    def dropped(self) -> np.ndarray:
        return self._arrays_or_empty()["dropped"]

    @property
    def ident(self) -> dict[str, np.ndarray] | None:
        """The identification's arrays (R, K+1) (``excited`` bool), or None unless one existed."""
        if not self._identified:
            return None
        arrays = self._arrays
        fields = self.IDENT | self.IDENT_STD
        return {name: arrays[field] for name, field in fields.items()} | {"excited": arrays["id_excited"] == 1}

    @property
    def error_bars(self) -> dict[str, np.ndarray] | None:
        """The predicted standard deviations (:data:`STD_ROW`, the trace's shape), or None unless
        the estimator carried them."""
        arrays = self._arrays_or_empty()
        if "est_x_std" not in arrays:
            return None
        return {name: arrays[name] for name in STD_ROW}

    def trace(
        self,
        t: np.ndarray,
        x0,
        xdot0,
        config: dict,
        runs: list[dict],
        select: slice | np.ndarray = slice(None),
    ) -> Trace:
        """The runs ``select`` of the batch as a :class:`~accfb_mujoco.simulation.trace.Trace`
        (arrays (R, K+1, c)); ``x0``, ``xdot0`` the true initial state (c,), ``runs`` the selected
        runs' own entries (their seeds): their dropped samples are added."""
        out = {name: a[select] for name, a in self.cols.items()}
        dropped = self.dropped[select]
        if not isinstance(select, slice):  # a slice selects views (the batch's arrays stay one)
            out = {name: a.copy() for name, a in out.items()}
            dropped = dropped.copy()
        ids = {f"id_{name}": v[select] for name, v in (self.ident or {}).items()}
        bars = {name: a[select] for name, a in (self.error_bars or {}).items()}
        if not isinstance(select, slice):
            bars = {name: a.copy() for name, a in bars.items()}
        return Trace(
            t=t,
            dropped=dropped,
            x_ref=self.ref["x"],
            xdot_ref=self.ref["xdot"],
            xddot_ref=self.ref["xddot"],
            x_int_ref=self.ref["x_int"],
            est_valid=self.valid,
            x0=np.atleast_1d(np.asarray(x0, dtype=float)),
            xdot0=np.atleast_1d(np.asarray(xdot0, dtype=float)),
            controlled=int(config.get("controlled", 0)),
            config=config,
            runs=[dict(run, dropped_samples=int(dropped[j].sum())) for j, run in enumerate(runs)],
            **out,
            **ids,
            **bars,
        )


def simulate_trace(
    plant: Plant,
    scenario: Scenario,
    seeds=None,
    progress: Callable[[float], None] | None = None,
    *,
    sigma=None,
    estimator=None,
    controller: LoopController | None = None,
    pace: Callable[[int, float], None] | None = None,
    block: int = BLOCK,
) -> Trace:
    """The :class:`~accfb_mujoco.simulation.trace.Trace` of one run per seed (default: the scenario's
    seed) on any model, all runs in one batched simulation (the plant holds one run per seed).

    ``sigma`` (p,) in m/s^2 overrides the noise level; by default it comes from the scenario
    (:func:`noise_sigma`). On the slider each run records its realised SNR. ``estimator``,
    ``controller``, ``pace`` and ``block`` are :func:`run_batch`'s.
    """
    seeds = [scenario.seed] if seeds is None else [int(s) for s in np.atleast_1d(seeds)]
    snr = scenario.noise_snr_db is not None and sigma is None
    clean = clean_signal(plant, scenario) if snr else None
    if sigma is None:
        sigma = noise_sigma(plant, scenario) if clean is None else _sigmas(clean, scenario.noise_snr_db)
    recorder = TraceRecorder(len(seeds), samples(plant, scenario))
    config = run_batch(plant, scenario, seeds, sigma, recorder, progress, estimator, controller, pace=pace, block=block)
    t = np.arange(samples(plant, scenario)) * config["control_period_s"]
    q0, qdot0 = initial_state(plant, scenario)
    trace = recorder.trace(t, q0, qdot0, config, [{"seed": s} for s in seeds])
    if clean is not None and plant.scalar:
        for j, run in enumerate(trace.runs):
            y_meas, y_true = trace.y_meas[j, :, 0], trace.y_true[j, :, 0]
            noise = y_meas - y_true - scenario.accel_bias
            ok = ~trace.dropped[j, :, 0]
            # Against the noise-free run's signal this is the requested SNR, up to the draw. Against
            # the noisy run's own acceleration it is higher: the noisy force feeds through into y.
            run["realised_snr_db"] = snr_db(clean[:, 0][ok], noise[ok])
            run["closed_loop_snr_db"] = snr_db(y_true[ok], noise[ok])
    return trace


def _sigmas(clean: np.ndarray, snr: float) -> np.ndarray:
    return np.array([sigma_for_snr(clean[:, j], snr) for j in range(clean.shape[1])])


def simulate_batch(
    plant: Plant, scenario: Scenario, seeds, progress: Callable[[float], None] | None = None
) -> list[CartView]:
    """One run per seed, all in one batched simulation: the trace's view of each run (:func:`simulate_trace`)."""
    return simulate_trace(plant, scenario, seeds, progress).views()


def simulate(plant: Plant, scenario: Scenario, progress: Callable[[float], None] | None = None) -> CartView:
    """Run the closed loop once: the batch of one run with the scenario's seed, as its view.

    A noisy scenario first runs noise-free: sigma is set from that run's accelerometer power and
    the requested SNR (docs/equations.md, section 8), and the same sigma then drives the noisy run.
    """
    return simulate_trace(plant, scenario, [scenario.seed], progress).view()
