"""A sweep over settings: one Monte Carlo per setting, summarised by the median and p95 of each RMS."""

from __future__ import annotations

import numpy as np

from ..numerics.statistics import SIGNALS
from .montecarlo import run_monte_carlo
from .scenario import Scenario


def sweep_setting(task: tuple[dict, int, str | None]) -> dict:
    fields, n_runs, model = task
    result, _ = run_monte_carlo(Scenario(**fields), n_runs, model)
    row = {"snr_db": fields["noise_snr_db"], "equations": fields["equations"],
           "diverged_runs": int(result.config.get("diverged_runs", 0)),
           "mujoco_warnings": int(result.config.get("mujoco_warnings", 0))}  # fmt: skip
    for name, r in result.rms.items():
        row[name] = {"median": float(np.median(r)), "p95": float(np.percentile(r, 95))}
    return row


def sweep_table(rows: list[dict]) -> str:
    """Markdown: one row per setting in the order given, median / p95 of each per-run RMS, with units,
    and how many runs of each setting diverged."""
    names = list(SIGNALS)
    head = "| equations | SNR (dB) | " + " | ".join(f"{n} ({SIGNALS[n][1]}) median / p95" for n in names)
    lines = [head + " | diverged runs |", "|---|---:|" + "---:|" * (len(names) + 1)]
    for r in rows:
        cells = [f"{r[n]['median']:.2e} / {r[n]['p95']:.2e}" for n in names]
        cells.append(str(r.get("diverged_runs", 0)))
        lines.append(f"| {r['equations']} | {r['snr_db']:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
