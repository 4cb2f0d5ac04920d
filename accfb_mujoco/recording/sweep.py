"""Sweep recordings: each figure against the swept setting."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from .writer import SUMMARY_ENTITY, log_config, log_scalars, save_atomically


def write_sweep(rows: list[dict], path: str | os.PathLike, signals: dict, summary: str, config: dict) -> Path:
    """Median and p95 of the per-run RMS against the SNR (timeline ``snr_db``), per equation set."""
    sets = sorted({r["equations"] for r in rows})
    palette = [(214, 39, 40), (31, 119, 180), (44, 160, 44), (148, 103, 189)]
    blueprint_ = rrb.Blueprint(
        rrb.Tabs(
            rrb.Grid(
                *[
                    rrb.TimeSeriesView(origin=f"sweep/{name}", name=f"RMS {label} ({unit}) against SNR (dB)")
                    for name, (label, unit) in signals.items()
                ],
                grid_columns=3,
                name="RMS against SNR",
            ),
            rrb.TextDocumentView(origin=SUMMARY_ENTITY, name="Table"),
        ),  # fmt: skip
        collapse_panels=True,
    )

    def log(rec: rr.RecordingStream) -> None:
        log_config(rec, config, summary)
        for name in signals:
            for i, eq in enumerate(sets):
                mine = sorted((r for r in rows if r["equations"] == eq), key=lambda r: r["snr_db"])
                snr = np.array([r["snr_db"] for r in mine], dtype=np.int64)
                for stat, width in (("median", 2.5), ("p95", 1.5)):
                    entity = f"sweep/{name}/{eq}_{stat}"
                    style = rr.SeriesLines(names=f"{eq} {stat}", colors=palette[i % 4], widths=width)
                    rec.log(entity, style, static=True)
                    log_scalars(rec, entity, snr, np.array([r[name][stat] for r in mine]), timeline="snr_db")

    return save_atomically(path, blueprint_, log)
