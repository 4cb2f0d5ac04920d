"""A sweep over settings: one Monte Carlo per setting, summarised by the median and p95 of each RMS."""

from __future__ import annotations

import numpy as np

from ..numerics.statistics import SIGNALS
from .montecarlo import run_monte_carlo
from .scenario import Scenario


def sweep_setting(task: tuple[dict, int, str | None]) -> dict:
    fields, n_runs, model = task
    result, _ = run_monte_carlo(Scenario(**fields), n_runs, model)
    row = {"snr_db": fields["noise_snr_db"], "equations": fields["equations"]}
    for name, r in result.rms.items():
        row[name] = {"median": float(np.median(r)), "p95": float(np.percentile(r, 95))}
    return row


def sweep_table(rows: list[dict]) -> str:
    """Markdown: one row per setting, median / p95 of each per-run RMS."""
    names = list(SIGNALS)
    head = "| equations | SNR (dB) | " + " | ".join(f"{n} median / p95" for n in names) + " |"
    lines = [head, "|---|---:|" + "---:|" * len(names)]
    for r in sorted(rows, key=lambda r: (r["equations"], r["snr_db"])):
        cells = [f"{r[n]['median']:.2e} / {r[n]['p95']:.2e}" for n in names]
        lines.append(f"| {r['equations']} | {r['snr_db']:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
