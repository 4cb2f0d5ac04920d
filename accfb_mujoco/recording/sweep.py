"""Sweep recordings: each figure against the swept SNR in dB, on a log scale.

Rerun's plots have no log axis, so each view draws log10 of the RMS (``sweep_log10/...``); the
RMS themselves are stored too (``sweep/...``), for :func:`~accfb_mujoco.recording.load`. The
median is a line, the p95 a row of triangles in the same colour, one colour per equation set.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from ..numerics.metrics import RMS_LABEL
from ..numerics.statistics import rms_label
from .writer import SUMMARY_ENTITY, app_id, log_config, log_scalars, save_atomically

SNR_TIMELINE = "snr_db"
PALETTE = [(214, 39, 40), (31, 119, 180), (44, 160, 44), (148, 103, 189)]
PALETTE_NAMES = ["red", "blue", "green", "purple"]


def write_sweep(rows: list[dict], path: str | os.PathLike, signals: dict, summary: str, config: dict) -> Path:
    """Median and p95 of the per-run RMS against the SNR in dB (timeline ``snr_db``), per equation set."""
    sets = sorted({r["equations"] for r in rows})
    key = ", ".join(f"{eq} {PALETTE_NAMES[i % 4]}" for i, eq in enumerate(sets)) + "; median line, p95 triangles"
    snrs = sorted({int(r["snr_db"]) for r in rows})
    margin = max(1, round(0.05 * (snrs[-1] - snrs[0]))) if snrs else 1
    x_axis = (
        rrb.TimeAxis(
            view_range=rrb.TimeRange(
                start=rrb.TimeRangeBoundary.absolute(seq=snrs[0] - margin),
                end=rrb.TimeRangeBoundary.absolute(seq=snrs[-1] + margin),
            )
        )
        if snrs
        else None
    )
    views = [
        rrb.TimeSeriesView(
            origin=f"sweep_log10/{name}",
            name=f"{rms_label(name)} (log10 {unit})",
            axis_x=x_axis,
            plot_legend=rrb.PlotLegend(visible=False),
        )
        for name, (_, unit) in signals.items()
    ]
    blueprint_ = rrb.Blueprint(
        rrb.Tabs(
            rrb.Grid(*views, grid_columns=2, name=f"log10 RMS over {RMS_LABEL} against SNR in dB (x-axis, #dB): {key}"),
            rrb.TextDocumentView(origin=SUMMARY_ENTITY, name="Table"),
        ),
        rrb.TimePanel(timeline=SNR_TIMELINE, play_state="following", state="collapsed"),
        collapse_panels=True,
    )

    def log(rec: rr.RecordingStream) -> None:
        log_config(rec, config, summary)
        for name in signals:
            for i, eq in enumerate(sets):
                mine = sorted((r for r in rows if r["equations"] == eq), key=lambda r: r["snr_db"])
                snr = np.array([r["snr_db"] for r in mine], dtype=np.int64)
                color = PALETTE[i % 4]
                for stat in ("median", "p95"):
                    values = np.array([r[name][stat] for r in mine], dtype=float)
                    entity = f"sweep/{name}/{eq}_{stat}"
                    shown = f"sweep_log10/{name}/{eq}_{stat}"
                    if stat == "median":
                        style = rr.SeriesLines(names=f"{eq} median", colors=color, widths=2.5)
                    else:
                        style = rr.SeriesPoints(names=f"{eq} p95", colors=color, markers="up", marker_sizes=5.0)
                    rec.log(shown, style, static=True)
                    log_scalars(rec, entity, snr, values, timeline=SNR_TIMELINE)
                    with np.errstate(divide="ignore", invalid="ignore"):
                        logs = np.log10(values)
                    ok = np.isfinite(logs)
                    log_scalars(rec, shown, snr[ok], logs[ok], timeline=SNR_TIMELINE)

    return save_atomically(path, blueprint_, log, app_id("sweep", path))
