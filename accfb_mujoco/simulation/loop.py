"""The closed loop: MuJoCo plant, accelerometer sample, algebraic estimator, PID force.

An explicit stepping loop, not ``mjcb_control``. The model integrates with RK4, under which
``mjcb_control`` runs four times per step at the intermediate stage states; the force would then
not be held over the step, and the callback's accelerometer value is stale (docs/equations.md, section 10). The
explicit loop gives exact zero-order-hold semantics and has no global state to uninstall:

    for each control instant t_k:
        mj_forward                      sensors at t_k, force u_{k-1} still acting
        y_k = accelerometer + bias + noise (or NaN when the read is dropped)
        estimate = estimator(t_k, y_k, u_{k-1}/m)
        u_k = controller(x*(t_k), estimate)
        hold u_k over the next control period (``nstep`` physics steps of mj_step)

The loop's observers record a :class:`~accfb_mujoco.simulation.trace.Trace` of plain numpy arrays,
(runs, instants, carts); recording and metrics consume it or its one-cart views.

Speed. A single run's step costs about 2.5 ``mj_step`` (scripts/bench.py): the per-run values
are plain floats (:mod:`accfb_mujoco.numerics.runs`), the estimator's step is one product, and
nothing is built per step: each step appends one row of floats, and observers take the rows in
blocks of :data:`BLOCK` instants (:class:`StepBlock`). A batch runs the same code on arrays.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass, replace

import mujoco
import numpy as np

from .. import __version__
from ..numerics.controller import PidController, PidGains
from ..numerics.estimator import ESTIMATE_FIELDS, Estimate
from ..numerics.identification import Identification
from ..numerics.noise import GaussianNoise, SampleDropper, sigma_for_snr, snr_db
from ..numerics.reference import ReferenceSample
from ..numerics.runs import array, values
from . import messages
from .estimators import identifier, make_estimator
from .plant import Plant
from .scenario import Scenario, control_steps
from .trace import PER_RUN, CartView, Trace


@dataclass(frozen=True)
class Step:
    """One control instant of a batch of runs, for observers called at every step: arrays (n_runs,)."""

    k: int
    t: float  # s
    x: np.ndarray  # m
    xdot: np.ndarray  # m/s
    x_int: np.ndarray  # true integral of x since t = 0, m*s
    y_true: np.ndarray  # the true acceleration, m/s^2
    y_meas: np.ndarray  # the sample given to the estimator (NaN if dropped), m/s^2
    dropped: np.ndarray  # bool
    u: np.ndarray  # the force commanded now (NaN once a run has diverged), N
    ref: ReferenceSample  # scalars
    est: Estimate | None
    u_applied: np.ndarray  # the force the plant holds until the next instant (0 once diverged), N


BLOCK = 64  # control instants per block of rows handed to block observers
# The per-run values of one instant, in the order of a row. est_*: the estimate's fields (NaN
# where none existed); dropped is 1.0 where the sample was dropped.
ROW_FIELDS = ("x", "xdot", "x_int", "y_true", "y_meas", "dropped", "u") + tuple(
    f"est_{name}" for name in ESTIMATE_FIELDS
)
# with identification (scenario.identify): the identifier's latest solution, NaN before its first
ID_FIELDS = ("id_mass", "id_damping", "id_stiffness", "id_bias", "id_excited")


class StepBlock:
    """Control instants k0 .. k0 + B - 1 of a batch, as columns.

    ``block[name]`` has shape (B, n_runs) for each of :data:`ROW_FIELDS` (and :data:`ID_FIELDS`
    with identification): views of :attr:`data`, (B, fields, n_runs). ``t``, ``valid`` (an
    estimate existed), ``identified`` (an identification existed) and the reference ``ref[name]``
    for x, xdot, xddot, x_int have shape (B,).
    """

    def __init__(self, k0: int, data: np.ndarray, names: dict[str, int], t: np.ndarray, ref: dict) -> None:
        self.k0, self.data, self.names, self.t, self.ref = k0, data, names, t, ref

    def __getitem__(self, name: str) -> np.ndarray:
        return self.data[:, self.names[name]]

    @property
    def valid(self) -> np.ndarray:
        return ~np.isnan(self["est_window_start"][:, 0])  # an estimate has a window start

    @property
    def identified(self) -> np.ndarray:
        if "id_excited" not in self.names:
            return np.zeros(self.t.size, dtype=bool)
        return ~np.isnan(self["id_excited"][:, 0])  # an identification has an excitation flag


class PerStep:
    """The per-step adaptor on the block protocol: hands each instant of every block to ``on_step``
    as a :class:`Step`, in order.

    Every value is the block's, bit for bit (tests/test_loop.py): the estimate is an
    :class:`~accfb_mujoco.numerics.estimator.Estimate` of the block's ``est_*`` columns (None where
    no estimate existed; its bias None where no run has one), ``u_applied`` the commanded force,
    0 where a diverged run's reads NaN. The identification reaches observers in the blocks only
    (``id_*`` columns).
    """

    def __init__(self, on_step: Callable[[Step], None]) -> None:
        self.on_step = on_step

    def take_block(self, block: StepBlock) -> None:
        cols = {name: block[name] for name in ROW_FIELDS}
        valid = block.valid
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
            ref = ReferenceSample(**{name: r[i] for name, r in block.ref.items()})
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
                    ref,
                    est,
                    np.where(np.isnan(u), 0.0, u),
                )
            )


class _Rows:
    """The rows of the current block, as the loop makes them: per-run values, in two tuples.

    ``put(head, tail)`` takes a row: the loop's own values (the fields up to the estimate's),
    then the estimate's (and the identification's); it returns whether the block is full. A
    single run's row, floats, is packed into the block's array as it is (one call, no numpy call
    per value); a batch's is written field by field.
    """

    def __init__(self, names: tuple[str, ...], n_runs: int) -> None:
        self.names = {name: f for f, name in enumerate(names)}
        self.count = 0
        if n_runs == 1:
            row = struct.Struct(f"{len(names)}d")
            self._pack_into, self._at = row.pack_into, [row.size * i for i in range(BLOCK)]
            self._bytes = bytearray(BLOCK * row.size)  # packed into (cheaper than into the array)
            self._buf = np.frombuffer(self._bytes).reshape(BLOCK, len(names), 1)
            self.put = self._pack
        else:
            self._buf = np.empty((BLOCK, len(names), n_runs))
            self.put = self._write
            # the leading fields are arrays in every row of a batch: written in one call
            self._lead = self.names["est_window_start"]

    def _pack(self, head: tuple, tail: tuple) -> bool:
        self._pack_into(self._bytes, self._at[self.count], *head, *tail)
        self.count += 1
        return self.count == BLOCK

    def _write(self, head: tuple, tail: tuple) -> bool:
        row = head + tail
        out, lead = self._buf[self.count], self._lead
        out[:lead] = row[:lead]
        for f in range(lead, len(row)):  # the window start (a float), the bias, the identification
            out[f] = row[f]
        self.count += 1
        return self.count == BLOCK

    def take(self, k0: int, t: np.ndarray, ref: dict[str, np.ndarray]) -> StepBlock:
        """The block so far, starting at instant k0; the rows are emptied."""
        B, self.count = self.count, 0
        at = slice(k0, k0 + B)
        return StepBlock(k0, self._buf[:B].copy(), self.names, t[at], {name: r[at] for name, r in ref.items()})


def clean_signal(plant: Plant, scenario: Scenario) -> np.ndarray:
    """The accelerometer samples of the scenario's run without noise or dropouts (one slider), m/s^2.

    Nothing random is left in it, so every seed of a batch shares the same signal and sigma.
    """
    quiet = replace(scenario, noise_snr_db=None, drop_rate=0.0)
    _, n, _ = control_steps(quiet, plant.params.timestep)
    recorder = TraceRecorder(1, n + 1)
    run_batch(plant, quiet, seeds=[scenario.seed], sigma=0.0, on_step=recorder)
    return recorder.cols["y_true"][0].copy()


def noise_sigma(plant: Plant, scenario: Scenario) -> float:
    """sigma in m/s^2 for the scenario's SNR, from its noise-free run (0 for a noise-free scenario).

    The paper's SNR (docs/equations.md, section 8) compares the noise with the accelerometer signal; the
    closed loop's signal depends on the noise, so the noise-free run of the same scenario sets it.
    """
    if scenario.noise_snr_db is None:
        return 0.0
    return sigma_for_snr(clean_signal(plant, scenario), scenario.noise_snr_db)


def run_batch(
    plant: Plant,
    sc: Scenario,
    seeds,
    sigma: float,
    on_step,
    progress: Callable[[float], None] | None = None,
    estimator=None,
) -> dict:
    """Run one closed loop per seed, all in the plant's model at once; return the configuration.

    The plant (one cart with one accelerometer) must hold exactly ``len(seeds)`` runs. Run j draws
    its noise and dropouts from ``seeds[j]`` alone, so it is the same whether it runs alone or in a
    batch. ``on_step`` observes
    the run: an object with a ``take_block`` method gets every instant in :class:`StepBlock` s
    (:class:`TraceRecorder`, the Monte Carlo statistics); any other callable gets a :class:`Step`
    of every instant, in order, through the :class:`PerStep` adaptor of the blocks (a block's
    instants once the block is full: observers see the run, they do not steer it). ``estimator``
    replaces the algebraic estimator in the loop: any object with its ``update(t, y, v)`` for
    ``len(seeds)`` runs. Without it, a scenario with ``identify`` runs the self-tuning estimator
    from the scenario's prior, and each block carries its identification; one with
    ``equations="general"`` runs the general estimator of any linear plant on the slider.
    """
    seeds = np.atleast_1d(np.asarray(seeds, dtype=np.int64))
    n_runs = seeds.size
    if plant.n_runs != n_runs:
        raise ValueError(f"the plant holds {plant.n_runs} runs for {n_runs} seeds")
    if not plant.scalar:
        raise ValueError(
            f"{plant.path}: this loop runs one cart with one accelerometer, the slider; a model of "
            f"{plant.n_carts} carts and {plant.system.p} accelerometers runs in chain_loop.run_chain"
        )
    p = plant.params
    nstep, n, h = control_steps(sc, p.timestep)
    x0 = p.x0 if sc.x0 is None else sc.x0
    xdot0 = p.xdot0 if sc.xdot0 is None else sc.xdot0
    tuner = None
    if estimator is None:  # the scenario's, from the factory outside the loop
        estimator = make_estimator(plant, sc, n_runs)
        tuner = identifier(estimator)  # its identification is recorded (identify only)
    # Per-run values (accfb_mujoco.numerics.runs): floats for a single run, arrays for a batch.
    # An estimator of the same kind takes them as they are; any other gets arrays.
    fast = getattr(estimator, "update_values", None)
    ever_excited = np.zeros(n_runs, dtype=bool)
    controller = PidController(p.mass, p.damping, p.stiffness, PidGains.from_poles(sc.poles), sc.law)
    noise = GaussianNoise(sigma, seeds) if sigma > 0 else None
    dropper = SampleDropper(sc.drop_rate, seeds) if sc.drop_rate > 0 else None
    t = np.arange(n + 1) * h
    ref = sc.reference_trajectory()(t)
    # the reference and its feed-forward as Python floats, read once per instant
    times, u_ff = t.tolist(), controller.feedforward(ref).tolist()
    x_ref, xdot_ref, x_int_ref = (a.tolist() for a in (ref.x, ref.xdot, ref.x_int))
    ref_columns = {"x": ref.x, "xdot": ref.xdot, "xddot": ref.xddot, "x_int": ref.x_int}
    every = max(1, n // 100)
    blocks = getattr(on_step, "take_block", None) or PerStep(on_step).take_block  # the one protocol: blocks
    rows = _Rows(ROW_FIELDS + (ID_FIELDS if tuner is not None else ()), n_runs)
    put = rows.put
    one = n_runs == 1
    nan = float("nan")
    no_estimate = (nan if one else np.full(n_runs, nan),) * len(ESTIMATE_FIELDS)
    no_identification = (nan,) * len(ID_FIELDS)

    warnings_before = messages.count()
    plant.reset(x0, xdot0)
    zero = 0.0 if one else np.zeros(n_runs)
    u_held = zero  # the force acting before the first command
    x_int = zero
    x_prev = xdot_prev = None
    diverged = np.zeros(n_runs, dtype=bool)
    any_diverged = False
    dropped = False if one else np.zeros(n_runs, dtype=bool)  # the steps without drops: never written
    bias = sc.accel_bias
    mass = p.mass
    half_h, h2_12 = 0.5 * h, h * h / 12  # the same scalars as 0.5 * h * (...) and h * h / 12 * (...)
    read, step, force, max_value = plant.read, plant.step, controller.force, mujoco.mjMAXVAL  # looked up once
    corrupted = bias != 0.0 or noise is not None or dropper is not None  # the sample is not the reading
    ident = None
    with np.errstate(over="ignore", invalid="ignore"):  # a diverging run shows as inf or NaN (see below)
        instants = zip(times, u_ff, x_ref, xdot_ref, x_int_ref, strict=True)
        for k, (t_k, u_ff_k, x_ref_k, xdot_ref_k, x_int_ref_k) in enumerate(instants):
            y, x, xdot = read()
            y_meas = y
            if corrupted:
                if bias != 0.0:
                    y_meas = y + bias
                if noise is not None:
                    y_meas = y_meas + values(noise.draw())
                if dropper is not None and k > 0:
                    drops = dropper.draw()
                    if drops.any():
                        y_meas = values(np.where(drops, np.nan, y_meas))
                    dropped = bool(drops[0]) if one else drops
            v = u_held / mass
            if fast is not None:
                est = fast(t_k, y_meas, v)
            else:
                est_object = estimator.update(t_k, array(y_meas, n_runs), array(v, n_runs))
                est = None if est_object is None else _per_run(est_object)
            if tuner is not None:
                ident = tuner.identification
                if ident is not None:
                    ever_excited |= ident.excited
            if est is None:
                u = u_ff_k if one else np.full(n_runs, u_ff_k)
            else:
                u = force(u_ff_k, x_ref_k, xdot_ref_k, x_int_ref_k, est[1], est[2], est[0])
            # A loop whose estimate diverged commands a huge or non-finite force. Such a run is unstable: it is
            # marked, its force reads NaN in the trace from then on, and the plant and the estimator
            # get no force rather than a NaN (MuJoCo would zero it silently, and NaN would poison the
            # estimator's integrals).
            if any_diverged or not (abs(u) < max_value if one else _sane(u)):
                forces = array(u, n_runs)
                diverged |= ~(np.abs(forces) < max_value)  # NaN too
                any_diverged = True
                u = values(np.where(diverged, np.nan, forces))
                applied = values(np.where(diverged, 0.0, forces))
            else:
                applied = u
            if k > 0:
                # the true integral of x: trapezoid with its end corrections (exact for the cubic
                # Hermite interpolant of x and xdot), O(h^4), far below the estimation errors
                x_int = x_int + half_h * (x_prev + x) + h2_12 * (xdot_prev - xdot)
            tail = no_estimate if est is None else est
            if tuner is not None:
                tail += no_identification if ident is None else _identification(ident)
            if put((x, xdot, x_int, y, y_meas, dropped, u), tail) or k == n:
                blocks(rows.take(k + 1 - rows.count, t, ref_columns))
            if k < n:
                u_held = applied
                step(u_held, nstep)
            x_prev, xdot_prev = x, xdot
            if progress is not None and (k % every == 0 or k == n):
                progress(k / n)
    config = {
        "scenario": sc.as_dict(),
        "plant": p.as_dict(),
        "control_period_s": h,
        "physics_steps_per_control": nstep,
        "noise_sigma": sigma,
        "diverged_runs": int(diverged.sum()),
        "mujoco_warnings": messages.count() - warnings_before,  # shown on stderr once messages.install() ran
        "versions": {"mujoco": mujoco.__version__, "accfb_mujoco": __version__},
    }
    if tuner is not None:
        config["identification"] = {"prior": list(tuner.prior), "excited_runs": int(ever_excited.sum())}
    return config


def _sane(u: np.ndarray) -> bool:
    """Whether every force is below MuJoCo's bound on a sane value (1e10); NaN is not (max propagates it)."""
    return bool(np.abs(u).max() < mujoco.mjMAXVAL)


def _per_run(e: Estimate) -> tuple:
    """An :class:`Estimate` as per-run values, in the order of ESTIMATE_FIELDS."""
    return tuple(values(getattr(e, name)) for name in ESTIMATE_FIELDS[:7]) + (
        e.window_start,
        float("nan") if e.bias is None else values(e.bias),
    )


def _identification(ident: Identification) -> tuple:
    """The identification's recorded fields as per-run values, in the order of ID_FIELDS."""
    bias = float("nan") if ident.bias is None else values(ident.bias)
    return values(ident.mass), values(ident.damping), values(ident.stiffness), bias, values(ident.excited)


class TraceRecorder:
    """Keeps every sample of every run of a batch: the block observer behind :func:`simulate`.

    It keeps the blocks as they come; the columns (:attr:`cols` and the rest) are made once, when
    first read.
    """

    FIELDS = tuple(name for name in PER_RUN if name != "dropped")  # the Trace's per-run arrays; dropped: its own
    IDENT = {"mass": "id_mass", "damping": "id_damping", "stiffness": "id_stiffness", "bias": "id_bias"}

    def __init__(self, n_runs: int, n_samples: int) -> None:
        self._shape = (n_runs, n_samples)
        self._blocks: list[StepBlock] = []
        self._cols: dict[str, np.ndarray] | None = None

    def take_block(self, block: StepBlock) -> None:
        self._blocks.append(block)
        self._cols = None

    @property
    def cols(self) -> dict[str, np.ndarray]:
        """Each of :attr:`FIELDS` as (n_runs, n_samples), NaN where no sample came."""
        if self._cols is None:
            self._assemble()
        return self._cols

    def _assemble(self) -> None:
        n_runs, T = self._shape
        F = self._blocks[0].data.shape[1] if self._blocks else len(ROW_FIELDS)
        data = np.full((T, F, n_runs), np.nan)
        for b in self._blocks:
            data[b.k0 : b.k0 + b.t.size] = b.data
        names = self._blocks[0].names if self._blocks else {n: f for f, n in enumerate(ROW_FIELDS)}
        whole = StepBlock(0, data, names, np.zeros(T), {})
        self._cols = {name: np.ascontiguousarray(whole[name].T) for name in self.FIELDS}
        self.dropped = whole["dropped"].T == 1
        self.valid = np.zeros(T, dtype=bool)
        self.ref = {name: np.zeros(T) for name in ("x", "xdot", "xddot", "x_int")}
        self.ident: dict[str, np.ndarray] | None = None  # identify only, and once an identification exists
        for b in self._blocks:
            at = slice(b.k0, b.k0 + b.t.size)
            self.valid[at] = b.valid
            for name, r in self.ref.items():
                r[at] = b.ref[name]
        if any(b.identified.any() for b in self._blocks):
            self.ident = {name: np.ascontiguousarray(whole[field].T) for name, field in self.IDENT.items()}
            self.ident["excited"] = whole["id_excited"].T == 1

    def trace(self, t: np.ndarray, x0: float, xdot0: float, config: dict, runs: list[dict]) -> Trace:
        """The batch as a :class:`~accfb_mujoco.simulation.trace.Trace` of one cart (arrays (R, K+1, 1)).

        ``runs[j]`` holds what belongs to run j alone (its seed); its dropped samples are added.
        """
        c = {name: values[:, :, None] for name, values in self.cols.items()}
        ids = {f"id_{name}": values for name, values in (self.ident or {}).items()}
        dropped = self.dropped
        return Trace(
            t=t,
            x=c["x"],
            xdot=c["xdot"],
            x_int=c["x_int"],
            y_true=c["y_true"],
            y_meas=c["y_meas"],
            dropped=dropped[:, :, None],
            u=self.cols["u"],
            x_ref=self.ref["x"][:, None],
            xdot_ref=self.ref["xdot"][:, None],
            xddot_ref=self.ref["xddot"],
            x_int_ref=self.ref["x_int"],
            est_valid=self.valid,
            est_x=c["est_x"],
            est_xdot=c["est_xdot"],
            est_x_int=c["est_x_int"],
            est_x0=c["est_x0"],
            est_xdot0=c["est_xdot0"],
            est_window_start=self.cols["est_window_start"],
            est_window_x0=c["est_window_x0"],
            est_window_xdot0=c["est_window_xdot0"],
            est_bias=c["est_bias"],
            x0=np.array([x0]),
            xdot0=np.array([xdot0]),
            config=config,
            runs=[dict(run, dropped_samples=int(dropped[j].sum())) for j, run in enumerate(runs)],
            **ids,
        )


def simulate_trace(plant: Plant, scenario: Scenario, seeds, progress: Callable[[float], None] | None = None) -> Trace:
    """The :class:`~accfb_mujoco.simulation.trace.Trace` of one run per seed, all runs in one batched
    simulation (the plant holds one run per seed)."""
    seeds = list(np.atleast_1d(seeds))
    single = plant if plant.n_runs == 1 else Plant(plant.single_model, plant.params.model_path)
    clean = clean_signal(single, scenario) if scenario.noise_snr_db is not None else None
    sigma = 0.0 if clean is None else sigma_for_snr(clean, scenario.noise_snr_db)
    _, n, _ = control_steps(scenario, plant.params.timestep)
    recorder = TraceRecorder(len(seeds), n + 1)
    config = run_batch(plant, scenario, seeds, sigma, recorder, progress)
    p = plant.params
    x0 = p.x0 if scenario.x0 is None else scenario.x0
    xdot0 = p.xdot0 if scenario.xdot0 is None else scenario.xdot0
    t = np.arange(n + 1) * config["control_period_s"]
    trace = recorder.trace(t, x0, xdot0, config, [{"seed": int(s)} for s in seeds])
    if clean is not None:
        for j, run in enumerate(trace.runs):
            y_meas, y_true = trace.y_meas[j, :, 0], trace.y_true[j, :, 0]
            noise = y_meas - y_true - scenario.accel_bias
            ok = ~trace.dropped[j, :, 0]
            # Against the noise-free run's signal this is the requested SNR, up to the draw. Against
            # the noisy run's own acceleration it is higher: the noisy force feeds through into y.
            run["realised_snr_db"] = snr_db(clean[ok], noise[ok])
            run["closed_loop_snr_db"] = snr_db(y_true[ok], noise[ok])
    return trace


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
