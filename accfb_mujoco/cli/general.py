"""``accfb-sim`` on a model that is not a single slider: the general path (chains of carts).

:func:`is_general` tells such a model apart (more than one joint) without failing on a bad file:
the slider path then gives its usual error (a one-joint model stays on the slider path, which
refuses what it does not model, a tendon included). :func:`run_general` runs the closed loop of
:mod:`accfb_mujoco.simulation.chain_loop` with the options that apply (--out, --out-dir, --duration,
--noise-snr, --seed, --accel-bias, --control-period) and writes the chain recording; any other
option changed from its default is refused in one line.
"""

from __future__ import annotations

import os
from pathlib import Path

import mujoco
import numpy as np

from ..numerics.general_estimator import recommended_config
from ..recording import chain as chain_recording
from ..simulation import messages
from ..simulation.chain_loop import ChainScenario, run_chain, summary
from ..simulation.linear_plant import load_linear_plant
from ..simulation.plant import check_model_files
from .common import UsageError, check_writable

OPTIONS = ("model", "out", "out_dir", "duration", "noise_snr", "seed", "accel_bias", "control_period", "spawn",
           "memory_budget")  # fmt: skip
DURATION = 6.0  # s: the chains' default run (the reference moves over 0-2 s)


def is_general(path) -> bool:
    """True when the MJCF file compiles to more than one joint (not a single slider)."""
    joints = 0
    try:
        path = os.fsdecode(path)
        check_model_files(path)
        with messages.held():  # dropped when the block raises: the chosen path compiles again and shows them
            joints = mujoco.MjModel.from_xml_path(path).njnt
            raise _Probed
    except _Probed:
        return joints > 1
    except Exception:  # the slider path reports a bad file
        return False


class _Probed(Exception):
    """Ends the probe's block, so that MuJoCo's remarks while probing are not shown twice."""


def run_general(args, parser) -> tuple[Path, str]:
    """Run and record one closed loop on the general path; return (output path, figures text)."""
    defaults = parser.parse_args([])
    changed = [k for k, v in vars(args).items() if k not in OPTIONS and v != getattr(defaults, k)]
    refused = ["--" + k.replace("_", "-") for k in changed]
    if refused:
        raise UsageError(f"{args.model} is not a single slider: the general path does not honour {', '.join(refused)}")
    plant = load_linear_plant(args.model)
    h = plant.params.timestep
    nstep = 1
    if args.control_period is not None:
        nstep = int(round(args.control_period / h))
        if nstep < 1 or abs(nstep * h - args.control_period) > 1e-9 * max(h, 1.0):
            raise UsageError(f"--control-period must be a whole multiple of the model's timestep {h:g} s")
    duration = DURATION if args.duration == defaults.duration else args.duration
    if not duration > 0:
        raise UsageError(f"--duration must be > 0 s, got {duration:g}")
    cfg = recommended_config(plant.system, nstep * h)
    if args.accel_bias:
        cfg = type(cfg)(**{**cfg.__dict__, "bias": True})
    sc = ChainScenario(duration=duration, nstep=nstep, noise_snr_db=args.noise_snr, accel_bias=args.accel_bias,
                       estimator=cfg)  # fmt: skip
    out = Path(args.out) if args.out else Path(args.out_dir) / f"{Path(args.model).stem}.rrd"
    check_writable(out)
    tr = run_chain(plant, sc, seeds=[args.seed])
    chain_recording.write(tr, out)
    s = summary(tr)
    lines = [
        f"wrote {out}",
        f"eps = {cfg.eps:g} s, t_max = {cfg.t_max:g} s (chosen by conditioning)",
        f"max position error over t >= eps: {s['position_max_m'][0]:.3g} m",
        f"max velocity error over t >= eps: {s['velocity_max_m_s'][0]:.3g} m/s",
        f"tracking error of {tr.config['joints'][tr.controlled]} at {tr.t[-1]:g} s: {s['tracking_end_m'][0]:+.3g} m",
    ]
    if plant.observability.warning:
        lines.append(f"warning: {plant.observability.warning}")
    if not np.all(np.isfinite(tr.u)):
        lines.append("warning: the run diverged (the commanded force left MuJoCo's range)")
    return out, "\n".join(lines)
